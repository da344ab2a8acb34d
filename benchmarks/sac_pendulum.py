"""Learning check: cmpo's SAC on Pendulum-v1 with the rl-zoo3 settings, 20k steps, 3 seeds.

rl-baselines3-zoo (hyperparams/sac.yml) tunes only two values for Pendulum-v1: n_timesteps 20000
and learning_rate 1e-3; everything else is Stable-Baselines3's SAC default: MLP [256, 256] ReLU,
buffer 1e6, learning_starts 100 (uniform random actions before), batch 256, gamma 0.99,
tau 0.005, train_freq 1 and gradient_steps 1, ent_coef "auto" starting at 1.0, target entropy
-dim(A) = -1. We map these onto ``SACConfig`` (lr 1e-3 for actor, critics and temperature).
Target: a final return >= -200 on every seed (SB3 publishes -157 +- 89 at 20k steps).

Run: ``taskset -c 1 .venv/bin/python benchmarks/sac_pendulum.py``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from _offpolicy_loop import evaluate, machine_report, train

from cmpo.agents.sac import SACConfig
from cmpo.cli import configure_torch

ENV_ID = "Pendulum-v1"
TARGET = -200.0
ZOO = SACConfig(lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-3)


def main() -> None:
    """Train every seed, print the markdown table and write it to the results file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "sac_pendulum.md"
    )
    args = parser.parse_args()
    configure_torch()  # one thread and flushed subnormals, as `cmpo train` runs
    load_at_start = os.getloadavg()

    rows = [
        f"| seed | eval return, deterministic (mean ± std of {args.eval_episodes} episodes) "
        "| last 10 training episodes (mean) | wall time (s) | ≥ −200 |",
        "|---:|---:|---:|---:|:---:|",
    ]
    evals, lasts = [], []
    for seed in args.seeds:
        start = time.perf_counter()
        result = train(ENV_ID, args.steps, ZOO, seed=seed, learning_starts=100)
        wall = time.perf_counter() - start
        returns = evaluate(result.agent, ENV_ID, args.eval_episodes, seed=10_000 + seed)
        eval_mean, eval_std = float(np.mean(returns)), float(np.std(returns))
        last = float(np.mean(result.episode_returns[-10:]))
        evals.append(eval_mean)
        lasts.append(last)
        ok = "yes" if min(eval_mean, last) >= TARGET else "**no**"
        rows.append(
            f"| {seed} | {eval_mean:.1f} ± {eval_std:.1f} | {last:.1f} | {wall:.0f} | {ok} |"
        )
        print(rows[-1], flush=True)
    rows.append(
        f"| mean | {np.mean(evals):.1f} (seed std {np.std(evals):.1f}) | {np.mean(lasts):.1f} | | |"
    )

    lines = [
        "# SAC on Pendulum-v1 (learning check)",
        "",
        *machine_report(sys.argv, load_at_start),
        "",
        f"Settings (rl-zoo3 `Pendulum-v1`): {args.steps} env steps, learning rate 1e-3 for actor, "
        "critics and temperature; otherwise SB3 SAC defaults: hidden [256, 256] ReLU, batch 256, "
        "gamma 0.99, tau 0.005, 100 random steps before learning, one gradient step per env step, "
        "alpha learned from 1.0 towards target entropy −1. "
        f"Evaluation: {args.eval_episodes} episodes of the deterministic policy at the end. "
        f"Target: ≥ {TARGET:.0f} on every seed (SB3 reports −157 ± 89 at 20k steps).",
        "",
        *rows,
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
