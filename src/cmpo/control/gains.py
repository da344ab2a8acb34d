"""The agent's action: six PID gains on a log scale (SPEC §2).

Actions are ordered ``(Kp1, Kp2, Ki1, Ki2, Kd1, Kd2)`` in ``[-1, 1]⁶`` and mapped log-uniformly
into each gain's range, ``K = lo · (hi/lo)^((a + 1)/2)``, because useful gains span two decades.
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

GAIN_NAMES = ("Kp", "Ki", "Kd")
ACTION_LABELS = ("Kp1", "Kp2", "Ki1", "Ki2", "Kd1", "Kd2")

Range = tuple[float, float]


@dataclass(frozen=True)
class GainRanges:
    """Per-joint ``(low, high)`` bounds of each gain (SPEC §2 defaults).

    Attributes:
        kp: `((lo, hi) joint 1, (lo, hi) joint 2)` of the proportional gain.
        ki: Bounds of the integral gain.
        kd: Bounds of the derivative gain; the upper ones stay inside the sampled loop's
            stability limit at `dt = 0.01` s.
    """

    kp: tuple[Range, Range] = ((10.0, 3000.0), (5.0, 1500.0))
    ki: tuple[Range, Range] = ((1.0, 3000.0), (1.0, 1500.0))
    kd: tuple[Range, Range] = ((20.0, 150.0), (5.0, 35.0))

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            value = getattr(self, name)
            pairs = isinstance(value, tuple | list) and len(value) == 2
            if not (pairs and all(isinstance(r, tuple | list) and len(r) == 2 for r in value)):
                raise ValueError(
                    f"gain range {name}={value!r}: expected ((low, high) of joint 1, "
                    "(low, high) of joint 2)"
                )
            for joint, (lo, hi) in enumerate(value, start=1):
                real = all(
                    isinstance(v, numbers.Real) and not isinstance(v, bool) for v in (lo, hi)
                )
                if not (real and math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
                    raise ValueError(
                        f"gain range {name} joint {joint} = ({lo!r}, {hi!r}): "
                        "expected finite 0 < low < high"
                    )

    @property
    def low(self) -> NDArray[np.float64]:
        """Lower bounds in action order."""
        return np.array([r[0] for g in (self.kp, self.ki, self.kd) for r in g])

    @property
    def high(self) -> NDArray[np.float64]:
        """Upper bounds in action order."""
        return np.array([r[1] for g in (self.kp, self.ki, self.kd) for r in g])


def log_scaled_gains(a: Any, low: Any, half_log_ratio: Any, ops: Any) -> Any:
    """Gains ``K = lo · (hi/lo)^((a + 1)/2)`` of actions ``a`` clipped to ``[-1, 1]`` (SPEC §2).

    ``half_log_ratio`` is ``log(hi/lo)/2``; the arguments broadcast (rows of gains for arrays).
    ``ops`` supplies ``minimum``, ``maximum`` and ``exp``: one of the env's backends
    (:class:`~cmpo.envs.closed_loop.Ops`, for Python floats, numpy or torch) or ``numpy``.

    >>> round(float(log_scaled_gains(0.0, 10.0, 0.5 * np.log(100.0 / 10.0), np)), 9)
    31.622776602
    """
    return low * ops.exp((ops.minimum(ops.maximum(a, -1.0), 1.0) + 1.0) * half_log_ratio)


def action_to_gains(action: ArrayLike, ranges: GainRanges) -> NDArray[np.float64]:
    """Map actions in ``[-1, 1]`` to gains with :func:`log_scaled_gains` (SPEC §2).

    >>> action_to_gains([-1, -1, -1, -1, 1, 1], GainRanges()).round(9).tolist()
    [10.0, 5.0, 1.0, 1.0, 150.0, 35.0]
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape[-1:] != (6,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action {a.tolist()}: expected 6 finite values {ACTION_LABELS}")
    lo, hi = ranges.low, ranges.high
    return np.asarray(log_scaled_gains(a, lo, 0.5 * np.log(hi / lo), np), dtype=np.float64)


def gains_to_action(gains: ArrayLike, ranges: GainRanges) -> NDArray[np.float64]:
    """Inverse of :func:`action_to_gains`; raises if a gain lies outside its range."""
    k = np.asarray(gains, dtype=np.float64)
    lo, hi = ranges.low, ranges.high
    if k.shape[-1:] != (6,) or not np.all(np.isfinite(k)):
        raise ValueError(f"gains {k.tolist()}: expected 6 finite values {ACTION_LABELS}")
    outside = (k < lo * (1 - 1e-9)) | (k > hi * (1 + 1e-9))
    if np.any(outside):
        bad = [
            f"{n}={v:g} not in [{a:g}, {b:g}]"
            for n, v, a, b, o in zip(ACTION_LABELS, k, lo, hi, outside, strict=True)
            if o
        ]
        raise ValueError(f"gains outside the action box: {'; '.join(bad)}")
    return np.clip(2.0 * np.log(k / lo) / np.log(hi / lo) - 1.0, -1.0, 1.0)


def gains_dict(gains: ArrayLike) -> dict[str, list[float]]:
    """``{"Kp": [..], "Ki": [..], "Kd": [..]}`` from gains in action order (SPEC §9)."""
    k = [float(v) for v in np.asarray(gains, dtype=np.float64).ravel()]
    return {name: k[2 * i : 2 * i + 2] for i, name in enumerate(GAIN_NAMES)}


def load_gains(path: str | Path) -> NDArray[np.float64]:
    """Read a ``gains.json`` (``{"Kp": [..], "Ki": [..], "Kd": [..]}``) into action order."""
    path = Path(path)
    try:
        data: Any = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"gains file {str(path)!r} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"gains file {str(path)!r} is not valid JSON: {err}") from None
    expected = '{"Kp": [k1, k2], "Ki": [k1, k2], "Kd": [k1, k2]} with positive finite numbers'
    if not isinstance(data, dict):
        raise ValueError(f"gains file {str(path)!r}: expected {expected}")
    missing = [name for name in GAIN_NAMES if name not in data]
    if missing:
        names = ", ".join(missing)
        raise ValueError(f"gains file {str(path)!r} has no {names}: expected {expected}")
    gains: list[float] = []
    for name in GAIN_NAMES:
        values = data[name]
        ok = isinstance(values, list) and len(values) == 2
        ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
        if not ok or not all(math.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"gains file {str(path)!r}: {name}={values!r}; expected {expected}")
        gains.extend(float(v) for v in values)
    return np.array(gains)
