"""What every experiment is made of: a declaration of runs, and an analysis of their files.

An :class:`Experiment` declares its :class:`~cmpo.experiments.spec.Plan` from the number of
seeds and the budget (:meth:`Experiment.declare`), and turns the finished folders into
:class:`~cmpo.experiments.report.ClaimResult` s and figures (:meth:`Experiment.analyse`)
through a :class:`Context`, which reads only the run and evaluation folders. The helpers here
declare what several experiments share, so that they share the folders too: CMPO on
``basic`` (:func:`cmpo_runs`) and evaluations on disturbance seeds ``1000 + seed``
(:func:`agent_eval`, :func:`classical_eval`), held out from every training seed.
"""

from __future__ import annotations

import math
import os
import platform
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from cmpo.engine.run import worst_eval_return
from cmpo.envs.presets import VARIANTS
from cmpo.experiments.figures import tracking_from_files
from cmpo.experiments.report import ClaimResult, fmt, markdown_table
from cmpo.experiments.results import (
    check_finite_metrics,
    joint_column,
    joint_metric,
    read_csv,
    read_json,
)
from cmpo.experiments.runner import evaluation_done
from cmpo.experiments.spec import Budget, EvalSpec, Layout, Plan, RunSpec, apply_overrides
from cmpo.experiments.stats import interquartile_mean, score_diverged, summarize
from cmpo.provenance import describe

__all__ = [
    "EVAL_SEED_BASE",
    "Context",
    "Experiment",
    "agent_eval",
    "classical_eval",
    "cmpo_runs",
    "eval_seed",
    "median_index",
    "settling_cell",
    "summary_cell",
    "tracking_table",
]

#: Disturbance seeds of the experiments' evaluations: 1000 + training seed (held out from the
#: training seeds and from the runs' own periodic evaluation seed).
EVAL_SEED_BASE = 1000
MRAD = 1e3


def eval_seed(seed: int) -> int:
    """The evaluation disturbance seed paired with training seed ``seed``.

    >>> eval_seed(2)
    1002
    """
    return EVAL_SEED_BASE + seed


def cmpo_runs(budget: Budget, seeds: int, env: str = "basic") -> list[RunSpec]:
    """CMPO with the budget's defaults on ``env``, seeds ``0 … seeds−1``."""
    return [budget.run("cmpo", env, s) for s in range(seeds)]


def plan_of(runs: Sequence[RunSpec], evals: Mapping[Any, Sequence[EvalSpec]]) -> Plan:
    """A plan of ``runs`` and every evaluation of a grouped ``{key: [EvalSpec, ...]}``."""
    return Plan(tuple(runs), tuple(e for group in evals.values() for e in group))


def agent_eval(
    budget: Budget, run: RunSpec, env: str = "basic", disturbance_prob: float | None = None
) -> EvalSpec:
    """``run``'s trained agent on ``env`` with the paired disturbance seed and eval duration."""
    task = budget.config().task
    p = task.disturbance_prob if disturbance_prob is None else disturbance_prob
    return EvalSpec(
        "agent",
        env,
        eval_seed(run.seed),
        run=run,
        disturbance_prob=p,
        duration=task.eval_duration,
    )


def classical_eval(
    budget: Budget,
    controller: str,
    env: str,
    seed: int,
    model_error: float = 0.0,
    disturbance_prob: float | None = None,
) -> EvalSpec:
    """A classical controller (pid, smc) on ``env`` with the paired disturbance seed."""
    task = budget.config().task
    p = task.disturbance_prob if disturbance_prob is None else disturbance_prob
    return EvalSpec(
        controller,
        env,
        eval_seed(seed),
        model_error=model_error,
        disturbance_prob=p,
        duration=task.eval_duration,
    )


