"""Tracking metrics of SPEC §4, on the time axis (axis 0) of arrays of any trailing shape."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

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
