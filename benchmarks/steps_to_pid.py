"""Env steps until a run's periodic evaluation tracks at least as well as the tuned PID.

Issue 5 asks for CMPO's eval rmse at most the tuned PID's, "reached in fewer env steps than
MBPO and SAC". For each run folder this reads ``eval.csv`` (the joint mean of ``rmse_1``,
``rmse_2``) and compares it with the tuned PID on the same evaluation task and seed (the run's
own, ``arm_task(config, evaluation=True)`` with ``task.eval_seed``): one row per run with the
curve, the first evaluation at or below the PID, the evaluation from which every later one
is (the PID level *held*), the first at least ``--margin`` % below it, and how many of the
evaluations are at or below it. The evaluation grid (``train.eval_every``) is the resolution.
From the PID start the first column mostly measures holding the PID, not reaching it; the
margin column asks for tracking better than it. Below the rows, per algorithm: how many runs
reach the margin and the median step at which they do, and, for each pair of algorithms, on how
many shared seeds one reaches it first (a run that never does counts as later than any step).

``.venv/bin/python benchmarks/steps_to_pid.py runs/s17/*-h1e90-s? [--out F.md] [--plot F.png]``
(``--plot``: every run's curve, one colour per algorithm, each algorithm's median curve, and
each PID level dashed; ``--margin 0`` makes the margin column and summary "at or below";
``--group variant`` summarises and colours per algorithm and options, e.g. two CMPO variants).
"""

from __future__ import annotations

import functools
import itertools
import time
from pathlib import Path

import numpy as np
from sac_variants import (
    emit,
    eval_rows,
    group_name,
    joint_rmse_mrad,
    natural_key,
    run_folders_parser,
    run_label,
)

from cmpo.cli import configure_torch
from cmpo.engine.run import arm_task, read_config
from cmpo.envs.config import TrackingConfig
from cmpo.evaluation.evaluate import build_controller
from cmpo.evaluation.metrics import record_metrics
from cmpo.evaluation.rollout import rollout
from cmpo.experiments.figures import ALGO_COLOURS


@functools.cache
def _pid_rmse(task: TrackingConfig, seed: int) -> float:
    record = rollout(build_controller("pid", task), task, seed)
    return 1e3 * float(np.mean(record_metrics(record, task.dt)["rmse"]))


def pid_rmse(folder: Path) -> float:
    """The tuned PID's joint-mean rmse [mrad] on the run's own periodic evaluation.

    Computed once per task and seed: runs that share them share the PID's rollout.
    """
    config = read_config(folder)
    return _pid_rmse(arm_task(config, evaluation=True), config.task.eval_seed)


def _thousands(x: float) -> str:
    """``x`` rounded, its thousands separated by spaces (12 500)."""
    return f"{x:,.0f}".replace(",", " ")


def _steps(steps: list[int]) -> str:
    """The first of ``steps`` with thin-space thousands, or "never"."""
    return _thousands(steps[0]) if steps else "never"


def main() -> None:
    """One row per run folder."""
    parser = run_folders_parser(__doc__)
    parser.add_argument("--plot", type=Path, help="write the curves to this PNG")
    parser.add_argument("--ylim", type=float, nargs=2, default=(1.6, 2.4), help="mrad")
    parser.add_argument(
        "--margin", type=float, default=2.0, help="percent below the PID for the margin column"
    )
    args = parser.parse_args()
    curves: list[tuple[str, list[int], list[float], float]] = []
    reached: dict[tuple[str, str], list[int | None]] = {}
    configure_torch()
    start = time.perf_counter()
    lines = [
        "Periodic evaluations (joint-mean rmse after 5 s, mrad) against the tuned PID on the "
        "same task and seed.",
        "",
        "| run | seed | PID [mrad] | evaluations [mrad] | first at or below the PID (env steps) "
        f"| held at or below the PID from | first {args.margin:g} % or more below the PID "
        "| evaluations at or below the PID |",
        "|---|---:|---:|---|---:|---:|---:|---:|",
    ]
    for folder in sorted(args.folders, key=natural_key):
        rows = eval_rows(folder)
        if not rows:
            print(f"{folder}: no eval.csv, skipped")
            continue
        steps = [int(float(r["env_steps"])) for r in rows]
        rmse = [joint_rmse_mrad(r) for r in rows]
        pid = pid_rmse(folder)
        pairs = list(zip(steps, rmse, strict=True))
        below = [s for s, x in pairs if x <= pid]
        algo, options, seed = run_label(folder)
        group = group_name(algo, options, args.group)
        curve = ", ".join(f"{x:.3f}" for x in rmse)
        better = [s for s, x in pairs if x <= pid * (1 - args.margin / 100)]
        above = [s for s, x in pairs if x > pid]
        held = [s for s in below if not above or s > above[-1]]
        lines.append(
            f"| {algo} `{folder.name}` | {seed} | {pid:.3f} | {curve} | {_steps(below)} "
            f"| {_steps(held)} | {_steps(better)} | {len(below)} / {len(rmse)} |"
        )
        print(lines[-1], flush=True)
        curves.append((group, steps, rmse, pid))
        reached.setdefault((group, seed), []).append(better[0] if better else None)
    lines += ["", *margin_summary(reached, args.margin)]
    lines += ["", f"{time.perf_counter() - start:.0f} s."]
    emit("\n".join(lines) + "\n", args.out)
    if args.plot:
        plot(curves, args.plot, args.ylim)


