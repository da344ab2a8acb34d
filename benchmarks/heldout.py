"""Held-out evaluation of trained agents: SPEC's task on disturbance seeds training never saw.

Each run folder's final agent (and the shipped tuned PID, for reference) runs the 30 s
evaluation of ``cmpo evaluate`` on ``basic`` with seeds 20 000…20 004 by default. The return is
scored with SPEC's reward whatever reward the run trained on, so that runs with another reward
shape compare. One table row per run: rmse per joint (mean over seeds), the range of the mean
rmse over seeds, the mean return, and the mean Kp, Ki and Kd the controller applied after 5 s.

With ``--summary``, per algorithm over its runs: the mean rmse difference to the PID (mean over
held-out seeds, then over runs) with a 95 % bootstrap interval over the runs, and how many runs
are below the PID on average and on every held-out seed; then, for each pair of algorithms,
the difference paired by training seed over their shared seeds. ``--group variant`` takes an
algorithm with its options as a group (two CMPO variants are then compared and paired).

With ``--best`` each run's ``best/`` policy (the periodic evaluation with the highest return,
``train.keep_best``) is evaluated instead of its final agent.

``.venv/bin/python benchmarks/heldout.py runs/int/sac-* [--best] [--seeds 20000 …] [--out F.md]``
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np
from sac_variants import emit, group_name, natural_key, run_folders_parser, run_label

from cmpo.cli import configure_torch
from cmpo.evaluation.evaluate import build_controller, evaluation_config
from cmpo.evaluation.metrics import record_metrics
from cmpo.evaluation.rollout import rollout
from cmpo.experiments.stats import bootstrap_ci, bootstrap_diff_ci

SEEDS = (20_000, 20_001, 20_002, 20_003, 20_004)


def scores(
    controller: object, seeds: list[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per seed: rmse per joint [rad] ``[seeds, 2]``, return, diverged; mean gains after 5 s.

    Returns ``(rmse, returns, gains [6], diverged [seeds])``.
    """
    config = evaluation_config("basic")
    rmse, returns, gains, diverged = [], [], [], []
    for seed in seeds:
        record = rollout(controller, config, seed)  # type: ignore[arg-type]
        metrics = record_metrics(record, config.dt)
        rmse.append(np.asarray(metrics["rmse"], dtype=float))
        returns.append(float(metrics["return"]))
        after = record.gains[record.t > 5.0]  # empty if the arm diverged before 5 s
        gains.append(after.mean(axis=0) if len(after) else np.full(6, np.nan))
        diverged.append(bool(record.diverged))
    return np.array(rmse), np.array(returns), np.mean(gains, axis=0), np.array(diverged)


def label(folder: Path) -> str:
    """The run's algorithm, seed and options as differences from its preset."""
    algo, options, seed = run_label(folder)
    return f"{algo} seed {seed}: {options}"


def row(
    name: str,
    rmse: np.ndarray,
    returns: np.ndarray,
    gains: np.ndarray,
    *_: object,
    digits: int = 2,
) -> str:
    """One markdown row (mrad; the rmse with ``digits`` decimals)."""
    per_joint = 1e3 * rmse.mean(axis=0)
    mean = 1e3 * rmse.mean(axis=1)
    if np.isnan(gains).any():  # some seed diverged before 5 s
        kp = ki = kd = "— (diverged before 5 s)"
    else:
        kp, ki = f"{gains[0]:.0f} / {gains[1]:.0f}", f"{gains[2]:.0f} / {gains[3]:.0f}"
        kd = f"{gains[4]:.1f} / {gains[5]:.1f}"
    return (
        f"| {name} | {per_joint[0]:.{digits}f} / {per_joint[1]:.{digits}f} "
        f"| {mean.min():.{digits}f}–{mean.max():.{digits}f} "
        f"| {mean.mean():.{digits}f} | {returns.mean():.1f} | {kp} | {ki} | {kd} |"
    )


def paired_row(
    name: str, rmse: np.ndarray, returns: np.ndarray, pid: tuple[np.ndarray, np.ndarray]
) -> str:
    """Per held-out seed, this controller minus the tuned PID: rmse [mrad] and return."""
    d_rmse = 1e3 * (rmse.mean(axis=1) - pid[0].mean(axis=1))
    d_return = returns - pid[1]
    return (
        f"| {name} | {d_rmse.mean():+.4f} | {d_rmse.min():+.4f} … {d_rmse.max():+.4f} "
        f"| {int((d_rmse < 0).sum())} / {len(d_rmse)} | {d_return.mean():+.2f} "
        f"| {int((d_return > 0).sum())} / {len(d_return)} |"
    )


