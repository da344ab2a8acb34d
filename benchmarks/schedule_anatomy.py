"""Which part of a gain schedule makes it track? One schedule of ``reward_optimum.py --save``.

For the chosen schedule (its family and start, as saved), on the 30 s evaluation task of
``basic`` with seed 10 000 and the held-out seeds 20 000–20 004:

- the gains it applies after 5 s (10th / 50th / 90th percentile per gain);
- its rmse per joint and saturation after 5 s under SPEC's integral (``trapezoid``: the
  integral torque is ``Ki·∫e``, so a change of ``Ki`` moves it at once) and under the
  ``bumpless`` one (``∫Ki·e``: a change of ``Ki`` only changes its rate);
- the same with one gain's schedule frozen at its median (that row of ``W`` zeroed), and with
  only one gain scheduled (every other gain frozen at its median);
- the schedule with each gain set held for k plant steps (``--task.action-hold k``: the gains
  are recomputed every k·10 ms).

``.venv/bin/python benchmarks/schedule_anatomy.py benchmarks/results/reward_optimum_s0.json
--family error-scheduled --start "box centre" --out benchmarks/results/schedule_anatomy.md``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from reward_optimum import FAMILIES, HELD_OUT_SEEDS, Family, Schedule

from cmpo.control.fixed_pid import default_gains
from cmpo.control.gains import ACTION_LABELS, GainRanges, gains_to_action
from cmpo.envs.config import TrackingConfig
from cmpo.envs.hold import HeldController
from cmpo.evaluation.rollout import rollout

SEEDS = (10_000, *HELD_OUT_SEEDS)


def measure(family: Family, theta: np.ndarray, config: TrackingConfig, hold: int = 1) -> tuple:
    """Mean over ``SEEDS``: rmse per joint after 5 s [mrad], saturated share after 5 s."""
    rmse, saturated = [], []
    for seed in SEEDS:
        record = rollout(HeldController(Schedule(family, theta), hold), config, seed)
        after = record.t > 5.0
        rmse.append(1e3 * np.sqrt((record.error[after] ** 2).mean(axis=0)))
        saturated.append(float(record.saturated[after].any(axis=1).mean()))
    return np.mean(rmse, axis=0), float(np.mean(saturated))


def frozen(theta: np.ndarray, median: np.ndarray, gains: list[int]) -> np.ndarray:
    """``theta`` with the given gains' rows of ``W`` zeroed and their bias at the median."""
    out = theta.copy()
    w = out[6:].reshape(6, 4)
    for i in gains:
        w[i] = 0.0
        out[i] = median[i]
    return out


def main() -> None:
    """Measure the schedule and its variants and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("saved", type=Path, help="a reward_optimum.py --save file")
    parser.add_argument("--family", default="error-scheduled", choices=["error-scheduled"])
    parser.add_argument("--start", default="box centre", help="which saved search's schedule")
    parser.add_argument("--holds", type=int, nargs="+", default=[2, 5, 10])
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    t0 = time.perf_counter()
    chosen = [
        item
        for item in json.loads(args.saved.read_text())
        if item["family"] == args.family and item["start"] == args.start
    ]
    if len(chosen) != 1:
        raise SystemExit(f"{args.saved}: {len(chosen)} schedules of {args.family}/{args.start!r}")
    family, theta = FAMILIES[args.family], np.asarray(chosen[0]["theta"], dtype=np.float64)
    spec = TrackingConfig(variant="basic", duration=30.0)
    record = rollout(Schedule(family, theta), spec, 10_000)
    applied = record.gains[record.t > 5.0]
    median = gains_to_action(np.median(applied, axis=0), GainRanges())
    pct = np.percentile(applied, [10, 50, 90], axis=0)
    lines = [
        f"# Anatomy of the {args.family} schedule from the {args.start} in `{args.saved}`",
        "",
        f"Command: `benchmarks/schedule_anatomy.py {' '.join(sys.argv[1:])}`. The 30 s "
        f"evaluation task on `basic`; means over seeds {', '.join(map(str, SEEDS))}; rmse and "
        "saturation after 5 s.",
        "",
        "Gains applied after 5 s (seed 10 000), 10th / 50th / 90th percentile:",
        "",
        "| " + " | ".join(ACTION_LABELS) + " |",
        "|" + "---:|" * 6,
        "| " + " | ".join(f"{a:.0f} / {b:.0f} / {c:.0f}" for a, b, c in pct.T) + " |",
        "",
        "| variant | rmse joint 1 / joint 2 [mrad] | joint mean [mrad] | saturated after 5 s |",
        "|---|---|---:|---:|",
    ]
    tuned = gains_to_action(default_gains(), GainRanges())
    variants: list[tuple[str, np.ndarray, TrackingConfig, int]] = [
        ("tuned PID (constant)", np.concatenate([tuned, np.zeros(24)]), spec, 1),
        ("the schedule, SPEC's integral (trapezoid)", theta, spec, 1),
        ("the schedule, bumpless integral", theta, spec.replace(integral="bumpless"), 1),
    ]
    variants += [(f"the schedule, gains held {k} steps", theta, spec, k) for k in args.holds]
    variants += [
        (f"{label} frozen at its median", frozen(theta, median, [i]), spec, 1)
        for i, label in enumerate(ACTION_LABELS)
    ]
    variants += [
        (f"only {label} scheduled", frozen(theta, median, [j for j in range(6) if j != i]), spec, 1)
        for i, label in enumerate(ACTION_LABELS)
    ]
    for name, params, config, hold in variants:
        rmse, saturated = measure(family, params, config, hold)
        share = f"{100 * saturated:.2f} %"
        lines.append(f"| {name} | {rmse[0]:.2f} / {rmse[1]:.2f} | {rmse.mean():.2f} | {share} |")
        print(lines[-1], flush=True)
    lines += ["", f"Total {time.perf_counter() - t0:.0f} s."]
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
