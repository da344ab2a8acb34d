"""Where a trained agent's return differs from the tuned PID's: start-up transient or after it.

Each run's final agent (``--best``: its ``best/`` policy) and the shipped tuned PID run the 30 s
evaluation task on the given disturbance seeds (held-out 20 000…20 004 by default), scored with
**the run's own training reward** (its σ, ς and tail), not SPEC's. The return is split at 5 s,
where SPEC §4's rmse starts: the first 499 plant steps (``t < 5`` s, ``t`` a step's end) hold
the start-up transient from ``q(0) = (−0.5, −0.5)``, the remaining 2 501 the steady tracking
that rmse measures. One row per run: the agent's minus the PID's return in each part (means
over seeds), and both rmse.

``.venv/bin/python benchmarks/reward_split.py runs/s13/cmpo-tail-ent24-s? [--best] [--out F.md]``
"""

from __future__ import annotations

import time

import numpy as np
from heldout import heldout_parser
from sac_variants import emit, natural_key, run_label

from cmpo.cli import configure_torch
from cmpo.engine.run import arm_controller, arm_task, load_agent
from cmpo.evaluation.agent import AgentController
from cmpo.evaluation.evaluate import build_controller
from cmpo.evaluation.metrics import TRANSIENT, record_metrics
from cmpo.evaluation.rollout import rollout


def split_returns(controller: object, task: object, seeds: list[int]) -> np.ndarray:
    """``[seeds, 3]``: return before ``TRANSIENT`` s, return after it, mean rmse [mrad]."""
    out = []
    for seed in seeds:
        record = rollout(controller, task, seed)  # type: ignore[arg-type]
        reward = np.asarray(record.reward, dtype=float)
        before = record.t < TRANSIENT
        rmse = 1e3 * float(np.mean(record_metrics(record, task.dt)["rmse"]))  # type: ignore[attr-defined]
        out.append((reward[before].sum(), reward[~before].sum(), rmse))
    return np.array(out)


def main() -> None:
    """Evaluate every folder and print (optionally write) the table."""
    args = heldout_parser(__doc__).parse_args()
    configure_torch()
    start = time.perf_counter()
    lines = [
        "Return in each run's own training reward, agent minus tuned PID, split at "
        f"{TRANSIENT:g} s (means over seeds {', '.join(map(str, args.seeds))})"
        + ("; each run's best/ policy." if args.best else "; final agents."),
        "",
        "| run | seed | PID's return before / after | agent − PID before | agent − PID after "
        "| agent − PID total | rmse agent / PID [mrad] |",
        "|---|---:|---|---:|---:|---:|---|",
    ]
    pid_by_task: dict[object, np.ndarray] = {}  # runs on the same task share the PID's rollouts
    for folder in sorted(args.folders, key=natural_key):
        source = folder / "best" if args.best else folder
        if not (source / "agent.pt").is_file():
            print(f"{source}: no agent, skipped")
            continue
        config, agent = load_agent(source)
        task = arm_task(config, evaluation=True)
        ours = split_returns(arm_controller(AgentController(agent), config), task, args.seeds)
        if task not in pid_by_task:
            pid_by_task[task] = split_returns(build_controller("pid", task), task, args.seeds)
        pid = pid_by_task[task]
        diff = (ours - pid).mean(axis=0)
        p = pid.mean(axis=0)
        _, _, seed = run_label(folder)
        lines.append(
            f"| `{folder.name}` | {seed} | {p[0]:.1f} / {p[1]:.1f} | {diff[0]:+.1f} "
            f"| {diff[1]:+.1f} | {diff[0] + diff[1]:+.1f} | {ours[:, 2].mean():.2f} / {p[2]:.2f} |"
        )
        print(lines[-1], flush=True)
    lines += ["", f"{time.perf_counter() - start:.0f} s for {len(lines) - 4} runs."]
    emit("\n".join(lines) + "\n", args.out)


if __name__ == "__main__":
    main()
