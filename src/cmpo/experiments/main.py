"""``cmpo experiment NAME``: declare the runs, run what is not done, analyse, report.

Re-running a finished experiment starts no subprocess (and no Ray): it re-reads the folders
and redraws the figures and reports.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cmpo.experiments.base import Context, Experiment
from cmpo.experiments.registry import BUILTIN_EXPERIMENTS, get_experiment
from cmpo.experiments.report import ClaimResult, write_experiment_report, write_top_report
from cmpo.experiments.runner import (
    BACKENDS,
    Outcome,
    build_jobs,
    check_existing,
    check_startable,
    plan_states,
    run_jobs,
)
from cmpo.experiments.spec import Budget, Layout, Plan, override_args
from cmpo.io import check_output_folder

__all__ = ["ExperimentResult", "run_experiment"]


@dataclass
class ExperimentResult:
    """What one invocation did: job outcomes, claims per experiment, reports written."""

    name: str
    """The experiment run."""
    out: Path
    """Its output folder (absolute)."""
    plan: Plan
    """Everything it declared."""
    states: dict[str, str]
    """Each job's state before this invocation: done, partial or missing."""
    outcomes: dict[str, Outcome] = field(default_factory=dict)
    """Each job's outcome (empty for a dry run)."""
    claims: dict[str, list[ClaimResult]] = field(default_factory=dict)
    """Experiment name → its claims."""
    reports: list[Path] = field(default_factory=list)
    """report.md files written (and REPORT.md last)."""

    @property
    def failed(self) -> list[Outcome]:
        """Jobs that failed or were blocked by a failed dependency."""
        return [o for o in self.outcomes.values() if not o.ok]


#: The most seeds an experiment takes: its plan (runs x evaluations) is built in memory at once,
#: and 1 000 quick runs are weeks of one core.
MAX_SEEDS = 1000


def _check_int(name: str, value: Any, minimum: int, maximum: int | None = None) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} {value!r}: expected an integer >= {minimum}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} {value!r}: expected an integer in [{minimum}, {maximum:,}]")


def _command_text(
    name: str, seeds: int, budget: Budget, out: str, backend: str | None = None
) -> str:
    """The command that reproduces a report: ``cmpo experiment …`` or ``run_experiment(…)``.

    The call is for an experiment added with ``register_experiment``: the command line lists
    only the built-in ones.
    """
    if name not in BUILTIN_EXPERIMENTS:
        options = [f"seeds={seeds}", f"preset={budget.preset!r}"]
        if budget.overrides:
            options.append(f"overrides={list(budget.overrides)!r}")
        if backend is not None and backend != "local":
            options.append(f"backend={backend!r}")
        return f"run_experiment({name!r}, {out!r}, {', '.join(options)})"
    parts = ["cmpo", "experiment", name, "--seeds", str(seeds), "--preset", budget.preset]
    if budget.overrides:
        parts.append("--override")
        for key, value in budget.overrides:
            text = ",".join(override_args([(key, value)])[1:]) or str(value)
            parts.append(f"{key}={text}")
    if backend is not None and backend != "local":
        parts += ["--backend", backend]
    parts += ["--out", out]
    return shlex.join(parts)