def median_index(values: Sequence[float]) -> int:
    """Index of the (lower) median of ``values``: the representative seed of a figure.

    >>> median_index([3.0, 1.0, 2.0]), median_index([4.0, 1.0, 3.0, 2.0])
    (2, 3)
    """
    if not values:
        raise ValueError("median_index needs at least one value")
    order = sorted(range(len(values)), key=lambda i: (values[i], i))
    return order[(len(order) - 1) // 2]


def summary_cell(values: NDArray[np.float64], scale: float = 1.0, digits: int = 3) -> str:
    """``mean [low, high]`` of the finite values, or ``n/a`` if there are none."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return "n/a"
    return summarize(finite).format(scale, digits)


def iqm_cell(values: NDArray[np.float64], scale: float = 1.0, digits: int = 4) -> str:
    """The interquartile mean of the finite values, or ``n/a`` if there are none."""
    finite = values[np.isfinite(values)]
    return fmt(interquartile_mean(finite), scale, digits) if finite.size else "n/a"


@dataclass
class Context:
    """Read access to one experiment's finished folders, and where its outputs go."""

    layout: Layout
    """The ``--out`` folder and budget."""
    seeds: int
    """Seeds of this experiment."""
    folder: Path
    """Where its figures, ``report.md`` and ``claims.json`` go."""

    @property
    def budget(self) -> Budget:
        """The budget of every run."""
        return self.layout.budget

    # ---------------------------------------------------------------- evaluations
    def eval_metrics(self, spec: EvalSpec) -> dict[str, Any] | None:
        """``metrics.json`` of a finished evaluation, else None.

        Finished as the runner counts it (:func:`~cmpo.experiments.runner.evaluation_done`):
        an agent's evaluation counts only while its run is finished and is the one evaluated.

        Raises:
            ValueError: If a metric in it is not finite. A finished evaluation's metrics are
                finite (a diverged one scores its errors up to the divergence), and the
                reports read NaN as "not finished": a non-finite value would be dropped as a
                missing seed, so it stops the report instead.
        """
        folder = self.layout.eval_folder(spec)
        run = self.layout.run_folder(spec.run) if spec.run is not None else None
        if not evaluation_done(folder, run):
            return None
        path = folder / "metrics.json"
        metrics = read_json(path)
        if metrics is not None:
            check_finite_metrics(metrics, path)
        return metrics

    def eval_values(
        self, specs: Sequence[EvalSpec], key: str, joint: int | None = None
    ) -> NDArray[np.float64]:
        """Metric ``key`` of each finished evaluation (one joint's, or reduced over joints).

        Missing evaluations are left out, so the array may be shorter than ``specs``.
        """
        values = []
        for spec in specs:
            metrics = self.eval_metrics(spec)
            if metrics is None:
                continue
            values.append(self._metric(spec, metrics, key, joint))
        return np.asarray(values, dtype=np.float64)

    def eval_value(self, spec: EvalSpec, key: str) -> float:
        """Metric ``key`` of one evaluation (NaN if it has not finished)."""
        metrics = self.eval_metrics(spec)
        return self._metric(spec, metrics, key) if metrics is not None else math.nan

    def _metric(
        self, spec: EvalSpec, metrics: Mapping[str, Any], key: str, joint: int | None = None
    ) -> float:
        """One metric of a finished evaluation; a missing one names its ``metrics.json``."""
        try:
            if joint is None:
                return joint_metric(metrics, key)
            if key not in metrics:
                raise ValueError(f"no metric {key!r} among {sorted(metrics)}")
            return float(metrics[key][joint])
        except ValueError as err:
            raise ValueError(f"{self.layout.eval_folder(spec) / 'metrics.json'}: {err}") from None

    def trajectory_file(self, spec: EvalSpec) -> Path:
        """``trajectory.csv`` of an evaluation (it may not exist)."""
        return self.layout.eval_folder(spec) / "trajectory.csv"

    # ---------------------------------------------------------------- runs
    def summary(self, spec: RunSpec) -> dict[str, Any] | None:
        """``summary.json`` of a finished run, else None."""
        return read_json(self.layout.run_folder(spec) / "summary.json")

    def table(self, spec: RunSpec, name: str) -> dict[str, NDArray[np.float64]] | None:
        """A CSV of a run folder (``eval.csv``, ``curiosity.csv``, …) by file name."""
        return read_csv(self.layout.run_folder(spec) / name)

    def curve(
        self, spec: RunSpec, column: str = "return", file: str = "eval.csv", finished: bool = True
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """``(env_steps, column)`` of a run's CSV (per-joint columns reduced); None if absent.

        With ``finished``, only runs with ``summary.json`` count.
        """
        if finished and self.summary(spec) is None:
            return None
        table = self.table(spec, file)
        if table is None or "env_steps" not in table or len(table["env_steps"]) == 0:
            return None
        try:
            y = joint_column(table, column)
        except KeyError:
            if self.summary(spec) is None:
                return None  # an unfinished run may not have logged it yet
            raise ValueError(
                f"{self.layout.run_folder(spec) / file} of a finished run has no column "
                f"{column!r} (columns: {', '.join(table)}): a run of another version?"
            ) from None
        arm = spec.env in VARIANTS  # a Gymnasium run's eval.csv has no diverged column
        if file == "eval.csv" and column == "return" and arm and "diverged" not in table:
            raise ValueError(
                f"{self.layout.run_folder(spec) / file} has no column 'diverged': its diverged "
                "evaluations could not be scored as the worst return (docs/spec-notes.md §60)"
            )
        if file == "eval.csv" and column == "return" and arm and np.any(table["diverged"] > 0):
            # A diverged evaluation's return stops at the divergence: score it as the worst
            # return the evaluation allows (docs/spec-notes.md §60).
            # The declared config (the runner checked config.json against it).
            worst = worst_eval_return(apply_overrides(self.budget.config(), spec.overrides))
            y = score_diverged(y, table["diverged"], worst)
        if file == "eval.csv" and not np.all(np.isfinite(y)):
            # Every evaluation writes finite metrics; a NaN here would otherwise be dropped
            # like a not-yet-logged value of the other files and shorten the curve silently.
            rows = (np.flatnonzero(~np.isfinite(y)) + 2).tolist()
            raise ValueError(
                f"{self.layout.run_folder(spec) / file}: column {column!r} is not finite on "
                f"line(s) {rows}; an evaluation writes finite metrics, so the file was damaged"
                " or written by a bug: delete the run's folder to train it again"
            )
        keep = np.isfinite(y)  # the other files log NaN for "not measured yet"
        return table["env_steps"][keep], y[keep]

    def curves(
        self, specs: Sequence[RunSpec], column: str = "return", file: str = "eval.csv"
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """:meth:`curve` of every finished run among ``specs``."""
        out = []
        for spec in specs:
            c = self.curve(spec, column, file)
            if c is not None and len(c[0]) > 0:
                out.append(c)
        return out

    # ---------------------------------------------------------------- budget
    def budget_info(self, plan: Plan, failed: Sequence[str], invocation_s: float) -> dict[str, Any]:
        """The budget section of a report: steps, seeds, preset, wall-clock, machine."""
        summaries = [s for s in (self.summary(r) for r in plan.runs) if s is not None]
        evals_done = sum(self.eval_metrics(e) is not None for e in plan.evals)
        machines = sorted({str(s.get("machine", "?")) for s in summaries})
        codes = Counter(describe(s.get("code")) for s in summaries)
        here = f"{platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
        return {
            "budget": self.budget.describe(),
            "preset": self.budget.preset,
            "seeds": self.seeds,
            "runs": len(plan.runs),
            "runs_done": len(summaries),
            "evals": len(plan.evals),
            "evals_done": evals_done,
            "env_steps": int(sum(int(s.get("env_steps", 0)) for s in summaries)),
            "wall_time_s": float(sum(float(s.get("wall_time_s", 0.0)) for s in summaries)),
            "invocation_s": round(invocation_s),  # whole seconds: a re-plot writes 0
            "machine": "; ".join(machines) if machines else here,
            "code": ", ".join(f"{c} ({n} runs)" for c, n in sorted(codes.items())),
            "report_machine": here,
            "failed": list(failed),
        }


def tracking_table(ctx: Context, groups: Mapping[str, Sequence[EvalSpec]]) -> str:
    """Markdown table of SPEC §4's metrics (mean [95 % CI] over seeds) per controller group."""
    header = [
        "controller",
        "n",
        "rmse₁ [mrad]",
        "rmse₂ [mrad]",
        "rmse [mrad]",
        "max|e| [mrad]",
        "input cost [N²m²]",
        "input fluct. [N·m]",
        "saturated [%]",
        "return",
    ]
    rows = []
    for label, specs in groups.items():
        n = len(ctx.eval_values(specs, "rmse"))
        rows.append(
            [
                label,
                f"{n}/{len(specs)}",
                summary_cell(ctx.eval_values(specs, "rmse", 0), MRAD),
                summary_cell(ctx.eval_values(specs, "rmse", 1), MRAD),
                summary_cell(ctx.eval_values(specs, "rmse"), MRAD),
                summary_cell(ctx.eval_values(specs, "max_abs_error"), MRAD),
                summary_cell(ctx.eval_values(specs, "input_cost"), 1.0, 4),
                summary_cell(ctx.eval_values(specs, "input_fluctuation")),
                summary_cell(ctx.eval_values(specs, "saturation_fraction"), 100.0),
                summary_cell(ctx.eval_values(specs, "return"), 1.0, 4),
            ]
        )
    return markdown_table(header, rows)


def representative(ctx: Context, specs: Sequence[EvalSpec], key: str = "rmse") -> int | None:
    """Index (into ``specs``) of the finished evaluation with the median ``key``; None if none."""
    done = [(i, ctx.eval_value(s, key)) for i, s in enumerate(specs)]
    done = [(i, v) for i, v in done if math.isfinite(v)]
    if not done:
        return None
    return done[median_index([v for _, v in done])][0]


def median_tracking(
    ctx: Context,
    anchor: Sequence[EvalSpec],
    groups: Mapping[str, Sequence[EvalSpec]],
    name: str,
    title: Callable[[int], str],
) -> str | None:
    """The tracking figure (Fig. 4 layout) of ``groups`` at the median seed.

    The seed is the one whose ``anchor`` evaluation has the median rmse
    (:func:`representative`); each group contributes its evaluation at that index, under its
    label. ``title(i)`` titles the figure. Returns the file name written in ``ctx.folder``, or
    None when no evaluation has finished.
    """
    i = representative(ctx, anchor)
    if i is None:
        return None
    path = ctx.folder / name
    files = {label: ctx.trajectory_file(specs[i]) for label, specs in groups.items()}
    return path.name if tracking_from_files(files, path, title(i)) is not None else None


class Experiment(ABC):
    """One paper claim group: its runs, how to analyse them, and its report."""

    name: ClassVar[str]
    """Name on the command line (``cmpo experiment NAME``)."""
    claims: ClassVar[tuple[str, ...]]
    """Claim ids of SPEC §8 it measures."""
    default_seeds: ClassVar[int] = 3
    """Seeds when ``--seeds`` is not given."""
    summary: ClassVar[str] = ""
    """One line for ``--help`` and the docs."""

    def members(self) -> list[Experiment]:
        """The experiments it consists of (itself; ``all`` lists every one)."""
        return [self]

    @abstractmethod
    def declare(self, seeds: int, budget: Budget) -> Plan:
        """The runs and evaluations for ``seeds`` seeds under ``budget``."""

    @abstractmethod
    def analyse(self, ctx: Context) -> list[ClaimResult]:
        """Claims with verdicts, tables and figures (written to ``ctx.folder``)."""


def values_text(values: NDArray[np.float64], scale: float = 1.0) -> str:
    """Per-seed values, for notes: ``[1.2, 3.4]``."""
    return "[" + ", ".join(fmt(float(v), scale) for v in values) + "]"


def settling_times(
    ctx: Context, specs: Sequence[EvalSpec], band: float
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Settling time of each finished evaluation: when every ``|e_j|`` stays within ``band``.

    A run that never settles counts as its whole duration (a censored value), so that the
    comparison stays finite; the second array flags those censored values.
    """
    from cmpo.experiments.results import read_trajectory
    from cmpo.experiments.stats import settling_time

    out, censored = [], []
    for spec in specs:
        record = read_trajectory(ctx.trajectory_file(spec))
        if record is None:
            continue
        t, end = settling_time(record.t, record.error, band), float(record.t[-1])
        out.append(min(t, end))
        censored.append(not t < end)
    return np.asarray(out, dtype=np.float64), np.asarray(censored, dtype=bool)


def settling_cell(times: NDArray[np.float64], censored: NDArray[np.bool_]) -> str:
    """A settling-time cell that says how many evaluations never settled."""
    if times.size and censored.all():
        return f"never within {times.max():.3g} s (all {times.size} censored)"
    cell = summary_cell(times)
    return f"{cell} ({int(censored.sum())} censored)" if censored.any() else cell


def paired_values(
    ctx: Context, a: Sequence[EvalSpec], b: Sequence[EvalSpec], key: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Metric ``key`` of ``a[i]`` and ``b[i]`` for the seeds ``i`` where both have finished."""
    xs, ys = [], []
    for spec_a, spec_b in zip(a, b, strict=True):
        x, y = ctx.eval_value(spec_a, key), ctx.eval_value(spec_b, key)
        if math.isfinite(x) and math.isfinite(y):
            xs.append(x)
            ys.append(y)
    return np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
