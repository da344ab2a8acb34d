"""SAC on the arm (quick preset, several seeds): eval-RMSE curve against env steps, vs tuned PID.

Resumable: finished runs are skipped, killed ones resumed. Example (2 runs at a time):
``.venv/bin/python benchmarks/sac_arm.py --out runs/bench-sac-arm --jobs 2 --divergence absorbing``
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cmpo.control.fixed_pid import FixedGainPID
from cmpo.engine.config import TaskSettings
from cmpo.evaluation.evaluate import evaluation_config
from cmpo.evaluation.metrics import tracking_metrics
from cmpo.evaluation.rollout import rollout


def run_one(folder: Path, seed: int, extra: list[str], core: int | None) -> None:
    """Train (or resume, or skip) one seed."""
    if (folder / "summary.json").exists():
        return
    cmd = [sys.executable, "-m", "cmpo.cli", "train"]
    if (folder / "config.json").exists():
        cmd += ["--resume", str(folder)]
    else:
        cmd += [
            "--algo",
            "sac",
            "--env",
            "basic",
            "--preset",
            "quick",
            "--seed",
            str(seed),
            "--train.no-progress",
            *extra,
            "--out",
            str(folder),
        ]
    if core is not None:
        cmd = ["taskset", "-c", str(core), *cmd]
    with open(folder.with_suffix(".log"), "a") as log:
        subprocess.run(cmd, check=True, stdout=log, stderr=subprocess.STDOUT)


def read_eval(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Env steps and joint-mean eval RMSE of a run."""
    with open(folder / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    steps = np.array([int(r["env_steps"]) for r in rows])
    rmse = np.array([(float(r["rmse_1"]) + float(r["rmse_2"])) / 2 for r in rows])
    return steps, rmse


def main() -> None:
    """Run the seeds, then write the table and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/bench-sac-arm"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--divergence", choices=["absorbing", "terminal"], default="absorbing")
    parser.add_argument("--name", default="", help="variant name (default: from --divergence)")
    parser.add_argument(
        "--extra", nargs=argparse.REMAINDER, default=[], help="further `cmpo train` options"
    )
    args = parser.parse_args()
    name = args.name or f"sac-{args.divergence}"
    root = args.out / name
    root.mkdir(parents=True, exist_ok=True)
    extra = ["--train.divergence", args.divergence, *args.extra]
    folders = {s: root / f"seed{s}" for s in args.seeds}
    with ThreadPoolExecutor(args.jobs) as pool:
        futures = [
            pool.submit(run_one, f, s, extra, i % 2 if args.jobs > 1 else None)
            for i, (s, f) in enumerate(folders.items())
        ]
        for future in futures:
            future.result()

    task = TaskSettings()
    config = evaluation_config("basic", task.eval_duration, task.disturbance_prob)
    r = rollout(FixedGainPID(), config, task.eval_seed)
    pid = float(
        tracking_metrics(r.t, r.error, r.torque, r.saturated, r.reward, config.dt)["rmse"].mean()
    )

    fig, ax = plt.subplots(figsize=(7, 4))
    lines = [
        "| seed | final eval RMSE [mrad] | best eval RMSE [mrad] (at step) | diverged "
        "training episodes | wall-clock [s] |",
        "|---|---|---|---|---|",
    ]
    curves = []
    for seed, folder in folders.items():
        steps, rmse = read_eval(folder)
        curves.append(rmse)
        summary = json.loads((folder / "summary.json").read_text())
        with open(folder / "metrics.csv") as f:
            diverged = sum(float(row["diverged"]) for row in csv.DictReader(f))
        best = int(np.argmin(rmse))
        lines.append(
            f"| {seed} | {1e3 * rmse[-1]:.1f} | {1e3 * rmse[best]:.1f} ({steps[best]}) "
            f"| {diverged:.0f} | {summary['wall_time_s']:.0f} |"
        )
        ax.plot(steps, rmse, lw=0.8, alpha=0.6, label=f"seed {seed}")
    mean = np.exp(np.mean(np.log(np.array(curves)), axis=0))
    ax.plot(steps, mean, "k", lw=2, label="geometric mean")
    ax.axhline(pid, color="C3", ls="--", label=f"tuned PID ({1e3 * pid:.2f} mrad)")
    ax.set_yscale("log")
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval RMSE after 5 s, mean of joints [rad]")
    ax.set_title(f"SAC on basic, quick preset: {name} {' '.join(args.extra)}", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    figure = Path("benchmarks/results") / f"sac_arm_{name.removeprefix('sac-')}.png"
    fig.savefig(figure, dpi=110)
    lines.append(
        f"\nTuned PID on the same evaluation (seed {task.eval_seed}): "
        f"{1e3 * pid:.2f} mrad. Figure: {figure}"
    )
    text = "\n".join(lines)
    table = Path("benchmarks/results") / f"sac_arm_{name.removeprefix('sac-')}.md"
    table.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
