"""Environment speed: single-env step() against Pendulum-v1, batched throughput against N.

Run pinned to one core, e.g. ``taskset -c 0 .venv/bin/python benchmarks/env_speed.py``.
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np

import cmpo  # noqa: F401  (registers the env)
from cmpo.envs import ENV_ID


def per_step_us(step, n: int, repeats: int = 5) -> float:
    """Best of ``repeats`` timings of ``n`` calls, in microseconds per call."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n):
            step()
        best = min(best, (time.perf_counter() - start) / n)
    return best * 1e6


def single_env(env_id: str, n: int, **kwargs) -> tuple[float, float]:
    """µs per step through ``gym.make`` (with its checker wrappers) and on the raw env."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, dtype=np.float32)

    def step(e=env) -> None:
        _, _, term, trunc, _ = e.step(action)
        if term or trunc:
            e.reset()

    wrapped = per_step_us(step, n)
    raw = env.unwrapped
    raw.reset(seed=0)
    return wrapped, per_step_us(lambda: step(raw), n)


def batched(num_envs: int, steps: int) -> float:
    """Arm-steps per second of the numpy-batched vector env."""
    envs = gym.make_vec(ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (num_envs, 6)).astype(np.float32)
    us = per_step_us(lambda: envs.step(actions), steps, repeats=3)
    return num_envs / (us * 1e-6)


def main() -> None:
    """Print the results as markdown."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="single-env steps per timing")
    args = parser.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, numpy {np.__version__}, "
        f"gymnasium {gym.__version__}\n"
    )
    ours = single_env(ENV_ID, args.steps)
    pendulum = single_env("Pendulum-v1", args.steps)
    print("| env | step via gym.make [µs] | raw step [µs] |")
    print("|---|---|---|")
    print(f"| Pendulum-v1 | {pendulum[0]:.2f} | {pendulum[1]:.2f} |")
    print(f"| {ENV_ID} | {ours[0]:.2f} | {ours[1]:.2f} |")
    print(
        f"| ratio ours / Pendulum | {ours[0] / pendulum[0]:.2f}× | {ours[1] / pendulum[1]:.2f}× |"
    )
    print("\n| arms N | arm-steps/s | µs per batched step |")
    print("|---|---|---|")
    for n in (1, 64, 1024, 4096):
        steps = {1: 5000, 64: 3000, 1024: 600, 4096: 300}[n]
        rate = batched(n, steps)
        print(f"| {n} | {rate / 1e6:.3f} M | {n / rate * 1e6:.1f} |")


if __name__ == "__main__":
    main()
