"""Speed: cmpo's SAC against Stable-Baselines3's SAC, same nets, batch and thread, one process.

(a) gradient steps per second on a filled buffer (sampling included, both sides);
(b) end-to-end env steps per second of Pendulum-v1 training after ``learning_starts``;
then a profile of where cmpo's time goes. Both agents: MLP [256, 256] ReLU, batch 256, Adam 3e-4,
learned temperature, one torch thread. The rounds of (a) alternate between the two libraries so
that drifts in machine load hit both alike; the medians are reported.

Run: ``taskset -c 1 .venv/bin/python benchmarks/sac_speed.py`` (needs the ``bench`` extra). The
process runs under ``cmpo``'s own torch settings (one thread, subnormals flushed to zero, as every
``cmpo`` command sets them); ``--subnormals keep`` measures with torch's default IEEE subnormals.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from _offpolicy_loop import machine_report, train
from stable_baselines3 import SAC as SB3SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from torch.profiler import ProfilerActivity, profile

from cmpo.agents.sac import SAC, SACConfig
from cmpo.cli import configure_torch
from cmpo.replay import ReplayBuffer

ENV_ID = "Pendulum-v1"
NET = [256, 256]
BATCH = 256
LEARNING_STARTS = 100
_MATMUL = ("aten::bmm", "aten::baddbmm", "aten::addmm", "aten::mm")


def make_sb3(learning_starts: int, seed: int) -> SB3SAC:
    """SB3 SAC with the same settings as ``SACConfig()``."""
    model = SB3SAC(
        "MlpPolicy",
        gym.make(ENV_ID),
        learning_rate=3e-4,
        batch_size=BATCH,
        learning_starts=learning_starts,
        policy_kwargs={"net_arch": NET},
        device="cpu",
        seed=seed,
        verbose=0,
    )
    # SB3's default logger writes nothing at verbose=0 but creates an empty /tmp/SB3-<date>
    # folder per learn(); a logger without outputs is the same minus the folder.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def filled_pair(n: int) -> tuple[SAC, ReplayBuffer, SB3SAC]:
    """Both agents, and both buffers holding the same ``n`` random Pendulum transitions."""
    model = make_sb3(learning_starts=10**9, seed=0)
    model.learn(n)  # random actions only: fills SB3's buffer
    rb = model.replay_buffer
    assert rb is not None
    env = gym.make(ENV_ID)
    agent = SAC(env.observation_space, env.action_space, SACConfig(hidden_sizes=(256, 256)), 0)
    assert isinstance(env.action_space, gym.spaces.Box) and env.observation_space.shape is not None
    buffer = ReplayBuffer(n, env.observation_space.shape, env.action_space.shape)
    low, high = env.action_space.low, env.action_space.high
    # SB3 stores actions rescaled to [-1, 1]; cmpo stores the env's actions.
    actions = low + (rb.actions[:n, 0] + 1.0) * 0.5 * (high - low)
    timeouts = rb.timeouts[:n, 0]
    buffer.add(
        rb.observations[:n, 0],
        actions,
        rb.rewards[:n, 0],
        rb.next_observations[:n, 0],
        rb.dones[:n, 0] * (1.0 - timeouts) > 0.5,
        timeouts > 0.5,
    )
    return agent, buffer, model


Rates = tuple[float, float]
"""A measurement as (per wall-clock second, per second of this process's CPU time)."""


def _rates(n: int, wall: float, cpu: float) -> Rates:
    return n / wall, n / cpu


def gradient_steps(rounds: int, steps: int) -> tuple[list[Rates], list[Rates]]:
    """Alternating rounds of ``steps`` updates; gradient steps per second for each side."""
    agent, buffer, model = filled_pair(10_000)
    rng = np.random.default_rng(0)

    def ours(n: int) -> Rates:
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(n):
            agent.update(buffer.sample(BATCH, rng))
        return _rates(n, time.perf_counter() - wall, time.process_time() - cpu)

    def sb3(n: int) -> Rates:
        wall, cpu = time.perf_counter(), time.process_time()
        model.train(gradient_steps=n, batch_size=BATCH)
        return _rates(n, time.perf_counter() - wall, time.process_time() - cpu)

    ours(50), sb3(50)  # warm-up: allocator, lazy imports, first optimiser steps
    ours_rates, sb3_rates = [], []
    for _ in range(rounds):
        ours_rates.append(ours(steps))
        sb3_rates.append(sb3(steps))
    return ours_rates, sb3_rates


class _Clock(BaseCallback):
    """Starts the clocks when SB3 passes ``learning_starts`` env steps."""

    def __init__(self, start_at: int) -> None:
        super().__init__()
        self.start_at = start_at
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def _on_step(self) -> bool:
        if self.num_timesteps == self.start_at:
            self.wall, self.cpu = time.perf_counter(), time.process_time()
        return True


def end_to_end(steps: int, seed: int) -> tuple[Rates, Rates]:
    """Env steps per second after ``learning_starts`` for a fresh training run of each side.

    Odd seeds run SB3 first, so that neither side always goes first.
    """

    def ours() -> Rates:
        result = train(ENV_ID, LEARNING_STARTS + steps, SACConfig(), seed, LEARNING_STARTS)
        return _rates(
            result.steps_after_learning_starts,
            result.seconds_after_learning_starts,
            result.cpu_seconds_after_learning_starts,
        )

    def sb3() -> Rates:
        model = make_sb3(LEARNING_STARTS, seed)
        clock = _Clock(LEARNING_STARTS)
        model.learn(LEARNING_STARTS + steps, callback=clock)
        return _rates(steps, time.perf_counter() - clock.wall, time.process_time() - clock.cpu)

    if seed % 2:
        theirs = sb3()
        return ours(), theirs
    mine = ours()
    return mine, sb3()


# Profile categories: (label, file suffix, function name); cumulative times from cProfile.
_PARTS = [
    ("env step (gymnasium, all wrappers)", "gymnasium/wrappers/common.py", "step"),
    ("acting: SAC.act", "cmpo/agents/sac.py", "act"),
    ("buffer add: ReplayBuffer.add", "cmpo/replay.py", "add"),
    ("batch sampling: ReplayBuffer.sample", "cmpo/replay.py", "sample"),
    ("update total: SAC.update", "cmpo/agents/sac.py", "update"),
    ("  forward: actor sample (Eq. 8 and target)", "cmpo/agents/sac.py", "sample"),
    ("  forward: twin critic (3 passes)", "cmpo/agents/sac.py", "forward"),
    ("  losses: critic_loss (Eq. 9)", "cmpo/agents/sac.py", "critic_loss"),
    ("  losses: actor_loss (Eq. 8)", "cmpo/agents/sac.py", "actor_loss"),
    ("  losses: temperature_loss (Eq. 10)", "cmpo/agents/sac.py", "temperature_loss"),
    ("  backward (one pass, all losses)", "torch/_tensor.py", "backward"),
    ("  optimiser: FusedAdam.step (3)", "cmpo/agents/fused_adam.py", "step"),
    ("  optimiser: FusedAdam.zero_grad (3)", "cmpo/agents/fused_adam.py", "zero_grad"),
    ("  Polyak update", "cmpo/agents/sac.py", "polyak_update"),
]


def _cumtime(stats: pstats.Stats, suffix: str, name: str) -> float:
    """Largest cumulative time of a function ``name`` defined in a file ending in ``suffix``."""
    raw: dict[Any, Any] = stats.stats  # type: ignore[attr-defined]
    times = [
        value[3]
        for (filename, _, func), value in raw.items()
        if func == name and filename.replace("\\", "/").endswith(suffix)
    ]
    return max(times, default=0.0)


def profile_ours(steps: int) -> tuple[list[str], list[str]]:
    """Profile our loop by component (cProfile) and the update's top operators (torch)."""
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    train(ENV_ID, LEARNING_STARTS + steps, SACConfig(), 0, LEARNING_STARTS)
    profiler.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profiler)
    total = _cumtime(stats, "_offpolicy_loop.py", "train")
    per = 1e3 / (LEARNING_STARTS + steps)
    table = [
        "| component | ms per env step | share of the loop |",
        "|---|---:|---:|",
        f"| whole loop (`train`) | {total * per:.2f} | 100% |",
    ]
    for label, suffix, name in _PARTS:
        t = _cumtime(stats, suffix, name)
        table.append(f"| {label} | {t * per:.2f} | {100 * t / total:.1f}% |")
    table.append(f"| (cProfile wall time of the run: {wall:.1f} s) | | |")

    agent, buffer, model = filled_pair(5_000)
    rng = np.random.default_rng(0)
    n = 50

    def ours() -> None:
        for _ in range(n):
            agent.update(buffer.sample(BATCH, rng))

    def sb3() -> None:
        model.train(gradient_steps=n, batch_size=BATCH)

    ours()  # warm-up
    sb3()
    summary = [
        "Both updates under torch.profiler (self CPU time per gradient step; the profiler's "
        "per-operator overhead inflates SB3's many small operators more than ours):",
        "",
        "| library | operators per step | all operators (ms) | matrix products (ms) | rest (ms) |",
        "|---|---:|---:|---:|---:|",
    ]
    top: list[Any] = []
    cmpo_total = 1.0
    for name, fn in (("cmpo", ours), ("SB3", sb3)):
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            fn()
        events = prof.key_averages()
        total_us = sum(e.self_cpu_time_total for e in events) / n
        matmul_us = sum(e.self_cpu_time_total for e in events if e.key in _MATMUL) / n
        calls = sum(e.count for e in events if e.key.startswith("aten::")) / n
        summary.append(
            f"| {name} | {calls:.0f} | {total_us / 1e3:.2f} | {matmul_us / 1e3:.2f} "
            f"| {(total_us - matmul_us) / 1e3:.2f} |"
        )
        if name == "cmpo":
            top = sorted(events, key=lambda e: -e.self_cpu_time_total)[:12]
            cmpo_total = total_us
    ops = [
        *summary,
        "",
        "cmpo's top operators:",
        "",
        "| operator | calls per update | self µs per update | share |",
        "|---|---:|---:|---:|",
    ]
    for e in top:
        ops.append(
            f"| `{e.key}` | {e.count / n:.0f} | {e.self_cpu_time_total / n:.0f} "
            f"| {100 * e.self_cpu_time_total / n / cmpo_total:.1f}% |"
        )
    return table, ops


