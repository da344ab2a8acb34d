"""What moves the actor's mean away from the PID's corner: the temperature or the critics?

SAC's actor loss (Eq. 8) is ``mean(α log π(a|s) − Q(s, a))`` with ``a = tanh(u)``,
``u = μ(s) + σ(s) ε``. Under the reparameterisation the Gaussian part of ``log π`` does not
depend on ``μ`` (it is ``−ε²/2 − log σ − ½ log 2π``), so the loss's gradient with respect to
the pre-tanh mean has exactly two parts:

- the **temperature's pull**, ``α ∂/∂μ [−Σ log(1 − tanh² u)] = 2 α tanh(u)`` per row: the tanh
  Jacobian of Eq. 8's entropy term, which always points back to the box's centre;
- the **critics' push**, ``−∂ min_i Q_i(s, tanh u)/∂μ = −Q'(a) (1 − tanh² u)``, which near a
  corner is scaled down by tanh's slope (0.002 at 0.999).

For every checkpoint of a run folder (train with ``--train.keep-checkpoints`` large enough to
keep them), this loads the agent and its real replay buffer and reports, per action dimension,
the mean squashed action ``tanh(μ)`` over a batch of replay states and the two parts of the
batch loss's gradient with respect to a common shift of ``μ`` (what the mean head's bias sees).
A gradient step moves ``μ`` against the sum: positive numbers pull it down, towards the centre.

``.venv/bin/python benchmarks/corner_pull.py RUN_DIR [--batch 1024] [--out F.md]``
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from sac_variants import emit, run_folders_parser

from cmpo.agents.sac import SAC, actor_loss, squashed_gaussian_log_prob
from cmpo.engine.checkpoint import load_checkpoint
from cmpo.engine.run import build_agent, make_env, read_config

NAMES = ("Kp1", "Kp2", "Ki1", "Ki2", "Kd1", "Kd2")


def pull(agent: SAC, obs: torch.Tensor, seed: int) -> dict[str, np.ndarray]:
    """Per-dimension ``tanh(μ)`` and the two gradient parts of Eq. 8 with respect to ``μ``."""
    alpha = agent.alpha
    mean, log_std = agent.actor(obs)
    mean = mean.detach().requires_grad_(True)
    log_std = log_std.detach()
    noise = torch.randn(mean.shape, generator=torch.Generator().manual_seed(seed))
    u = mean + log_std.exp() * noise
    action = torch.tanh(u)
    log_prob = squashed_gaussian_log_prob(u, mean, log_std, noise)
    q_pi = agent.critic(obs, action, detach_params=True)
    critics_loss, _ = actor_loss(q_pi, log_prob, 0.0, agent.config.actor_critics)  # Eq. 8, α = 0
    (entropy_part,) = torch.autograd.grad((alpha * log_prob).mean(), mean, retain_graph=True)
    (critic_part,) = torch.autograd.grad(critics_loss, mean)
    jacobian_pull = (2.0 * alpha * torch.tanh(u)).mean(0).detach()
    if not torch.allclose(entropy_part.sum(0), jacobian_pull, rtol=1e-4, atol=1e-9):
        raise AssertionError("the temperature's gradient is not 2 alpha tanh(u): check Eq. 8")
    return {
        "alpha": np.array(alpha),
        "position": torch.tanh(mean).mean(0).detach().numpy(),
        "entropy": entropy_part.sum(0).numpy(),
        "critic": critic_part.sum(0).numpy(),
    }


def report(folder: Path, batch: int) -> str:
    """Markdown table of the pull at every checkpoint of ``folder``."""
    config = read_config(folder)
    agent = build_agent(config, make_env(config))
    checkpoints = sorted((folder / "checkpoint").glob("ckpt-*"))
    if not checkpoints:
        raise SystemExit(f"{folder}: no checkpoints (train with --train.keep-checkpoints N)")
    lines = [
        f"## {folder}",
        "",
        "Per dimension: tanh(μ) (mean over the batch) | temperature's pull | critics' push "
        "(gradient of the batch's Eq. 8 loss with respect to a common shift of μ; positive "
        "moves μ down).",
        "",
        "| env steps | alpha | " + " | ".join(NAMES) + " |",
        "|---|---|" + "---|" * len(NAMES),
    ]
    for path in checkpoints:
        ckpt = load_checkpoint(path)
        agent.load_state_dict(ckpt.tensors["agent"])
        data = np.load(ckpt.buffers["real"])
        size = int(data["size"])
        rows = np.random.default_rng(0).choice(size, size=min(batch, size), replace=False)
        obs = torch.as_tensor(data["obs"][rows], dtype=torch.float32)
        obs = obs.reshape(len(rows), -1)
        p = pull(agent, obs, seed=0)
        cells = [
            f"{p['position'][i]:+.4f} / {p['entropy'][i]:+.2e} / {p['critic'][i]:+.2e}"
            for i in range(len(NAMES))
        ]
        steps = int(path.name.split("-")[1])
        lines.append(f"| {steps} | {float(p['alpha']):.2e} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = run_folders_parser(__doc__)
    parser.add_argument("--batch", type=int, default=1024)
    args = parser.parse_args()
    emit("\n".join(report(folder, args.batch) for folder in args.folders), args.out)


if __name__ == "__main__":
    main()
