"""Probes of two ways to speed up cmpo's SAC update on this CPU, against ``SAC.update``.

``--probe compile``: the update's loss graph (Eqs. 8-10 on the same networks, batch 256,
[256, 256]) is compiled with inductor; the policy noise is drawn outside the graph (a seeded
``torch.Generator`` cannot be traced), the fused Adam steps and the Polyak update stay eager.
Rounds of 200 gradient steps alternate between ``SAC.update`` and the compiled version on one
random Pendulum-shaped buffer; the ratio of each pair is printed.

``--probe bf16``: the same ``SAC.update`` with ``torch.set_float32_matmul_precision("medium")``
(oneDNN then multiplies float32 matrices in bfloat16, on AMX where the CPU has it) against
``"highest"``, alternating rounds of 200 steps.

``--probe adam``: ``SAC.update`` with its ``FusedAdam`` optimisers against the same update with
plain ``torch.optim.Adam(fused=True)`` (what ``SAC`` used before), alternating rounds of 200
steps on two agents that start equal.

``--probe subnormal``: one ``FusedAdam`` step of SAC's critic when half of its first moments
are subnormal (as dead ReLU units leave them in a CMPO run: their gradients are 0, so the
moments decay by β₁ per step through the subnormal range), with subnormals kept (x86's slow
path) and flushed to zero (``torch.set_flush_denormal(True)``, what ``cmpo`` sets).

Benchmark only: ``SAC`` itself neither compiles nor lowers the precision.

Run: ``taskset -c 1 .venv/bin/python benchmarks/sac_probes.py --probe compile|bf16|adam|subnormal``
(``--mode max-autotune-no-cudagraphs`` for another compile mode).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from gymnasium.spaces import Box
from torch import Tensor

from cmpo.agents.sac import (
    SAC,
    SACConfig,
    actor_loss,
    critic_loss,
    polyak_update,
    squashed_gaussian_log_prob,
    temperature_loss,
)
from cmpo.cli import configure_torch
from cmpo.replay import Batch, ReplayBuffer


def _sample(agent: SAC, obs: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
    mean, log_std = agent.actor(obs)
    u = torch.addcmul(mean, log_std.exp(), noise)
    return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std, noise)


def _losses(agent: SAC, batch: tuple[Tensor, ...], noise_next: Tensor, noise: Tensor) -> Tensor:
    obs, action, reward, next_obs, terminated = batch
    alpha = agent.log_alpha.detach().exp()
    with torch.no_grad():
        next_action, next_log_prob = _sample(agent, next_obs, noise_next)
        next_q_target = agent.critic_target(next_obs, next_action)
    q = agent.critic(obs, action)
    loss_q, _ = critic_loss(q, reward, terminated, next_q_target, next_log_prob, alpha, 0.99)
    action_pi, log_prob = _sample(agent, obs, noise)
    loss_pi, _ = actor_loss(agent.critic(obs, action_pi, detach_params=True), log_prob, alpha)
    loss_alpha, _ = temperature_loss(agent.log_alpha, log_prob, agent.target_entropy)
    return loss_q + loss_pi + loss_alpha


def main() -> None:
    """Print the rounds."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--probe", choices=("compile", "bf16", "adam", "subnormal"), default="compile"
    )
    parser.add_argument("--mode", default="default", help="torch.compile mode")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    configure_torch()  # one thread and flushed subnormals, as `cmpo train` runs
    box_obs = Box(-10.0, 10.0, (3,), np.float32)
    box_act = Box(-2.0, 2.0, (1,), np.float32)
    agent = SAC(box_obs, box_act, SACConfig(hidden_sizes=(256, 256)), seed=0)
    n, rng = 5000, np.random.default_rng(0)
    buffer = ReplayBuffer(n, (3,), (1,))
    f32 = np.float32
    buffer.add(
        rng.normal(size=(n, 3)).astype(f32),
        rng.uniform(-2, 2, (n, 1)).astype(f32),
        rng.normal(size=n).astype(f32),
        rng.normal(size=(n, 3)).astype(f32),
        np.zeros(n, bool),
        np.zeros(n, bool),
    )
    gen = np.random.default_rng(1)
    if args.probe == "subnormal":
        agent.update(buffer.sample(256, gen))  # creates the optimiser state
        state = agent.critic_optimizer.optimizer.state
        params = list(agent.critic.parameters())
        masks = [
            torch.rand(p.shape, generator=torch.Generator().manual_seed(0)) < 0.5 for p in params
        ]
        grads = [
            torch.randn(p.shape).masked_fill_(d, 0.0) for p, d in zip(params, masks, strict=True)
        ]

        def make_subnormal() -> None:
            torch.set_flush_denormal(False)  # else the write itself is flushed
            for p, dead in zip(params, masks, strict=True):
                # subnormal in float32 (< 1.18e-38); × β₁ per step, with gradient 0, stays so
                state[p]["exp_avg"][dead] = 1e-39

        print("| round | subnormals kept [ms/step] | flushed [ms/step] | kept / flushed |")
        print("|---|---:|---:|---:|")
        for r in range(args.rounds):
            times = []
            for flush in (False, True):
                make_subnormal()
                torch.set_flush_denormal(flush)
                start = time.perf_counter()
                for _ in range(20):
                    for p, g in zip(params, grads, strict=True):
                        p.grad = g.clone()
                    agent.critic_optimizer.step()
                times.append((time.perf_counter() - start) / 20 * 1e3)
            print(f"| {r} | {times[0]:.3f} | {times[1]:.3f} | {times[0] / times[1]:.1f} |")
        torch.set_flush_denormal(False)
        return
    if args.probe == "adam":
        plain = SAC(box_obs, box_act, SACConfig(hidden_sizes=(256, 256)), seed=0)
        plain.actor_optimizer = torch.optim.Adam(plain.actor.parameters(), lr=3e-4, fused=True)  # type: ignore[assignment]
        plain.critic_optimizer = torch.optim.Adam(plain.critic.parameters(), lr=3e-4, fused=True)  # type: ignore[assignment]
        plain.alpha_optimizer = torch.optim.Adam([plain.log_alpha], lr=3e-4, fused=True)  # type: ignore[assignment]
        print("| round | torch.optim.Adam steps/s | FusedAdam steps/s | FusedAdam / Adam |")
        print("|---|---:|---:|---:|")
        for r in range(args.rounds):
            rates = []
            for learner in (plain, agent):
                start = time.perf_counter()
                for _ in range(200):
                    learner.update(buffer.sample(256, gen))
                rates.append(200 / (time.perf_counter() - start))
            print(f"| {r} | {rates[0]:.1f} | {rates[1]:.1f} | {rates[1] / rates[0]:.2f} |")
        return
    if args.probe == "bf16":
        print("| round | highest steps/s | medium (bf16) steps/s | medium / highest |")
        print("|---|---:|---:|---:|")
        for r in range(args.rounds):
            rates = []
            for precision in ("highest", "medium"):
                torch.set_float32_matmul_precision(precision)
                start = time.perf_counter()
                for _ in range(200):
                    agent.update(buffer.sample(256, gen))
                rates.append(200 / (time.perf_counter() - start))
            print(f"| {r} | {rates[0]:.1f} | {rates[1]:.1f} | {rates[1] / rates[0]:.2f} |")
        torch.set_float32_matmul_precision("highest")
        return
    compiled = torch.compile(_losses, mode=None if args.mode == "default" else args.mode)

    def update(batch: Batch) -> None:
        action = torch.addcmul(agent._inv_offset, batch.action, agent._inv_scale)
        tensors = (batch.obs, action, batch.reward, batch.next_obs, batch.terminated)
        noise_next = torch.randn((batch.obs.shape[0], 1), generator=agent.generator)
        noise = torch.randn((batch.obs.shape[0], 1), generator=agent.generator)
        total = compiled(agent, tensors, noise_next, noise)
        for opt in (agent.critic_optimizer, agent.actor_optimizer, agent.alpha_optimizer):
            opt.zero_grad()
        total.backward()
        for opt in (agent.critic_optimizer, agent.actor_optimizer, agent.alpha_optimizer):
            opt.step()
        polyak_update(agent._critic_params, agent._target_params, agent.config.tau)

    start = time.perf_counter()
    for _ in range(3):
        update(buffer.sample(256, gen))
    print(f"mode {args.mode}: compile and 3 steps {time.perf_counter() - start:.1f} s")
    print("| round | eager steps/s | compiled steps/s | compiled / eager |")
    print("|---|---:|---:|---:|")
    for r in range(args.rounds):
        start = time.perf_counter()
        for _ in range(200):
            agent.update(buffer.sample(256, gen))
        eager = 200 / (time.perf_counter() - start)
        start = time.perf_counter()
        for _ in range(200):
            update(buffer.sample(256, gen))
        fast = 200 / (time.perf_counter() - start)
        print(f"| {r} | {eager:.1f} | {fast:.1f} | {fast / eager:.2f} |", flush=True)


if __name__ == "__main__":
    main()