def summary_lines(runs: list[tuple[str, str, np.ndarray]], pid_rmse: float) -> list[str]:
    """Per algorithm and per pair of algorithms, the runs' differences to the PID.

    ``runs`` holds ``(algo, seed, d)`` per run, ``d`` its mean-rmse difference to the PID on
    each held-out seed [mrad]; ``pid_rmse`` the PID's mean [mrad], for the percentages.
    Intervals: 95 % percentile bootstrap over the runs (10 000 resamples, seed 0), which are
    taken in seed order: the result does not depend on the order of ``runs``.
    """
    out = [
        "",
        "Per algorithm, over its runs (difference = run minus PID, mean over the held-out seeds; "
        "95 % bootstrap interval over runs):",
        "",
        "| algorithm | runs | seeds | mean difference [mrad] | 95 % interval [mrad] "
        "| in % of the PID | below the PID on average | below on every held-out seed |",
        "|---|---:|---|---:|---|---|---:|---:|",
    ]
    by_algo: dict[str, dict[str, float]] = {}
    for algo in sorted({a for a, _, _ in runs}):
        # in seed order (ties by value), so the bootstrap does not depend on folder names
        mine = sorted(
            ((seed, d) for a, seed, d in runs if a == algo),
            key=lambda run: (int(run[0]), tuple(run[1])),
        )
        means = np.array([d.mean() for _, d in mine])
        low, high = bootstrap_ci(means)
        pct = 100 * means.mean() / pid_rmse
        seeds = ", ".join(sorted({seed for seed, _ in mine}, key=int))
        out.append(
            f"| {algo} | {len(mine)} | {seeds} | {means.mean():+.4f} | [{low:+.4f}, {high:+.4f}] "
            f"| {pct:+.2f} % [{100 * low / pid_rmse:+.2f}, {100 * high / pid_rmse:+.2f}] "
            f"| {int((means < 0).sum())} / {len(mine)} "
            f"| {sum(bool((d < 0).all()) for _, d in mine)} / {len(mine)} |"
        )
        if len({seed for seed, _ in mine}) == len(mine):  # one run per seed: pairable
            by_algo[algo] = {seed: float(d.mean()) for seed, d in mine}
    pairs = list(itertools.combinations(sorted(by_algo), 2))
    if not pairs:
        return out
    out += [
        "",
        "Paired by training seed (A minus B over the seeds both ran; 95 % paired bootstrap):",
        "",
        "| A minus B | shared seeds | mean [mrad] | 95 % interval [mrad] | seeds A lower |",
        "|---|---:|---:|---|---:|",
    ]
    for a, b in pairs:
        shared = sorted(set(by_algo[a]) & set(by_algo[b]), key=int)
        if not shared:
            continue
        x = np.array([by_algo[a][s] for s in shared])
        y = np.array([by_algo[b][s] for s in shared])
        low, high = bootstrap_diff_ci(x, y, paired=True)
        out.append(
            f"| {a} minus {b} | {len(shared)} | {(x - y).mean():+.4f} | [{low:+.4f}, {high:+.4f}] "
            f"| {int((x < y).sum())} / {len(shared)} |"
        )
    return out


def heldout_parser(doc: str | None) -> argparse.ArgumentParser:
    """Run folders, ``--out``, ``--seeds`` (held-out by default) and ``--best``."""
    parser = run_folders_parser(doc)
    parser.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    parser.add_argument("--best", action="store_true", help="evaluate each run's best/ policy")
    return parser


def main() -> None:
    """Evaluate every folder and print (optionally write) the table."""
    parser = heldout_parser(__doc__)
    parser.add_argument("--digits", type=int, default=2, help="decimals of the rmse [mrad]")
    parser.add_argument(
        "--paired", action="store_true", help="add each controller's per-seed difference to the PID"
    )
    parser.add_argument(
        "--summary", action="store_true", help="per algorithm and per pair: bootstrap intervals"
    )
    args = parser.parse_args()
    configure_torch()
    start = time.perf_counter()
    lines = [
        f"Held-out evaluation on `basic`, 30 s, seeds {', '.join(map(str, args.seeds))}; "
        "return in SPEC's reward"
        + ("; each run's best/ policy (highest periodic-evaluation return)." if args.best else "."),
        "",
        "| controller | rmse joint 1 / joint 2 [mrad] | mean rmse over seeds, range [mrad] "
        "| mean rmse [mrad] | mean return | Kp1 / Kp2 after 5 s | Ki1 / Ki2 after 5 s "
        "| Kd1 / Kd2 after 5 s |",
        "|---|---|---|---:|---:|---|---|---|",
    ]
    pid = build_controller("pid", evaluation_config("basic"))
    pid_scores = scores(pid, args.seeds)
    lines.append(row("tuned PID (shipped gains)", *pid_scores, digits=args.digits))
    paired = [
        "",
        "Paired with the tuned PID on each held-out seed (controller minus PID):",
        "",
        "| controller | mean rmse difference [mrad] | range over seeds | seeds below the PID "
        "| mean return difference | seeds above the PID |",
        "|---|---:|---|---:|---:|---:|",
    ]
    runs: list[tuple[str, str, np.ndarray]] = []
    for folder in sorted(args.folders, key=natural_key):
        if not (folder / "summary.json").is_file():
            print(f"{folder}: unfinished, skipped")
            continue
        algo, options, seed = run_label(folder)
        name = f"{algo} seed {seed}: {options} (`{folder.name}`)"  # label(), read once
        source = folder
        if args.best:
            if not (folder / "best" / "best.json").is_file():
                print(f"{folder}: no best/ policy (trained without train.keep_best), skipped")
                continue
            source = folder / "best"
            kept = json.loads((source / "best.json").read_text())["env_steps"]
            name += f", best eval at {kept} steps"
        agent = build_controller("agent", evaluation_config("basic"), run=source)
        agent_scores = scores(agent, args.seeds)
        lines.append(row(name, *agent_scores, digits=args.digits))
        print(lines[-1], flush=True)
        if args.paired:
            paired.append(paired_row(name, agent_scores[0], agent_scores[1], pid_scores[:2]))
        d = 1e3 * (agent_scores[0].mean(axis=1) - pid_scores[0].mean(axis=1))
        runs.append((group_name(algo, options, args.group), seed, d))
    count = len(lines) - 5
    if args.paired:
        lines += paired
    if args.summary and runs:
        lines += summary_lines(runs, 1e3 * float(pid_scores[0].mean()))
    lines += ["", f"{time.perf_counter() - start:.0f} s for {count} controllers."]
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
