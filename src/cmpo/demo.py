"""``make demo``: the main job end to end on ``basic``, in a few minutes on a laptop CPU.

1. A short CMPO training (``--train-steps``, default 2 000 env steps; 0 skips it) with its
   progress bar, into ``out/demo/cmpo-train/``: a look at the loop, not a trained agent.
2. The two shipped CMPO agents (``cmpo/data/agents/``, trained by this code: each one's
   ``SOURCE.md`` and ``config.json`` say how) against the tuned PID and sliding mode with an
   exact model (ε = 0) and a 20 % model error, on the 30 s evaluation task: a table, each
   controller's files under ``out/demo/`` and one figure ``out/demo/tracking.png``.
   ``cmpo-basic`` follows the paper's recipe (quick preset); ``cmpo-pid-start`` was trained
   with ``--preset pid-start``, the off-paper options under which CMPO ends below the PID.

``python -m cmpo.demo --ship RUN_DIR [--as NAME]`` replaces a shipped agent by a finished
run's policy.
"""

from __future__ import annotations

import argparse
import time
from importlib import resources
from pathlib import Path

from cmpo.control.fixed_pid import FixedGainPID
from cmpo.control.sliding_mode import SlidingModeConfig, SlidingModeController
from cmpo.evaluation.evaluate import evaluate, evaluation_config
from cmpo.evaluation.plots import plot_tracking
from cmpo.evaluation.rollout import Controller, rollout

#: The shipped agents: folder under ``cmpo/data/agents/`` -> (the demo table's name, the
#: demo's evaluation folder under ``--out``).
SHIPPED_AGENTS = {
    "cmpo-basic": ("CMPO (shipped)", "cmpo-shipped"),
    "cmpo-pid-start": ("CMPO, pid-start (shipped)", "cmpo-pid-start"),
}
#: The paper's recipe: the default of :func:`shipped_agent_path` and ``--ship``.
SHIPPED_AGENT = "cmpo-basic"


def shipped_agent_path(name: str = SHIPPED_AGENT) -> Path:
    """The run folder of shipped agent ``name`` (an exported policy, evaluation only)."""
    if name not in SHIPPED_AGENTS:
        raise ValueError(f"shipped agent {name!r}: expected one of {', '.join(SHIPPED_AGENTS)}")
    return Path(str(resources.files("cmpo.data").joinpath("agents", name)))


def ship(run: Path, name: str = SHIPPED_AGENT) -> Path:
    """Export finished run ``run``'s policy as shipped agent ``name`` (in the source tree)."""
    from cmpo.engine.run import export_policy

    flag = "" if name == SHIPPED_AGENT else f" --as {name}"
    note = (
        f"Shipped as the demo's agent by `python -m cmpo.demo --ship {run}{flag}` (the run "
        "folder itself is not in the repository). `cmpo train` with the options of "
        "`config.json` beside this file trains the run again: bit for bit with the code of the "
        "commit that trained it, to float rounding with later code that changed the order of "
        "operations (BENCHMARKS.md says where)."
    )
    return export_policy(run, shipped_agent_path(name), note)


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
    parser.add_argument("--seed", type=int, default=0, help="disturbance seed of the table")
    parser.add_argument(
        "--train-steps",
        type=int,
        default=2000,
        help="env steps of the short CMPO training (0: skip)",
    )
    parser.add_argument("--ship", type=Path, help="export this finished run as a shipped agent")
    parser.add_argument(
        "--as",
        dest="name",
        choices=sorted(SHIPPED_AGENTS),
        default=SHIPPED_AGENT,
        help="which shipped agent --ship replaces",
    )
    args = parser.parse_args(argv)
    if args.ship is None and args.name != SHIPPED_AGENT:
        parser.error(f"--as {args.name} names the agent that --ship replaces: give --ship RUN_DIR")
    if args.ship is not None:
        print(f"shipped agent written to {ship(args.ship, args.name)}")
        return
    if args.train_steps < 0:
        parser.error(f"--train-steps {args.train_steps}: expected an integer >= 0")
    start = time.perf_counter()
    if args.train_steps:
        from cmpo.cli import main as cli

        print(f"1. A short CMPO training on basic ({args.train_steps} env steps, quick preset):\n")
        train_dir = args.out / "cmpo-train"
        cli(["train", "--algo", "cmpo", "--env", "basic", "--total-steps", str(args.train_steps),
             "--train.eval-every", str(max(args.train_steps // 2, 1)), "--out", str(train_dir),
             "--overwrite"])  # fmt: skip
    from cmpo.evaluation.agent import load_agent_controller

    config = evaluation_config("basic")
    # Table name -> (controller, evaluation folder under --out; plain ASCII for the shell).
    controllers: dict[str, tuple[Controller, str]] = {
        **{
            label: (load_agent_controller(shipped_agent_path(name)), folder)
            for name, (label, folder) in SHIPPED_AGENTS.items()
        },
        "PID (tuned)": (FixedGainPID(), "pid-tuned"),
        "SMC ε=0": (SlidingModeController(SlidingModeConfig(model_error=0.0)), "smc-eps0"),
        "SMC ε=0.2": (SlidingModeController(SlidingModeConfig(model_error=0.2)), "smc-eps0.2"),
    }
    rows, records = [], {}
    for name, (controller, folder) in controllers.items():
        rows.append((name, evaluate(controller, config, args.seed, args.out / folder, label=name)))
        records[name] = rollout(controller, config, args.seed)
    plot_tracking(records, args.out / "tracking.png", title=f"basic, 30 s, seed {args.seed}")
    print(
        f"\n2. The shipped CMPO agents ({shipped_agent_path().parent}/*/SOURCE.md) and the "
        f"classical controllers on basic (30 s, disturbance seed {args.seed}; rmse and max|e| "
        "after 5 s):\n"
    )
    print(markdown_table(rows))
    print(f"\nFigure: {args.out / 'tracking.png'}   ({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
