"""Model-Based Policy Optimization (Janner et al. 2019; paper Sections 4.3 and 5.2).

One loop in the order of MBPO's algorithm: collect a real transition with the policy; every
``model_train_freq`` steps retrain the ensemble (Eq. 15) on all real data and branch ``k``-step
rollouts (Eq. 14, TS1) from real states into the model buffer; update SAC ``updates_per_step``
times on batches that mix a fixed real share with model data. The world-model part is
:class:`cmpo.models.world.WorldModel`, shared with AMPO and CMPO.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from cmpo.engine.episodes import (
    EpisodeLog,
    checkpoint_if_due,
    collect,
    end_episode,
    evaluate_if_due,
)
from cmpo.engine.run import Run
from cmpo.models.world import WorldModel
from cmpo.replay import ReplayBuffer


class Attachment(Protocol):
    """A part attached to the world model by a variant of MBPO (AMPO's adaptation)."""

    def after_rollout(self, run: Run, real: ReplayBuffer) -> None:
        """Runs after every retrain-and-rollout round."""
        ...

    def tensors(self) -> dict[str, Any]:
        """Its checkpoint tensors (restored by its own constructor from ``run.checkpoint``)."""
        ...


def train(run: Run, attach: Callable[[Run, WorldModel], Attachment] | None = None) -> None:
    """Train MBPO for ``run.config.total_steps`` env steps (resuming where ``run`` stopped).

    ``attach`` builds a part that works on the world model after each rollout round (AMPO).
    """
    cfg, m = run.config, run.config.mbpo
    env, eval_env = run.make_env(), run.make_env(evaluation=True)
    agent = run.make_agent(env)
    real = run.real_buffer(env)
    world = WorldModel(run, env)
    part = attach(run, world) if attach is not None else None
    n_real = round(m.real_ratio * cfg.sac.batch_size)

    obs = run.reset_env(env)
    episode = EpisodeLog.resume(run)
    with run.progress():
        while run.env_steps < cfg.total_steps:
            # -- collect one real transition with the current policy
            next_obs, terminated, truncated = collect(run, env, agent, real, obs, episode)

            # -- retrain the world model (Eq. 15) and branch rollouts from real states
            if world.due(run):
                world.retrain_and_rollout(run, real, agent.act)
                if part is not None:
                    part.after_rollout(run, real)

            # -- update SAC (Eqs. 8-10) on batches of real and model data
            if run.env_steps >= cfg.train.learning_starts and len(world.buffer) > 0:
                for _ in range(m.updates_per_step):
                    episode.add_losses(agent.update(world.mixed_batch(run, real, n_real)))

            # -- periodic "checkpoint simulation" with the deterministic policy
            evaluate_if_due(run, agent, eval_env, episode)

            # -- episode end: log the row, checkpoint, reset (or a checkpoint inside it, if due)
            tensors = lambda: {  # noqa: E731
                "agent": agent.state_dict(),
                **world.tensors(),
                **(part.tensors() if part is not None else {}),
            }
            if terminated or truncated:
                obs = end_episode(
                    run, env, agent, episode, terminated, tensors, world.buffers(real)
                )
            else:
                obs = next_obs
                checkpoint_if_due(run, env, obs, episode, tensors, world.buffers(real))

    run.finish(agent, eval_env)
