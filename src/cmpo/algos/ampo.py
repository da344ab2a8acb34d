"""AMPO: MBPO with unsupervised model adaptation (Shen et al. 2020; SPEC.md section 6).

MBPO's loop (``algos/mbpo.py``) with one addition: after each model training and rollout, and
until ``ampo.stop_after`` env steps, an adaptation phase aligns the ensemble trunk's features of
real and model-buffer ``(s, a)`` by minimising a WGAN-GP estimate of their Wasserstein-1
distance (:class:`cmpo.models.adaptation.ModelAdapter`); the next model training warm-starts
from the adapted trunk. Each phase writes one ``adapt.csv`` row (the ``adapt/`` namespace).
"""

from __future__ import annotations

import numpy as np
import torch

from cmpo.engine.episodes import EpisodeLog, collect, end_episode, evaluate_if_due
from cmpo.engine.run import Run
from cmpo.models.adaptation import AdaptReport, ModelAdapter, elite_mse
from cmpo.models.world import WorldModel, model_data
from cmpo.replay import ReplayBuffer


def train(run: Run) -> None:
    """Train AMPO for ``run.config.total_steps`` env steps (resuming where ``run`` stopped)."""
    cfg, m = run.config, run.config.mbpo
    assert cfg.seed is not None
    env, eval_env = run.make_env(), run.make_env(evaluation=True)
    agent = run.make_agent(env)
    real = run.real_buffer(env)
    world = WorldModel(run, env)
    # AMPO's part: critics and optimisers attached to the world model's ensemble, and the
    # generator of the adaptation minibatches (WorldModel uses seed and seed + 1).
    adapter = ModelAdapter(world.model, cfg.ampo, seed=cfg.seed + 3)
    adapt_generator = torch.Generator().manual_seed(cfg.seed + 2)
    if run.checkpoint is not None:
        adapter.load_state_dict(run.checkpoint.tensors["adapter"])
        adapt_generator.set_state(run.checkpoint.tensors["adapt_generator"])
    policy = lambda o: agent.act(o, deterministic=True)  # noqa: E731
    n_real = round(m.real_ratio * cfg.sac.batch_size)

    obs = run.reset_env(env)
    episode = EpisodeLog()
    with run.progress():
        while run.env_steps < cfg.total_steps:
            # -- collect one real transition with the current policy
            next_obs, terminated, truncated = collect(run, env, agent, real, obs, episode)

            # -- retrain the world model (Eq. 15) and branch rollouts from real states
            if world.due(run):
                world.retrain_and_rollout(run, real, agent.act)
                # -- AMPO: align the trunk's features of real and model (s, a)
                if run.env_steps <= cfg.ampo.stop_after and len(world.buffer) > 0:
                    adaptation_phase(run, world, adapter, real, adapt_generator)

            # -- update SAC (Eqs. 8-10) on batches of real and model data
            if run.env_steps >= cfg.train.learning_starts and len(world.buffer) > 0:
                for _ in range(m.updates_per_step):
                    episode.add_losses(agent.update(world.mixed_batch(run, real, n_real)))

            # -- periodic "checkpoint simulation" with the deterministic policy
            evaluate_if_due(run, policy, eval_env, episode)

            # -- episode end: log the row, checkpoint, reset
            if terminated or truncated:
                tensors = lambda: {  # noqa: E731
                    "agent": agent.state_dict(),
                    **world.tensors(),
                    "adapter": adapter.state_dict(),
                    "adapt_generator": adapt_generator.get_state(),
                }
                obs = end_episode(
                    run, env, agent, episode, terminated, tensors, world.buffers(real)
                )
            else:
                obs = next_obs

    run.finish(agent.state_dict(), policy, eval_env)


def adaptation_phase(
    run: Run,
    world: WorldModel,
    adapter: ModelAdapter,
    real: ReplayBuffer,
    generator: torch.Generator,
) -> AdaptReport:
    """One adaptation phase on all real and model-buffer ``(s, a)``, logged as ``adapt/``.

    The elites' MSE is measured right before and after on the newest ``ampo.holdout_size``
    real transitions, so its change is the adaptation's effect on the predictions.
    """
    real_inputs, real_targets = model_data(real)
    model_inputs, _ = model_data(world.buffer)
    rows = newest_rows(real, run.config.ampo.holdout_size)
    hold_x = torch.from_numpy(real_inputs[rows])
    hold_y = torch.from_numpy(real_targets[rows])
    mse_before = elite_mse(world.model, hold_x, hold_y)
    report = adapter.adapt(torch.from_numpy(real_inputs), torch.from_numpy(model_inputs), generator)
    mse_after = elite_mse(world.model, hold_x, hold_y)

    record = run.logger.record
    record("adapt/distance_before", report.distance_before)
    record("adapt/distance_after", report.distance_after)
    record("adapt/critic_loss", report.critic_loss)
    record("adapt/feature_loss", report.feature_loss)
    record("adapt/gradient_penalty", report.gradient_penalty)
    record("adapt/holdout_mse_before", mse_before)
    record("adapt/holdout_mse_after", mse_after)
    record("adapt/real_size", len(real))
    record("adapt/model_size", len(world.buffer))
    record("adapt/adapt_time_s", report.wall_time_s)
    run.logger.dump(run.env_steps)
    return report


def newest_rows(buffer: ReplayBuffer, count: int) -> np.ndarray:
    """Storage indices of the newest ``min(count, len(buffer))`` transitions, oldest first.

    The buffer is a ring: the ``k``-th transition ever added sits at ``k % capacity``.

    Example:
        >>> buf = ReplayBuffer(3, (1,), (1,))
        >>> for i in range(4):
        ...     buf.add(np.full(1, i), np.zeros(1), 0.0, np.zeros(1), False, False)
        >>> newest_rows(buf, 2).tolist()
        [2, 0]
    """
    total = buffer.total_added
    k = min(count, len(buffer))
    return np.arange(total - k, total) % buffer.capacity
