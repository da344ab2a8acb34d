"""Does a trained agent's critic see what moving its gains towards the tuned PID's is worth?

On the periodic evaluation's task (seed 10 000) the run's deterministic policy is stepped as in
training (one action per ``action_hold`` plant steps). At the given times its own action (λ = 0)
is moved along the straight line to the tuned PID's action (λ = 1; Kp and Ki at the box's top,
clipped to ±0.999), either all six gains or Kp and Ki only. For each λ two numbers:

- the critics' ``min(Q₁, Q₂)(s, a_λ)`` (their mean for an agent trained with
  ``sac.actor_critics = "mean"``: what its actor follows) minus its value at λ = 0;
- the Monte Carlo value of that deviation: a deep copy of the env (plant, integrator and
  disturbance generator included) applies ``a_λ`` for one step, then follows the policy to
  the evaluation's end, and its discounted return (γ of the run) is compared with that of the
  same copy following the policy throughout. Both branches see the same disturbance draws.

Both measure a *one-step* deviation from the policy. If both fall towards λ = 1, the policy is
locally right to stay where it is even where constant PID gains would track better.

``.venv/bin/python benchmarks/q_probe.py runs/s13/sac-tail-s1 [--times 2 5 10 20] [--out F.md]``
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sac_variants import emit, natural_key, run_folders_parser

from cmpo.agents.sac import SAC
from cmpo.control.fixed_pid import default_gains
from cmpo.control.gains import gains_to_action
from cmpo.engine.run import load_agent, make_env
from cmpo.envs.hold import ActionHold

LAMBDAS = (0.0, 0.2, 0.6, 1.0)


def branch_return(env: Any, first: np.ndarray, agent: SAC, gamma: float) -> float:
    """Discounted return of ``first`` then the policy, on a copy of ``env`` to its end."""
    env = copy.deepcopy(env)
    obs, reward, terminated, truncated, _ = env.step(first)
    total, discount = float(reward), gamma
    while not (terminated or truncated):
        obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
        total += discount * float(reward)
        discount *= gamma
    return total


def probe(folder: Path, times: list[float]) -> tuple[list[str], list[tuple[float, float]]]:
    """Markdown rows (one per probe time and path) and each row's λ = 1 pair (critic, MC)."""
    config, agent = load_agent(folder)
    if config.task.agent_inputs != "observation":
        raise SystemExit(f"{folder}: agent_inputs={config.task.agent_inputs!r} is not supported")
    env: Any = make_env(config, evaluation=True)  # the plain arm on the evaluation seed ...
    if config.task.action_hold > 1:  # ... stepped as the agent trained: one action per hold
        env = ActionHold(env, config.task.action_hold)
    pid = np.clip(gains_to_action(default_gains(), config.task.gain_ranges), -0.999, 0.999)
    obs, _ = env.reset(seed=config.task.eval_seed)
    combine = config.sac.actor_critics
    dt = env.unwrapped.config.dt * config.task.action_hold
    rows, ends, step, pending = [], [], 0, sorted(times)
    while pending:
        action = agent.act(obs, deterministic=True)
        if step * dt >= pending[0] - 1e-9:
            pending.pop(0)
            six = [((1 - lam) * action + lam * pid).astype(np.float32) for lam in LAMBDAS]
            four = [np.concatenate([a[:4], action[4:]]).astype(np.float32) for a in six]
            for name, path in (("all six gains", six), ("Kp, Ki only", four)):
                o = torch.as_tensor(np.repeat(obs[None], len(path), 0), dtype=torch.float32)
                with torch.no_grad():
                    qs = agent.critic(o, torch.as_tensor(np.stack(path)))
                    q = qs.mean(dim=0) if combine == "mean" else qs.min(dim=0).values
                g = [branch_return(env, a, agent, config.sac.gamma) for a in path]
                cells = " | ".join(
                    f"{q[i].item() - q[0].item():+.2f} / {g[i] - g[0]:+.2f}"
                    for i in range(1, len(path))
                )
                rows.append(f"| `{folder.name}` | {step * dt:.1f} | {name} | {cells} |")
                ends.append((q[-1].item() - q[0].item(), g[-1] - g[0]))
        obs, _, terminated, truncated, _ = env.step(action)
        step += 1
        if terminated or truncated:
            break
    return rows, ends


def main() -> None:
    """Print (and optionally write) the table."""
    parser = run_folders_parser(__doc__)
    parser.add_argument("--times", nargs="+", type=float, default=[2.0, 5.0, 10.0, 20.0])
    args = parser.parse_args()
    head = " | ".join(f"λ={lam:.1f}: critic / Monte Carlo" for lam in LAMBDAS[1:])
    lines = [
        "Change of the value of a one-step deviation from the policy's action (λ=0) towards the "
        "tuned PID's (λ=1): the critics' min(Q₁, Q₂) (their mean for `actor_critics = mean`), "
        "and the Monte Carlo discounted return.",
        "",
        f"| run | t [s] | moved | {head} |",
        "|---|---:|---|" + "---:|" * (len(LAMBDAS) - 1),
    ]
    summary = [
        "",
        "At λ = 1, per run: probes where the move is worth more (Monte Carlo > 0) and where the "
        "critic ranks it lower (critic < 0), with the means.",
        "",
        "| run | probes | Monte Carlo > 0 | critic < 0 | mean Monte Carlo | mean critic |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for folder in sorted(args.folders, key=natural_key):
        rows, ends = probe(folder, args.times)
        lines += rows
        critic, mc = np.array(ends).T
        summary.append(
            f"| `{folder.name}` | {len(ends)} | {int((mc > 0).sum())} | {int((critic < 0).sum())} "
            f"| {mc.mean():+.3f} | {critic.mean():+.2f} |"
        )
    emit("\n".join(lines + summary) + "\n", args.out)


if __name__ == "__main__":
    main()
