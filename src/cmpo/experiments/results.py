"""Reading what the runs wrote: the CSVs and JSONs of run and evaluation folders.

Figures and reports are built from these files only (STYLE.md §7), never from live objects,
so that a finished experiment can be re-plotted from its folder alone. Per-joint metrics are
reduced to one number per run by :func:`joint_metric`: the mean over joints for errors, the
sum over joints for input, as the tables of ``make demo`` do.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cmpo.control.gains import ACTION_LABELS
from cmpo.evaluation.rollout import EpisodeRecord

__all__ = [
    "JOINT_REDUCTION",
    "check_finite_metrics",
    "joint_column",
    "joint_metric",
    "read_csv",
    "read_json",
    "read_trajectory",
]

#: How each per-joint metric of SPEC §4 becomes one number: mean, sum or max over joints.
JOINT_REDUCTION = {
    "rmse": "mean",
    "max_abs_error": "max",
    "iae": "sum",
    "input_cost": "sum",
    "input_fluctuation": "sum",
}


def read_csv(path: str | Path) -> dict[str, NDArray[np.float64]] | None:
    """The columns of a numeric CSV (empty cells as NaN), or None if the file is absent.

    A last row that does not parse (half written by a run killed mid-line, which its resume
    truncates) is skipped; any other row that does not parse raises.

    Raises:
        ValueError: If a row other than the last has the wrong length or a non-number.
    """
    path = Path(path)
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    if not lines or not lines[0]:
        return None
    header, body = lines[0], lines[1:]
    rows: list[list[float]] = []
    for number, row in enumerate(body, start=2):
        try:
            if len(row) != len(header):
                raise ValueError(f"{len(row)} cells for {len(header)} columns")
            rows.append([float(v) if v != "" else math.nan for v in row])
        except ValueError as err:
            if number == len(lines):  # the last line: a killed run's half-written row
                break
            raise ValueError(f"{path}, line {number}: not a row of numbers ({err})") from None
    table = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(header))
    return {name: table[:, i] for i, name in enumerate(header)}


def read_json(path: str | Path) -> dict[str, Any] | None:
    """A JSON object from ``path``, or None if the file is absent.

    Raises:
        ValueError: If the file exists but is not a JSON object (the run and evaluation files
            are written atomically, so it was damaged outside cmpo: delete it to redo its job).
    """
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err}); delete it to redo its job") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a JSON {type(data).__name__}; expected an object")
    return data


def check_finite_metrics(metrics: Mapping[str, Any], path: str | Path) -> None:
    """Raise if a metric of an evaluation's ``metrics.json`` (SPEC §4) is not finite.

    Checks the per-joint metrics of :data:`JOINT_REDUCTION`, ``saturation_fraction`` and
    ``return``, where present; the other entries describe the set-up.

    >>> check_finite_metrics({"rmse": [0.1, 0.2], "return": 900.0}, "m.json")
    >>> check_finite_metrics({"rmse": [0.1, float("nan")]}, "m.json")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: m.json: metric 'rmse' is not finite ([0.1, nan]); ...
    """
    for key in (*JOINT_REDUCTION, "saturation_fraction", "return"):
        if key not in metrics:
            continue
        value = metrics[key]
        values = value if isinstance(value, list | tuple) else [value]
        try:
            finite = all(math.isfinite(float(v)) for v in values)
            what = "not finite"
        except (TypeError, ValueError):
            finite, what = False, "not a number"
        if not finite:
            raise ValueError(
                f"{path}: metric {key!r} is {what} ({value}); an evaluation writes finite"
                " metrics, so the file was damaged or written by a bug: delete its folder to"
                " redo the evaluation"
            )


def _reduce(values: list[float], how: str) -> float:
    arr = np.asarray(values, dtype=np.float64)
    if how == "sum":
        return float(arr.sum())
    if how == "max":
        return float(arr.max())
    return float(arr.mean())


def joint_metric(metrics: Mapping[str, Any], key: str) -> float:
    """One number for metric ``key`` from ``metrics.json`` or from an ``eval.csv`` row.

    Accepts lists per joint (``{"rmse": [a, b]}``) and flat columns (``rmse_1``, ``rmse_2``),
    reduced by :data:`JOINT_REDUCTION`; scalars are returned as they are. A key in neither
    form raises :class:`ValueError` naming the keys there are (a misspelt metric is not NaN).

    >>> joint_metric({"rmse": [0.002, 0.004], "return": 900.0}, "rmse")
    0.003
    >>> joint_metric({"input_cost_1": 100.0, "input_cost_2": 50.0}, "input_cost")
    150.0
    >>> joint_metric({"return": 900.0}, "return")
    900.0
    >>> joint_metric({"return": 900.0}, "retrun")
    Traceback (most recent call last):
    ValueError: no metric 'retrun' (nor retrun_1, retrun_2, …) among ['return']
    """
    how = JOINT_REDUCTION.get(key, "mean")
    if key in metrics:
        value = metrics[key]
        if isinstance(value, list | tuple | np.ndarray):
            return _reduce([float(v) for v in value], how)
        return float(value)
    columns = sorted(
        (k for k in metrics if k.startswith(f"{key}_") and k[len(key) + 1 :].isdigit()),
        key=lambda k: int(k[len(key) + 1 :]),
    )
    if not columns:
        raise ValueError(f"no metric {key!r} (nor {key}_1, {key}_2, …) among {sorted(metrics)}")
    return _reduce([float(metrics[k]) for k in columns], how)


def joint_column(table: Mapping[str, NDArray[np.float64]], key: str) -> NDArray[np.float64]:
    """Column ``key`` of a CSV table, reducing per-joint columns ``key_1, key_2, …`` row-wise.

    >>> t = {"rmse_1": np.array([1.0, 3.0]), "rmse_2": np.array([3.0, 5.0])}
    >>> joint_column(t, "rmse").tolist()
    [2.0, 4.0]
    """
    if key in table:
        return np.asarray(table[key], dtype=np.float64)
    columns = sorted(
        (k for k in table if k.startswith(f"{key}_") and k[len(key) + 1 :].isdigit()),
        key=lambda k: int(k[len(key) + 1 :]),
    )
    if not columns:
        raise KeyError(f"no column {key!r} (nor {key}_1, …) among {sorted(table)}")
    stacked = np.stack([np.asarray(table[k], dtype=np.float64) for k in columns], axis=1)
    how = JOINT_REDUCTION.get(key, "mean")
    if how == "sum":
        return stacked.sum(axis=1)
    if how == "max":
        return stacked.max(axis=1)
    return stacked.mean(axis=1)


def read_trajectory(path: str | Path) -> EpisodeRecord | None:
    """An :class:`EpisodeRecord` rebuilt from a ``trajectory.csv`` of ``cmpo evaluate``.

    The CSV has no per-step reward (NaN here); a joint counts as saturated where the applied
    torque differs from the commanded one; gains are NaN unless the controller scheduled them.
    """
    table = read_csv(path)
    if table is None or "t" not in table:
        return None

    def pair(prefix: str) -> NDArray[np.float64]:
        return np.stack([table[f"{prefix}_1"], table[f"{prefix}_2"]], axis=1)

    torque, command = pair("tau"), pair("tau_cmd")
    gain_columns = ACTION_LABELS
    n = len(table["t"])
    if all(c in table for c in gain_columns):
        gains = np.stack([table[c] for c in gain_columns], axis=1)
    else:
        gains = np.full((n, 6), np.nan)
    return EpisodeRecord(
        t=table["t"],
        q=pair("q"),
        q_des=pair("q_d"),
        error=pair("e"),
        torque=torque,
        torque_unclipped=command,
        disturbance=pair("d"),
        gains=gains,
        saturated=~np.isclose(torque, command),
        reward=np.full(n, np.nan),
        diverged=False,
    )
