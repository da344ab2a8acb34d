"""Soft Actor-Critic on real data only (paper Section 4.2; the model-free baseline).

One loop, CleanRL style: act, store, update, evaluate, and at each episode end log a row of
``metrics.csv`` and checkpoint.
"""

from __future__ import annotations

import numpy as np

from cmpo.engine.run import Run
from cmpo.replay import ReplayBuffer


def train(run: Run) -> None:
    """Train SAC for ``run.config.total_steps`` env steps (resuming where ``run`` stopped)."""
    cfg = run.config
    env, eval_env = run.make_env(), run.make_env(evaluation=True)
    agent = run.make_agent(env)
    obs_shape, action_shape = env.observation_space.shape, env.action_space.shape
    assert obs_shape is not None and action_shape is not None
    buffer = ReplayBuffer(min(cfg.train.buffer_size, cfg.total_steps), obs_shape, action_shape)
    if run.checkpoint is not None:
        buffer = ReplayBuffer.load(run.checkpoint.buffers["real"])
    policy = lambda o: agent.act(o, deterministic=True)  # noqa: E731

    obs = run.reset_env(env)
    episode_return, episode_len, losses = 0.0, 0, LossAverager()
    with run.progress() as bar:
        while run.env_steps < cfg.total_steps:
            # -- collect one real transition with the current policy
            if run.env_steps < cfg.train.learning_starts:
                action = run.random_action(env)
            else:
                action = agent.act(obs)
            next_obs, reward, terminated, truncated, info = env.step(action)
            stored = run.learning_reward(env, float(reward), info, cfg.sac.gamma)
            buffer.add(obs, action, stored, next_obs, terminated, truncated)
            episode_return += float(reward)
            episode_len += 1
            run.env_steps += 1
            bar.update(1)

            # -- update the agent (Eqs. 8-10) on real batches
            if run.env_steps >= cfg.train.learning_starts:
                for _ in range(cfg.train.updates_per_step):
                    losses.add(agent.update(buffer.sample(cfg.sac.batch_size, run.rng)))

            # -- periodic "checkpoint simulation" with the deterministic policy
            if run.eval_due():
                metrics = run.evaluate(policy, eval_env)
                run.show(ret=episode_return, eval=metrics.get("rmse_1", metrics["return"]))

            # -- episode end: log the row, checkpoint, reset
            if terminated or truncated:
                run.episode += 1
                run.logger.record("train/episode", run.episode)
                run.logger.record("train/return", episode_return)
                run.logger.record("train/length", episode_len)
                run.logger.record("train/diverged", float(terminated))
                run.logger.record("train/alpha", agent.alpha)
                for key, value in losses.means().items():
                    run.logger.record(f"train/{key}", value)
                run.logger.dump(run.env_steps)
                run.show(ret=episode_return)
                if run.checkpoint_due():
                    run.save({"agent": agent.state_dict()}, {"real": buffer}, env)
                obs = run.reset_env(env)
                episode_return, episode_len, losses = 0.0, 0, LossAverager()
            else:
                obs = next_obs

    if run.last_eval_step != run.env_steps:  # the final evaluation, unless one just ran
        run.evaluate(policy, eval_env)
    run.finish(agent.state_dict())


class LossAverager:
    """Mean of each loss over the updates of one episode."""

    KEYS = ("critic", "actor", "temperature", "alpha", "entropy", "q_mean")

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self._count = 0

    def add(self, info: dict[str, float]) -> None:
        """Add one update's ``losses/…`` values."""
        for key, value in info.items():
            name = key.split("/", 1)[-1]
            self._sums[name] = self._sums.get(name, 0.0) + value
        self._count += 1

    def means(self) -> dict[str, float]:
        """``loss_<name>`` means; NaN (an empty cell) before the first update."""
        if self._count == 0:
            return {f"loss_{k}": float(np.nan) for k in self.KEYS}
        return {f"loss_{k}": v / self._count for k, v in self._sums.items()}