def main() -> None:
    """Measure, print and write ``benchmarks/results/sac_speed.md``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="alternating rounds of (a)")
    parser.add_argument("--grad-steps", type=int, default=150, help="updates per round of (a)")
    parser.add_argument("--e2e-steps", type=int, default=3000, help="env steps after warm-up")
    parser.add_argument("--e2e-repeats", type=int, default=3, help="training runs per side")
    parser.add_argument("--profile-steps", type=int, default=1000)
    parser.add_argument(
        "--subnormals",
        choices=("flush", "keep"),
        default="flush",
        help="flush: cmpo's process settings (cmpo.cli.configure_torch, as every cmpo command "
        "sets them); keep: IEEE subnormals, torch's default. Process-wide: SB3 runs under "
        "the same setting",
    )
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "sac_speed.md"
    )
    args = parser.parse_args()
    configure_torch()  # one thread and flushed subnormals, as `cmpo train` runs
    if args.subnormals == "keep":
        torch.set_flush_denormal(False)
    load_at_start = os.getloadavg()

    ours_g, sb3_g = gradient_steps(args.rounds, args.grad_steps)
    print("gradient steps/s (wall, cpu), ours:", ours_g, "\nSB3:", sb3_g, flush=True)
    e2e = [end_to_end(args.e2e_steps, seed) for seed in range(args.e2e_repeats)]
    ours_e, sb3_e = [x for x, _ in e2e], [y for _, y in e2e]
    print("env steps/s (wall, cpu), ours:", ours_e, "\nSB3:", sb3_e, flush=True)
    table, ops = profile_ours(args.profile_steps)

    def rows(name: str, ours: list[Rates], sb3: list[Rates]) -> list[str]:
        out = []
        for k, clock in enumerate(("wall-clock", "process CPU")):
            mine, theirs = [r[k] for r in ours], [r[k] for r in sb3]
            # Rounds are paired (run back to back), so the ratio is the median of the per-round
            # ratios: a change of machine load between rounds cancels out.
            ratio = float(np.median(np.array(mine) / np.array(theirs)))
            ok = "yes" if ratio >= 1.5 else "**no**"
            out.append(
                f"| {name}, per {clock} second | {np.median(mine):.1f} | {np.median(theirs):.1f} "
                f"| {ratio:.2f}× | {ok} | {', '.join(f'{x:.0f}' for x in mine)} / "
                f"{', '.join(f'{y:.0f}' for y in theirs)} |"
            )
        return out

    lines = [
        "# SAC speed: cmpo against Stable-Baselines3",
        "",
        *machine_report(sys.argv, load_at_start),
        f"- Stable-Baselines3 {sys.modules['stable_baselines3'].__version__}; both sides: MLP "
        f"{NET} ReLU, batch {BATCH}, Adam 3e-4, learned temperature, float32 on CPU, one thread",
        f"- Subnormal floats: {args.subnormals} (`--subnormals`; a process-wide CPU setting, so "
        "both libraries run under it; `flush` is what every `cmpo` command sets)",
        "",
        "| measurement | cmpo (median) | SB3 (median) | cmpo / SB3 (median of paired "
        "ratios) | ≥ 1.5× | every round: cmpo / SB3 |",
        "|---|---:|---:|---:|:---:|---|",
        *rows(
            f"(a) gradient steps/s on a filled buffer, {args.rounds} alternating rounds of "
            f"{args.grad_steps}",
            ours_g,
            sb3_g,
        ),
        *rows(
            f"(b) env steps/s of Pendulum-v1 training, {args.e2e_steps} steps after "
            f"{LEARNING_STARTS} random ones, {args.e2e_repeats} runs each",
            ours_e,
            sb3_e,
        ),
        "",
        "Process CPU time leaves out the time this process waited while another one ran on its "
        "core; it does not remove contention for caches and memory bandwidth.",
        "",
        f"## Where cmpo's time goes ({args.profile_steps} training steps under cProfile)",
        "",
        "cProfile's own overhead inflates the Python-heavy parts; the shares are indicative.",
        "",
        *table,
        "",
        *ops,
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
