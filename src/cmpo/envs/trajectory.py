"""Desired joint trajectories (SPEC §1: ``q_d = (sin t, cos t)``)."""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

Trig = Callable[[Any], Any]


@dataclass(frozen=True)
class SinusoidTrajectory:
    """Per-joint sinusoid ``q_d,j(t) = offset_j + amplitude_j · sin(frequency_j · t + phase_j)``.

    The default is the paper's ``q_d = (sin t, cos t)`` (Section 7.1), with ``cos t`` written as
    ``sin(t + π/2)``.

    Attributes:
        amplitude: Amplitude per joint [rad].
        frequency: Angular frequency per joint [rad/s].
        phase: Phase per joint [rad].
        offset: Constant offset per joint [rad].

    >>> traj = SinusoidTrajectory()
    >>> [round(v, 6) for v in traj.position(0.0)]
    [0.0, 1.0]
    """

    amplitude: tuple[float, float] = (1.0, 1.0)
    frequency: tuple[float, float] = (1.0, 1.0)
    phase: tuple[float, float] = (0.0, math.pi / 2)
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency", "phase", "offset"):
            value = getattr(self, name)
            if (
                not hasattr(value, "__len__")
                or len(value) != 2
                or not all(
                    isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                    for v in value
                )
            ):
                raise ValueError(f"trajectory {name}={value!r}: expected two finite numbers")
            # As floats in a tuple, so that a reference given as lists (or ints) equals the
            # same reference given as SPEC's tuples (controllers and notes compare them).
            object.__setattr__(self, name, (float(value[0]), float(value[1])))
        peak = [abs(a) * w * w for a, w in zip(self.amplitude, self.frequency, strict=True)]
        if not all(math.isfinite(v) for v in peak):
            raise ValueError(
                f"trajectory amplitude={self.amplitude} with frequency={self.frequency}: the "
                "desired acceleration amplitude·frequency² overflows; expected finite"
            )

    def differences(self, other: SinusoidTrajectory) -> list[str]:
        """``name old -> new`` for each field in which ``other`` differs, for notes.

        >>> SinusoidTrajectory().differences(SinusoidTrajectory(offset=(0.3, 0.0)))
        ['offset (0, 0) -> (0.3, 0)']
        """
        return [
            f"{name} ({mine[0]:g}, {mine[1]:g}) -> ({theirs[0]:g}, {theirs[1]:g})"
            for name in ("amplitude", "frequency", "phase", "offset")
            if (mine := getattr(self, name)) != (theirs := getattr(other, name))
        ]

    def position(self, t: Any, sin: Trig = math.sin) -> tuple[Any, Any]:
        """Desired angles ``q_d(t)``; ``t`` may be a float or an array (pass ``np.sin``)."""
        a, w, ph, o = self.amplitude, self.frequency, self.phase, self.offset
        return o[0] + a[0] * sin(w[0] * t + ph[0]), o[1] + a[1] * sin(w[1] * t + ph[1])

    def velocity(self, t: Any, cos: Trig = math.cos) -> tuple[Any, Any]:
        """Desired velocities ``q̇_d(t)``."""
        a, w, ph = self.amplitude, self.frequency, self.phase
        return a[0] * w[0] * cos(w[0] * t + ph[0]), a[1] * w[1] * cos(w[1] * t + ph[1])

    def acceleration(self, t: Any, sin: Trig = math.sin) -> tuple[Any, Any]:
        """Desired accelerations ``q̈_d(t)`` (used by the sliding-mode controller)."""
        a, w, ph = self.amplitude, self.frequency, self.phase
        return (
            -a[0] * w[0] ** 2 * sin(w[0] * t + ph[0]),
            -a[1] * w[1] ** 2 * sin(w[1] * t + ph[1]),
        )

    def max_speed(self) -> float:
        """Largest desired joint speed ``max_j |amplitude_j · frequency_j|``."""
        return max(abs(a * w) for a, w in zip(self.amplitude, self.frequency, strict=True))
