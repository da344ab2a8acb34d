"""``make demo``: the classical baselines on ``basic``, as a table and a tracking figure.

Evaluates the shipped tuned PID and the sliding-mode controller with an exact model (ε = 0)
and with a 20 % model error on the 30 s evaluation task, writes each run's files under
``out/demo/`` and a combined figure ``out/demo/tracking.png``. Later issues extend it to the
trained agent.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cmpo.control.fixed_pid import FixedGainPID
from cmpo.control.sliding_mode import SlidingModeConfig, SlidingModeController
from cmpo.evaluation.evaluate import evaluate, evaluation_config
from cmpo.evaluation.plots import plot_tracking
from cmpo.evaluation.rollout import Controller, rollout


def markdown_table(rows: list[tuple[str, dict]]) -> str:
    """The demo's results as a markdown table (errors in mrad)."""
    lines = [
        "| controller | rmse₁ [mrad] | rmse₂ [mrad] | max\\|e\\| [mrad] | input cost [N²m²] "
        "| input fluct. [N·m] | saturated | return |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, m in rows:
        lines.append(
            f"| {name} | {1e3 * m['rmse'][0]:.3f} | {1e3 * m['rmse'][1]:.3f} "
            f"| {1e3 * max(m['max_abs_error']):.2f} | {sum(m['input_cost']):.0f} "
            f"| {sum(m['input_fluctuation']):.2f} | {100 * m['saturation_fraction']:.1f} % "
            f"| {m['return']:.1f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Run the demo."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="disturbance seed")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    config = evaluation_config("basic")
    controllers: dict[str, Controller] = {
        "PID (tuned)": FixedGainPID(),
        "SMC ε=0": SlidingModeController(SlidingModeConfig(model_error=0.0)),
        "SMC ε=0.2": SlidingModeController(SlidingModeConfig(model_error=0.2)),
    }
    rows, records = [], {}
    for name, controller in controllers.items():
        folder = args.out / name.split()[0].lower().replace("(", "") / name.split()[-1]
        rows.append((name, evaluate(controller, config, args.seed, folder, label=name)))
        records[name] = rollout(controller, config, args.seed)
    plot_tracking(records, args.out / "tracking.png", title=f"basic, 30 s, seed {args.seed}")
    print(
        f"\nClassical controllers on basic (30 s, disturbance seed {args.seed}; "
        "rmse and max|e| after 5 s):\n"
    )
    print(markdown_table(rows))
    print(f"\nFigure: {args.out / 'tracking.png'}   ({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