def run_experiment(
    name: str,
    out: str | Path,
    seeds: int | None = None,
    preset: str = "quick",
    backend: str = "local",
    jobs: int | None = None,
    retries: int = 1,
    overrides: Iterable[tuple[str, Any]] = (),
    command: Sequence[str] | None = None,
    dry_run: bool = False,
    report_only: bool = False,
    echo: Callable[[str], None] | None = None,
) -> ExperimentResult:
    """Run experiment ``name`` into ``out``: train and evaluate what is missing, then report.

    Args:
        name: One of :data:`cmpo.experiments.registry.EXPERIMENTS` (``all`` for every one).
        out: Output folder; runs, evaluations, logs, figures and reports go under it.
        seeds: Seeds ``0 … seeds−1`` (default: each experiment's own, 5 or 3).
        preset: ``cmpo train`` preset (quick, paper or pid-start).
        backend: ``local`` (a pool of subprocesses) or ``ray`` (Ray Tune trials).
        jobs: Subprocesses (or Ray CPUs) at once (default: ``os.cpu_count()``).
        retries: Retries of a failed job before it is reported as failed.
        overrides: ``(dotted field, value)`` applied to every run (e.g. a tiny test budget).
        command: The ``cmpo`` command line (default: ``python -m cmpo.cli``).
        dry_run: Only list the jobs and their states.
        report_only: Start nothing; write the reports from what has finished (an interim
            report while the runs go on elsewhere; a report is marked interim while any of its
            experiment's runs or evaluations is missing). A report that records more finished
            runs and evaluations than are finished under ``out`` is kept; with none finished at
            all it raises ``ValueError`` and writes nothing.
        echo: Progress messages (default: stderr).

    Returns:
        The :class:`ExperimentResult`; failed jobs are in ``failed`` and in the reports.
    """
    say = echo or (lambda msg: print(msg, file=sys.stderr, flush=True))
    experiment = get_experiment(name)
    _check_int("--seeds", seeds, 1, MAX_SEEDS)
    _check_int("--jobs", jobs, 1)
    _check_int("--retries", retries, 0)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    check_output_folder(out)  # a file named as --out: before any plan lists paths under it
    budget = Budget(preset, tuple(overrides))
    layout = Layout(Path(out), budget)
    members: list[Experiment] = experiment.members()
    member_seeds = {m.name: seeds if seeds is not None else m.default_seeds for m in members}
    member_plans = {m.name: m.declare(member_seeds[m.name], budget) for m in members}
    plan = Plan()
    for p in member_plans.values():
        plan = plan + p
    jobs_list = build_jobs(plan, layout)
    check_existing(plan, layout)
    states: dict[str, str] = dict(plan_states(jobs_list))
    counts = {s: sum(v == s for v in states.values()) for s in ("done", "partial", "missing")}
    say(
        f"experiment {name}: {_count(len(plan.runs), 'run')} and "
        f"{_count(len(plan.evals), 'evaluation')} under "
        f"{layout.out} ({budget.describe()}): {counts['done']} done, {counts['partial']} "
        + (
            f"partial, {counts['missing']} missing (--report-only starts nothing)"
            if report_only
            else f"partial (resumed), {counts['missing']} to start"
        )
    )
    if report_only and counts["done"] == 0 and not dry_run:
        raise ValueError(
            f"--report-only: none of experiment {name}'s {len(jobs_list)} runs and evaluations "
            f"under {layout.out} has finished, so there is nothing to report; the reports "
            f"there are left as they are (train with `cmpo experiment {name} --out OUT`, or "
            "give the --out that holds the runs)"
        )
    result = ExperimentResult(name, layout.out, plan, states)
    if dry_run:
        for job in jobs_list:
            say(f"  {states[job.key]:8s} {job.kind:9s} {job.folder}")
        return result
    begin = time.perf_counter()
    if not report_only:
        check_startable(plan, layout)  # a bad --override fails here, before any job
        result.outcomes = run_jobs(
            jobs_list, backend, jobs, retries, command, say, storage=layout.out / "ray"
        )
    invocation = time.perf_counter() - begin
    errors = []
    for member in members:
        member_keys = [j.key for j in build_jobs(member_plans[member.name], layout)]
        folder = layout.experiment_folder(member.name)
        finished = sum(states[k] == "done" for k in member_keys)
        recorded = _recorded_finished(folder)
        if report_only and recorded is not None and recorded > finished:
            say(
                f"{member.name}: its report records {recorded} finished runs and evaluations, "
                f"{finished} are finished here: kept as it is"
            )
            continue
        ctx = Context(layout, member_seeds[member.name], folder)
        ctx.folder.mkdir(parents=True, exist_ok=True)
        failed = [
            f"{result.outcomes[k].status} {k}"
            for k in member_keys
            if k in result.outcomes and not result.outcomes[k].ok
        ]
        try:
            claims = member.analyse(ctx)
        except Exception as err:  # report the others; re-raised below
            errors.append(f"{member.name}: {err!r}")
            say(f"analysis of {member.name} failed:\n{traceback.format_exc()}")
            continue
        result.claims[member.name] = claims
        info = ctx.budget_info(member_plans[member.name], failed, invocation)
        info["interim"] = report_only and finished < len(member_keys)
        text = _command_text(member.name, member_seeds[member.name], budget, str(out), backend)
        result.reports.append(write_experiment_report(ctx.folder, member.name, claims, info, text))
        for claim in claims:
            say(f"{claim.claim}: {claim.verdict}")
    result.reports.append(write_top_report(layout.out))
    say(f"wrote {', '.join(str(p) for p in result.reports)}")
    if errors:
        raise RuntimeError("analysis failed for " + "; ".join(errors))
    return result


def _count(n: int, noun: str) -> str:
    """``n`` and ``noun``, plural unless one.

    >>> _count(1, "run"), _count(0, "evaluation")
    ('1 run', '0 evaluations')
    """
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _recorded_finished(folder: Path) -> int | None:
    """Finished runs plus evaluations that ``folder/claims.json`` records (None: no report)."""
    path = folder / "claims.json"
    if not path.is_file():
        return None
    try:
        budget = json.loads(path.read_text())["budget"]
        return int(budget["runs_done"]) + int(budget["evals_done"])
    except (ValueError, KeyError, TypeError):  # unreadable: rewritten like a missing one
        return None
