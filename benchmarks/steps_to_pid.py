"""Env steps until a run's periodic evaluation tracks at least as well as the tuned PID.

Issue 5 asks for CMPO's eval rmse at most the tuned PID's, "reached in fewer env steps than
MBPO and SAC". For each run folder this reads ``eval.csv`` (the joint mean of ``rmse_1``,
``rmse_2``) and compares it with the tuned PID on the same evaluation task and seed (the run's
own, ``arm_task(config, evaluation=True)`` with ``task.eval_seed``): one row per run with the
curve, the first evaluation at or below the PID, and how many of the evaluations are. The
evaluation grid (``train.eval_every``) is the resolution.

``.venv/bin/python benchmarks/steps_to_pid.py runs/s17/*-h1e90-s? [--out F.md]``
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import numpy as np
from sac_variants import emit, run_folders_parser, run_label

from cmpo.cli import configure_torch
from cmpo.engine.run import arm_task, read_config
from cmpo.evaluation.evaluate import build_controller
from cmpo.evaluation.metrics import record_metrics
from cmpo.evaluation.rollout import rollout


def pid_rmse(folder: Path) -> float:
    """The tuned PID's joint-mean rmse [mrad] on the run's own periodic evaluation."""
    config = read_config(folder)
    task = arm_task(config, evaluation=True)
    record = rollout(build_controller("pid", task), task, config.task.eval_seed)
    return 1e3 * float(np.mean(record_metrics(record, task.dt)["rmse"]))


def main() -> None:
    """One row per run folder."""
    args = run_folders_parser(__doc__).parse_args()
    configure_torch()
    start = time.perf_counter()
    lines = [
        "Periodic evaluations (joint-mean rmse after 5 s, mrad) against the tuned PID on the "
        "same task and seed.",
        "",
        "| run | seed | PID [mrad] | evaluations [mrad] | first at or below the PID (env steps) "
        "| evaluations at or below the PID |",
        "|---|---:|---:|---|---:|---:|",
    ]
    for folder in sorted(args.folders):
        path = folder / "eval.csv"
        if not path.is_file():
            print(f"{folder}: no eval.csv, skipped")
            continue
        with path.open() as f:
            rows = list(csv.DictReader(f))
        steps = [int(float(r["env_steps"])) for r in rows]
        rmse = [500.0 * (float(r["rmse_1"]) + float(r["rmse_2"])) for r in rows]
        pid = pid_rmse(folder)
        below = [s for s, x in zip(steps, rmse, strict=True) if x <= pid]
        algo, _, seed = run_label(folder)
        curve = ", ".join(f"{x:.3f}" for x in rmse)
        first = f"{below[0]:,}".replace(",", " ") if below else "never"
        lines.append(
            f"| {algo} `{folder.name}` | {seed} | {pid:.3f} | {curve} | {first} "
            f"| {len(below)} / {len(rmse)} |"
        )
        print(lines[-1], flush=True)
    lines += ["", f"{time.perf_counter() - start:.0f} s."]
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
