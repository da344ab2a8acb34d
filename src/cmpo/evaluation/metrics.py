"""Tracking metrics of SPEC §4, on the time axis (axis 0) of arrays of any trailing shape."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from cmpo.evaluation.rollout import EpisodeRecord

#: Keys of ``metrics.json`` (SPEC §4), in order.
METRIC_KEYS = (
    "rmse",
    "max_abs_error",
    "iae",
    "input_cost",
    "input_fluctuation",
    "saturation_fraction",
    "return",
)
#: Seconds excluded from ``rmse`` and ``max_abs_error`` (the start-up transient).
TRANSIENT = 5.0


def tracking_metrics(
    t: NDArray[np.float64],
    error: NDArray[np.float64],
    torque: NDArray[np.float64],
    saturated: NDArray[np.bool_],
    reward: NDArray[np.float64],
    dt: float,
    transient: float = TRANSIENT,
) -> dict[str, NDArray[np.float64]]:
    """SPEC §4's metrics of one run (or of a batch of runs along trailing axes).

    Args:
        t: Times of the rows, ``(T,)``.
        error: ``e = q_d − q``, ``(T, ..., J)``.
        torque: Applied torque, ``(T, ..., J)``.
        saturated: Per-joint clipping flags, ``(T, ..., J)``.
        reward: Per-step reward, ``(T, ...)``.
        dt: Step length [s] (for the IAE integral).
        transient: Rows with ``t < transient`` are excluded from rmse and max_abs_error.

    Returns:
        ``rmse``, ``max_abs_error``, ``iae``, ``input_cost``, ``input_fluctuation`` per joint
        (shape ``(..., J)``), ``saturation_fraction`` and ``return`` (shape ``(...)``).

    >>> m = tracking_metrics(np.array([1.0, 6.0, 7.0]), np.array([[9.0], [3.0], [-4.0]]),
    ...                      np.array([[1.0], [3.0], [0.0]]), np.array([[True], [False],
    ...                      [False]]), np.array([0.1, 0.2, 0.3]), dt=0.5)
    >>> [round(float(m[k][0]), 4) for k in ("rmse", "max_abs_error", "iae", "input_cost")]
    [3.5355, 4.0, 8.0, 3.3333]
    """
    steady = t >= transient
    if not np.any(steady):
        raise ValueError(
            f"run of {t[-1] if len(t) else 0:.2f} s has no samples after the {transient} s "
            "transient: expected a longer duration"
        )
    e_steady = error[steady]
    fluctuation = (
        np.mean(np.abs(np.diff(torque, axis=0)), axis=0)
        if len(torque) > 1
        else np.zeros(torque.shape[1:])
    )
    return {
        "rmse": np.sqrt(np.mean(e_steady**2, axis=0)),
        "max_abs_error": np.max(np.abs(e_steady), axis=0),
        "iae": np.sum(np.abs(error), axis=0) * dt,
        "input_cost": np.mean(torque**2, axis=0),
        "input_fluctuation": fluctuation,
        "saturation_fraction": np.mean(np.any(saturated, axis=-1), axis=0),
        "return": np.sum(reward, axis=0),
    }


def steady_start(t: NDArray[np.float64], diverged: bool, transient: float = TRANSIENT) -> float:
    """Where rmse and max|e| start: the transient's end, or 0 if the run diverged inside it.

    See docs/spec-notes.md §59.

    A run that diverged inside the transient has no steady-state samples; its errors up to the
    divergence are then the ones scored (``diverged`` says so beside them), so that a curve of
    evaluations keeps a finite, large point instead of losing the run. A run that did not
    diverge and is still shorter than the transient is an error of the caller.

    >>> steady_start(np.array([1.0, 2.0]), diverged=True), steady_start(np.array([6.0]), False)
    (0.0, 5.0)
    """
    if diverged and (len(t) == 0 or t[-1] < transient):
        return 0.0
    return transient


def record_metrics(record: EpisodeRecord, dt: float) -> dict[str, NDArray[np.float64]]:
    """SPEC §4's metrics of a recorded episode, scored from :func:`steady_start`."""
    return tracking_metrics(
        record.t,
        record.error,
        record.torque,
        record.saturated,
        record.reward,
        dt,
        transient=steady_start(record.t, record.diverged),
    )


def to_jsonable(metrics: dict[str, Any]) -> dict[str, Any]:
    """Metrics as plain floats and lists, in :data:`METRIC_KEYS` order."""
    out: dict[str, Any] = {}
    for key in METRIC_KEYS:
        value = np.asarray(metrics[key], dtype=np.float64)
        out[key] = value.tolist() if value.ndim else float(value)
    return out


def flat_metrics(metrics: dict[str, Any]) -> dict[str, float]:
    """Per-joint lists flattened as ``rmse_1``, ``rmse_2``, … (SPEC §9's ``eval.csv``)."""
    out: dict[str, float] = {}
    for key, value in to_jsonable(metrics).items():
        if isinstance(value, list):
            out.update({f"{key}_{j + 1}": float(v) for j, v in enumerate(value)})
        else:
            out[key] = float(value)
    return out


def mean_metrics(runs: list[dict[str, float]]) -> dict[str, float]:
    """The per-key mean of several runs' flat metrics; ``diverged`` is their maximum (any).

    >>> mean_metrics([{"rmse_1": 1.0, "diverged": 0.0}, {"rmse_1": 3.0, "diverged": 1.0}])
    {'rmse_1': 2.0, 'diverged': 1.0}
    """
    if not runs or any(run.keys() != runs[0].keys() for run in runs):
        raise ValueError(f"expected one or more runs with the same metric keys, got {runs!r}")
    return {
        key: float(
            max(r[key] for r in runs) if key == "diverged" else np.mean([r[key] for r in runs])
        )
        for key in runs[0]
    }
