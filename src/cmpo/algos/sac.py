"""Soft Actor-Critic on real data only (paper Section 4.2; the model-free baseline).

One loop, CleanRL style: act, store, update, evaluate, and at each episode end log a row of
``metrics.csv`` and checkpoint (and inside episodes with ``train.checkpoint_every_steps``).
"""

from __future__ import annotations

from cmpo.engine.episodes import (
    EpisodeLog,
    checkpoint_if_due,
    collect,
    end_episode,
    evaluate_if_due,
)
from cmpo.engine.run import Run


def train(run: Run) -> None:
    """Train SAC for ``run.config.total_steps`` env steps (resuming where ``run`` stopped)."""
    cfg = run.config
    env, eval_env = run.make_env(), run.make_env(evaluation=True)
    agent = run.make_agent(env)
    buffer = run.real_buffer(env)

    obs = run.reset_env(env)
    episode = EpisodeLog.resume(run)
    with run.progress():
        while run.env_steps < cfg.total_steps:
            # -- collect one real transition with the current policy
            next_obs, terminated, truncated = collect(run, env, agent, buffer, obs, episode)

            # -- update the agent (Eqs. 8-10) on real batches
            if run.env_steps >= cfg.train.learning_starts:
                for _ in range(cfg.train.updates_per_step):
                    episode.add_losses(agent.update(buffer.sample(cfg.sac.batch_size, run.rng)))

            # -- periodic "checkpoint simulation" with the deterministic policy
            evaluate_if_due(run, agent, eval_env, episode)

            # -- episode end: log the row, checkpoint, reset (or a checkpoint inside it, if due)
            tensors = lambda: {"agent": agent.state_dict()}  # noqa: E731
            if terminated or truncated:
                obs = end_episode(run, env, agent, episode, terminated, tensors, {"real": buffer})
            else:
                obs = next_obs
                checkpoint_if_due(run, env, obs, episode, tensors, {"real": buffer})

    run.finish(agent, eval_env)
