"""Environment speed: single-env step() against Pendulum-v1, batched throughput against N.

Run pinned to one core, e.g. ``taskset -c 0 .venv/bin/python benchmarks/env_speed.py``. Our
single env and Pendulum-v1, and the vector env's two kernels (numpy, and the compiled one), are
timed in alternating rounds in one process, so that this machine's drift affects both alike.
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np
import torch

import cmpo  # noqa: F401  (registers the env)
from cmpo.cli import configure_torch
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


def single_envs(env_ids: tuple[str, ...], n: int, rounds: int) -> dict[str, tuple[float, float]]:
    """µs per step through ``gym.make`` (with its checker wrappers) and on the raw env, per id.

    Best of ``rounds`` alternating timings of ``n`` steps, so that drift hits every env alike.
    """
    steps = {}
    for env_id in env_ids:
        env = gym.make(env_id)
        action = np.zeros(env.action_space.shape, dtype=np.float32)
        for kind, e in (("wrapped", env), ("raw", env.unwrapped)):
            e.reset(seed=0)

            def step(e=e, action=action) -> None:
                _, _, term, trunc, _ = e.step(action)
                if term or trunc:
                    e.reset()

            steps[env_id, kind] = step
    best = dict.fromkeys(steps, np.inf)
    for _ in range(rounds):
        for key, step in steps.items():
            best[key] = min(best[key], per_step_us(step, n, repeats=1))
    return {env_id: (best[env_id, "wrapped"], best[env_id, "raw"]) for env_id in env_ids}


KERNELS = ("numpy", "compiled")


def batched(num_envs: int, steps: int, rounds: int) -> tuple[dict[str, float], float]:
    """Best µs per batched step of each kernel over alternating rounds, and build time.

    The build time is the compiled env's construction, i.e. its compilation (Inductor's disk
    cache shortens reruns).
    """
    envs, build_s = {}, {}
    for kernel in KERNELS:
        start = time.perf_counter()
        envs[kernel] = gym.make_vec(
            ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point", kernel=kernel
        )
        build_s[kernel] = time.perf_counter() - start
        envs[kernel].reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (num_envs, 6)).astype(np.float32)
    best = dict.fromkeys(KERNELS, np.inf)
    for _ in range(rounds):
        for kernel, env in envs.items():
            best[kernel] = min(best[kernel], per_step_us(lambda e=env: e.step(actions), steps, 1))
    return best, build_s["compiled"]


def main() -> None:
    """Print the results as markdown."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="single-env steps per timing")
    parser.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    args = parser.parse_args()
    configure_torch()  # one thread and flushed subnormals, as `cmpo train` runs
    print(
        f"machine: {platform.processor() or platform.machine()}, numpy {np.__version__}, "
        f"gymnasium {gym.__version__}, torch {torch.__version__}\n"
    )
    single = single_envs((ENV_ID, "Pendulum-v1"), args.steps, args.rounds)
    ours, pendulum = single[ENV_ID], single["Pendulum-v1"]
    print("| env | step via gym.make [µs] | raw step [µs] |")
    print("|---|---|---|")
    print(f"| Pendulum-v1 | {pendulum[0]:.2f} | {pendulum[1]:.2f} |")
    print(f"| {ENV_ID} | {ours[0]:.2f} | {ours[1]:.2f} |")
    print(
        f"| ratio ours / Pendulum | {ours[0] / pendulum[0]:.2f}× | {ours[1] / pendulum[1]:.2f}× |"
    )
    print(
        "\n| arms N | numpy: arm-steps/s | numpy: µs per step "
        "| compiled: arm-steps/s | compiled: µs per step | compile [s] |"
    )
    print("|---|---|---|---|---|---|")
    for n in (1, 64, 1024, 4096):
        steps = {1: 3000, 64: 2000, 1024: 300, 4096: 100}[n]
        us, compile_s = batched(n, steps, args.rounds)
        cells = " | ".join(f"{n / us[k]:.3f} M | {us[k]:.1f}" for k in KERNELS)
        print(f"| {n} | {cells} | {compile_s:.1f} |")


if __name__ == "__main__":
    main()
