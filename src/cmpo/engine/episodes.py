"""What every training loop does with the real env.

Collect a step, evaluate when due, and keep one ``metrics.csv`` row per episode.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from cmpo.agents.sac import METRIC_KEYS, SAC
from cmpo.engine.run import Run
from cmpo.replay import ReplayBuffer

#: SAC's loss names (``losses/<name>`` in ``SAC.update``'s result).
LOSS_KEYS = tuple(key.split("/", 1)[1] for key in METRIC_KEYS)


class EpisodeLog:
    """Return, length and mean agent losses of the running training episode."""

    def __init__(self) -> None:
        self._reset()

    @classmethod
    def resume(cls, run: Run) -> EpisodeLog:
        """A new log, or (after ``run.reset_env`` resumed inside an episode) that episode's."""
        log = cls()
        if run.resumed_episode is not None:
            log.load_state_dict(run.resumed_episode)
        return log

    def _reset(self) -> None:
        self.ret = 0.0
        self.length = 0
        self._sums: dict[str, float] = {}
        self._updates = 0

    def step(self, reward: float) -> None:
        """Count one env step's reward."""
        self.ret += reward
        self.length += 1

    def add_losses(self, info: dict[str, float]) -> None:
        """Add one agent update's ``losses/…`` values."""
        for key, value in info.items():
            name = key.split("/", 1)[-1]
            self._sums[name] = self._sums.get(name, 0.0) + value
        self._updates += 1

    def state_dict(self) -> dict[str, Any]:
        """The running episode's sums as plain data (a checkpoint inside an episode)."""
        return {
            "ret": self.ret,
            "length": self.length,
            "sums": dict(self._sums),
            "updates": self._updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue the episode saved by :meth:`state_dict`."""
        self.ret, self.length = float(state["ret"]), int(state["length"])
        self._sums = {k: float(v) for k, v in state["sums"].items()}
        self._updates = int(state["updates"])

    def loss_means(self) -> dict[str, float]:
        """``loss_<name>`` means over the episode's updates (NaN before the first update)."""
        if self._updates == 0:
            return {f"loss_{k}": float(np.nan) for k in LOSS_KEYS}
        return {f"loss_{k}": v / self._updates for k, v in self._sums.items()}

    def finish(
        self, run: Run, agent: SAC, terminated: bool, extra: dict[str, float] | None = None
    ) -> None:
        """Write the episode's ``metrics.csv`` row (and TensorBoard scalars) and start anew."""
        run.episode += 1
        run.logger.record("train/episode", run.episode)
        run.logger.record("train/return", self.ret)
        run.logger.record("train/length", self.length)
        run.logger.record("train/diverged", float(terminated))
        run.logger.record("train/alpha", agent.alpha)
        for key, value in {**self.loss_means(), **(extra or {})}.items():
            run.logger.record(f"train/{key}", value)
        run.logger.dump(run.env_steps)
        run.show(ret=self.ret)
        self._reset()


def remaining_fraction(env_steps: int, total_steps: int) -> float:
    """The share of the run still ahead, ``1 − env_steps/total_steps`` clipped to ``[0, 1]``.

    Stable-Baselines3's ``progress_remaining``, the factor of its linear schedule.

    >>> remaining_fraction(250, 1000), remaining_fraction(1000, 1000)
    (0.75, 0.0)
    """
    return min(max(1.0 - env_steps / total_steps, 0.0), 1.0)


def collect(
    run: Run,
    env: gym.Env[Any, Any],
    agent: SAC,
    buffer: ReplayBuffer,
    obs: np.ndarray,
    episode: EpisodeLog,
) -> tuple[np.ndarray, bool, bool]:
    """One real env step with the actor's gains (Algorithm 1, "collect environment data").

    Until ``learning_starts`` the warm-up's actions: uniformly random, or the untrained actor's
    samples with ``train.warmup = "policy"``. The transition is stored with its learning reward
    (``Run.learning_reward``). With ``sac.lr_schedule = "linear"`` the agent's learning rates
    are then set for the updates of this env step (:func:`remaining_fraction`). Returns
    ``(next_obs, terminated, truncated)``.
    """
    cfg = run.config
    if run.env_steps < cfg.train.learning_starts and cfg.train.warmup == "uniform":
        action = run.random_action(env)
    else:
        action = agent.check_action(agent.act(obs))
    next_obs, reward, terminated, truncated, info = env.step(action)
    stored = run.learning_reward(env, float(reward), info, cfg.sac.gamma)
    buffer.add(obs, action, stored, next_obs, terminated, truncated)
    episode.step(float(reward))
    run.advance()
    if cfg.sac.lr_schedule == "linear":
        agent.set_lr_fraction(remaining_fraction(run.env_steps, cfg.total_steps))
    return np.asarray(next_obs), bool(terminated), bool(truncated)


def end_episode(
    run: Run,
    env: gym.Env[Any, Any],
    agent: SAC,
    episode: EpisodeLog,
    terminated: bool,
    tensors: Callable[[], dict[str, Any]],
    buffers: dict[str, ReplayBuffer],
    extra: dict[str, float] | None = None,
) -> np.ndarray:
    """Episode end ("until environment DONE"): log the row, checkpoint when due, reset.

    ``tensors`` is called only when a checkpoint is due. Returns the first observation of the
    next episode.
    """
    episode.finish(run, agent, terminated, extra)
    # A step-count checkpoint that falls on an episode's end is an ordinary end-of-episode one.
    if run.checkpoint_due() or run.mid_episode_checkpoint_due():
        run.save(tensors(), buffers, env)
    return run.reset_env(env)


def checkpoint_if_due(
    run: Run,
    env: gym.Env[Any, Any],
    obs: np.ndarray,
    episode: EpisodeLog,
    tensors: Callable[[], dict[str, Any]],
    buffers: dict[str, ReplayBuffer],
    extra: dict[str, Callable[[], Any]] | None = None,
) -> None:
    """A checkpoint inside an episode, every ``train.checkpoint_every_steps`` env steps.

    It holds, besides what an episode end's holds, the arm's state, the next observation
    ``obs``, the episode's running sums and, per name in ``extra``, that function's plain data
    (a loop's own per-episode sums). On resume :meth:`Run.reset_env` continues the episode and
    :meth:`EpisodeLog.resume` and ``run.resumed_extra[name]`` give back the sums.
    """
    if run.mid_episode_checkpoint_due():
        mid = {
            "obs": np.asarray(obs).tolist(),
            "env": env.unwrapped.get_state(),  # type: ignore[attr-defined]
            "episode": episode.state_dict(),
            "extra": {name: state() for name, state in (extra or {}).items()},
        }
        run.save(tensors(), buffers, env, mid_episode=mid)


def evaluate_if_due(run: Run, agent: SAC, eval_env: gym.Env[Any, Any], episode: EpisodeLog) -> None:
    """The periodic "checkpoint simulation" with the deterministic policy, when it is due."""
    if run.eval_due():
        metrics = run.evaluate(agent, eval_env)
        run.show(ret=episode.ret, eval=metrics.get("rmse_1", metrics["return"]))
