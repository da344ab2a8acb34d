"""MBPO against SAC on Pendulum-v1 (same seeds): eval return per 1 000 steps, steps to SAC's level.

Reads run folders (it trains nothing): ``{root}/{variant}-s{seed}`` for each of ``--variants``,
the first being the SAC reference. The default variants are ``sac``, ``mbpo`` (the quick
preset's world model) and ``mbpo-ref`` (MBPO's reference world model); BENCHMARKS.md gives the
``cmpo train`` command of each. Writes ``--out`` (default
``benchmarks/results/pendulum_mbpo.md``). Examples:
``.venv/bin/python benchmarks/pendulum_mbpo.py --root runs/q-pendulum`` and
``... --variants sac mbpo-utd20 --seeds 0 --out benchmarks/results/pendulum_mbpo_utd20.md``
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np


def curve(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Env steps and mean eval return of a run's ``eval.csv``."""
    with open(folder / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    return np.array([int(r["env_steps"]) for r in rows]), np.array(
        [float(r["return"]) for r in rows]
    )


def main() -> None:
    """Write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("runs/q-pendulum"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/pendulum_mbpo.md"))
    parser.add_argument(
        "--solved", type=float, default=-200.0, help="a second bar: issue 3's 'solved' return"
    )
    parser.add_argument(
        "--variants", nargs="+", default=["sac", "mbpo", "mbpo-ref"], help="the first is SAC"
    )
    parser.add_argument(
        "--column-every", type=int, default=1000, help="env steps between the table's columns"
    )
    args = parser.parse_args()
    variants = list(args.variants)
    ref = variants[0]
    curves: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
    walls: dict[str, dict[int, float | None]] = {}
    for variant in variants:
        curves[variant], walls[variant] = {}, {}
        for seed in args.seeds:
            folder = args.root / f"{variant}-s{seed}"
            if (folder / "eval.csv").exists():
                curves[variant][seed] = curve(folder)
                summary = folder / "summary.json"
                walls[variant][seed] = (
                    json.loads(summary.read_text())["wall_time_s"] if summary.exists() else None
                )
    sac_final = [c[1][-1] for c in curves[ref].values()]
    level = float(np.mean(sac_final)) if sac_final else float("nan")
    grid = sorted(
        {int(s) for c in curves[ref].values() for s in c[0] if int(s) % args.column_every == 0}
    )
    lines = [
        f"SAC ({ref}): final level (mean over seeds of the last evaluation) {level:.0f}; "
        f"the second bar is a return of {args.solved:.0f}.",
        "",
        "| variant | seed | " + " | ".join(f"{s}" for s in grid) + " | steps to SAC's level "
        f"| SAC's steps / these (to its level) | steps to {args.solved:.0f} "
        f"| SAC's steps / these (to {args.solved:.0f}) | wall-clock [s] |",
        "|---|---|" + "---|" * len(grid) + "---|---|---|---|---|",
    ]
    sac_reach: dict[int, int | None] = {}
    sac_solved: dict[int, int | None] = {}
    for variant in variants:
        for seed, (steps, ret) in curves[variant].items():
            hits = np.nonzero(ret >= level)[0]
            reach = int(steps[hits[0]]) if len(hits) else None
            hits = np.nonzero(ret >= args.solved)[0]
            solved = int(steps[hits[0]]) if len(hits) else None
            if variant == ref:
                sac_reach[seed], sac_solved[seed] = reach, solved
            cells = [f"{ret[list(steps).index(s)]:.0f}" if s in list(steps) else "" for s in grid]
            ratios = []
            for mine, sac in ((reach, sac_reach.get(seed)), (solved, sac_solved.get(seed))):
                ratios.append(f"{sac / mine:.2f}" if mine and sac else "")
            wall = walls[variant][seed]
            lines.append(
                f"| {variant} | {seed} | " + " | ".join(cells) + f" | {reach or 'never'} | "
                f"{ratios[0]} | {solved or 'never'} | {ratios[1]} | "
                f"{f'{wall:.0f}' if wall else 'unfinished'} |"
            )
    text = "\n".join(lines)
    args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