def _later(a: int | None, b: int | None) -> bool:
    """Whether step ``a`` comes after ``b``; None (never reached) comes after every step."""
    return b is not None and (a is None or a > b)


def margin_summary(reached: dict[tuple[str, str], list[int | None]], margin: float) -> list[str]:
    """Per algorithm and per pair of algorithms, when the runs first track ``margin`` % below.

    ``reached[(algo, seed)]`` holds, per run, the first evaluation step at least ``margin`` %
    below the PID (None: never). The pairwise counts go by seed, so they need one run per
    algorithm and seed; with more they are left out and the reason is said.
    """
    algos = sorted({algo for algo, _ in reached})
    out = [
        f"Per algorithm: the first evaluation {margin:g} % or more below the PID.",
        "",
        "| algorithm | runs | reach it | median step of those that do | seeds |",
        "|---|---:|---:|---:|---|",
    ]
    for algo in algos:
        runs = [(seed, s) for (a, seed), ss in sorted(reached.items()) if a == algo for s in ss]
        hit = [s for _, s in runs if s is not None]
        median = _thousands(float(np.median(hit))) if hit else "none"
        listed = ", ".join(sorted({seed for seed, _ in runs}, key=int))
        out.append(f"| {algo} | {len(runs)} | {len(hit)} | {median} | {listed} |")
    if any(len(steps) > 1 for steps in reached.values()):
        return [*out, "", "Pairwise counts left out: more than one run of an algorithm on a seed."]
    out += [
        "",
        "Paired by seed (earlier / same step / later, never reached counting as later):",
        "",
        "| A against B | shared seeds | A earlier | same | A later |",
        "|---|---:|---:|---:|---:|",
    ]
    for a, b in itertools.combinations(algos, 2):
        shared = {s for x, s in reached if x == a} & {s for x, s in reached if x == b}
        seeds = sorted(shared, key=int)
        pairs = [(reached[(a, s)][0], reached[(b, s)][0]) for s in seeds]
        earlier = sum(_later(y, x) for x, y in pairs)
        later = sum(_later(x, y) for x, y in pairs)
        out.append(
            f"| {a} against {b} | {len(seeds)} | {earlier} | {len(seeds) - earlier - later} "
            f"| {later} |"
        )
    return out


def plot(curves: list[tuple[str, list[int], list[float], float]], out: Path, ylim: tuple) -> None:
    """Every run's evaluations (thin) and each group's median (bold), PID level dashed.

    The median is over a group's runs on its most common evaluation grid (finished runs).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(dict.fromkeys(group for group, *_ in curves))
    colours = {a: c for a, c in ALGO_COLOURS.items() if a != "pid"}  # as in the experiments
    variants = any(g not in colours for g in groups)
    if variants:  # --group variant: one colour each, the long labels below the axes
        colours = {g: f"C{i % 10}" for i, g in enumerate(groups)}
    fig, ax = plt.subplots(figsize=(7, 4 + 0.3 * len(groups) * variants))
    for group, steps, rmse, pid in curves:
        ax.plot(steps, rmse, marker="o", ms=2, color=colours[group], lw=0.6, alpha=0.35)
        ax.axhline(pid, color="k", ls="--", lw=0.8)
    for group in groups:
        grids = [tuple(steps) for g, steps, *_ in curves if g == group]
        grid = max(set(grids), key=grids.count)  # the most common grid (finished runs)
        same = [rmse for g, steps, rmse, _ in curves if g == group and tuple(steps) == grid]
        median = np.median(np.array(same), axis=0)
        label = f"{group if variants else group.upper()} (median of {len(same)})"
        ax.plot(grid, median, marker="o", ms=4, color=colours[group], lw=2.2, label=label)
    ax.set_ylim(*ylim)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval rmse after 5 s, joint mean [mrad]")
    ax.set_title("periodic evaluations (dashed: the tuned PID)")
    if variants:
        ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.15))
    else:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
