"""A minimal CleanRL-style off-policy loop for a Gymnasium env id (benchmark stand-in only).

Random actions for ``learning_starts`` steps, then one SAC gradient step per env step on a batch
from the replay buffer. The project's engine (``cmpo.algos.sac``) is the real training loop; this
file exists so that ``sac_pendulum.py`` and ``sac_speed.py`` exercise only the agent and buffer.
"""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from cmpo.agents.sac import SAC, SACConfig
from cmpo.replay import ReplayBuffer


@dataclass
class LoopResult:
    """What one training run produced."""

    agent: SAC
    """The trained agent."""
    episode_returns: list[float] = field(default_factory=list)
    """Undiscounted return of every finished training episode (stochastic policy)."""
    seconds_after_learning_starts: float = 0.0
    """Wall time of the env steps from ``learning_starts`` on (act, step, store, update)."""
    cpu_seconds_after_learning_starts: float = 0.0
    """CPU time of this process over the same steps (insensitive to time-sharing the core)."""
    steps_after_learning_starts: int = 0
    """Number of env steps in that time."""


def train(
    env_id: str,
    total_steps: int,
    config: SACConfig,
    seed: int,
    learning_starts: int = 100,
    buffer_size: int = 1_000_000,
    on_step: Callable[[int], None] | None = None,
) -> LoopResult:
    """Train SAC on ``env_id`` for ``total_steps`` env steps.

    Args:
        env_id: A Gymnasium id with ``Box`` spaces.
        total_steps: Env steps in all.
        config: The agent's hyper-parameters.
        seed: Seeds the env, the action space, the agent and the batch sampler.
        learning_starts: Uniform random actions and no updates before this step.
        buffer_size: Replay capacity.
        on_step: Called with the step index after every env step (profiling hooks).

    Returns:
        The agent, the training episode returns and the timing after ``learning_starts``.
    """
    if config.lr_schedule != "constant":
        raise ValueError(
            f"SACConfig.lr_schedule={config.lr_schedule!r}: this stand-in loop keeps the rates "
            "constant; train with `cmpo train` for a schedule"
        )
    env = gym.make(env_id)
    env.action_space.seed(seed)
    agent = SAC(env.observation_space, env.action_space, config, seed=seed)
    assert env.observation_space.shape is not None and env.action_space.shape is not None
    buffer = ReplayBuffer(
        min(buffer_size, total_steps), env.observation_space.shape, env.action_space.shape
    )
    rng = np.random.default_rng(seed)
    result = LoopResult(agent=agent)
    obs, _ = env.reset(seed=seed)
    episode_return = 0.0
    start, cpu_start = time.perf_counter(), time.process_time()
    for step in range(total_steps):
        if step == learning_starts:
            start, cpu_start = time.perf_counter(), time.process_time()
        if step < learning_starts:
            action = env.action_space.sample()
        else:
            action = agent.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        # next_obs is the true final observation (gym.make's time limit does not reset), and
        # terminated/truncated stay separate: a time-limit end is bootstrapped through.
        buffer.add(obs, action, reward, next_obs, terminated, truncated)
        episode_return += float(reward)
        if terminated or truncated:
            result.episode_returns.append(episode_return)
            episode_return = 0.0
            obs, _ = env.reset()
        else:
            obs = next_obs
        if step >= learning_starts:
            agent.update(buffer.sample(config.batch_size, rng))
        if on_step is not None:
            on_step(step)
    result.seconds_after_learning_starts = time.perf_counter() - start
    result.cpu_seconds_after_learning_starts = time.process_time() - cpu_start
    result.steps_after_learning_starts = max(total_steps - learning_starts, 0)
    env.close()
    return result


def evaluate(agent: SAC, env_id: str, episodes: int, seed: int) -> list[float]:
    """Returns of the deterministic policy ``tanh(mean)`` over ``episodes`` episodes.

    Args:
        agent: The agent to evaluate.
        env_id: A Gymnasium id.
        episodes: Number of episodes.
        seed: Seed of the first reset; later resets continue the env's generator.

    Returns:
        One undiscounted return per episode.
    """
    env = gym.make(env_id)
    returns = []
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        obs, _ = env.reset()
    env.close()
    return returns


def machine_report(argv: list[str], load_at_start: tuple[float, float, float]) -> list[str]:
    """Markdown lines naming the CPU, the cores this process may use, the load and the command.

    Args:
        argv: The command line (``sys.argv``).
        load_at_start: ``os.getloadavg()`` when the measurements began.

    Returns:
        Lines for the head of a results file.
    """
    model = platform.processor() or "unknown CPU"
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in lscpu.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    allowed = sorted(os.sched_getaffinity(0))
    start = ", ".join(f"{x:.2f}" for x in load_at_start)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return [
        f"- Machine: {model}, {os.cpu_count()} cores; this process pinned to cores {allowed}",
        f"- Load average (1, 5, 15 min): {start} at the start, {load} at the end; another"
        " engineer's processes were running on the machine meanwhile (mostly on the other core),"
        " so the timings carry noise",
        f"- torch {torch.__version__}, {torch.get_num_threads()} intra-op thread(s); "
        f"Python {platform.python_version()}",
        f"- Date: {datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}",
        f"- Command: `taskset -c {','.join(map(str, allowed))} .venv/bin/python {' '.join(argv)}`",
    ]
