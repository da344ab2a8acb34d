"""What a policy does on a seed where it fails: errors, gains and torques in the first seconds.

Runs one run folder's policy (``--best``: its ``best/``) on the 30 s evaluation of ``basic``
with the given disturbance seeds and prints, at the given times, the tracking error per joint
[mrad], the six applied gains and the torques, so that a failing seed can be read beside a
passing one.

``.venv/bin/python benchmarks/failure_trace.py runs/s14/cmpo-ent24-ev3-s0 --best
--seeds 20000 20004``
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cmpo.cli import configure_torch
from cmpo.evaluation.evaluate import build_controller, evaluation_config
from cmpo.evaluation.rollout import rollout

TIMES = (0.1, 0.3, 0.5, 0.8, 1.0, 1.5, 2.0, 2.5, 5.0, 10.0)


def main() -> None:
    """Print the trace table for each seed."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--best", action="store_true", help="the run's best/ policy")
    parser.add_argument("--seeds", nargs="+", type=int, default=[20_000, 20_004])
    parser.add_argument("--times", nargs="+", type=float, default=list(TIMES))
    args = parser.parse_args()
    configure_torch()
    config = evaluation_config("basic")
    source = args.folder / "best" if args.best else args.folder
    controller = build_controller("agent", config, run=source)
    for seed in args.seeds:
        record = rollout(controller, config, seed)
        print(f"\n`{source}`, seed {seed} (diverged: {record.diverged})\n")
        print("| t [s] | e₁ / e₂ [mrad] | Kp₁, Kp₂, Ki₁, Ki₂, Kd₁, Kd₂ | τ₁ / τ₂ [N·m] |")
        print("|---:|---|---|---|")
        for t in args.times:
            j = min(round(t / config.dt) - 1, len(record.t) - 1)
            e, k, tau = 1e3 * record.error[j], record.gains[j], record.torque[j]
            gains = ", ".join(f"{g:.0f}" for g in k)
            print(f"| {record.t[j]:.2f} | {e[0]:.1f} / {e[1]:.1f} | {gains} | "
                  f"{tau[0]:.1f} / {tau[1]:.1f} |")  # fmt: skip
    print()


if __name__ == "__main__":
    main()
