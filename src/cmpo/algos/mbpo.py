"""Model-Based Policy Optimization (Janner et al. 2019; paper Sections 4.3 and 5.2).

One loop in the order of MBPO's algorithm: collect a real transition with the policy; every
``model_train_freq`` steps retrain the ensemble (Eq. 15) on all real data and branch ``k``-step
rollouts (Eq. 14, TS1) from real states into the model buffer; update SAC ``updates_per_step``
times on batches that mix a fixed real share with model data.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from cmpo.engine.episodes import EpisodeLog, collect, evaluate_if_due
from cmpo.engine.run import Run
from cmpo.envs.tracking_env import ManipulatorTrackingEnv
from cmpo.models.ensemble import GaussianEnsemble
from cmpo.models.rollout import ModelEnv, Termination, branched_rollout, rollout_length
from cmpo.models.termination import arm_termination, no_termination
from cmpo.models.trainer import ModelTrainer
from cmpo.replay import ReplayBuffer, concat_batches


def termination_for(env: gym.Env[Any, Any]) -> Termination:
    """The pure termination function matching a real env."""
    base = env.unwrapped
    if isinstance(base, ManipulatorTrackingEnv):
        limit = base.config.velocity_limit
        return lambda next_obs: arm_termination(next_obs, limit)
    return no_termination


def model_data(buffer: ReplayBuffer) -> tuple[np.ndarray, np.ndarray]:
    """Inputs ``(s, a)`` and targets ``(Δs, r)`` of every real transition (Eq. 14)."""
    d = buffer.data()
    inputs = np.concatenate([d["obs"], d["action"]], axis=1)
    targets = np.concatenate([d["next_obs"] - d["obs"], d["reward"][:, None]], axis=1)
    return inputs, targets


def train(run: Run) -> None:
    """Train MBPO for ``run.config.total_steps`` env steps (resuming where ``run`` stopped)."""
    cfg, m = run.config, run.config.mbpo
    assert cfg.seed is not None
    env, eval_env = run.make_env(), run.make_env(evaluation=True)
    agent = run.make_agent(env)
    real = run.real_buffer(env)
    obs_dim, act_dim = real.obs_shape[0], real.action_shape[0]
    model = GaussianEnsemble(obs_dim + act_dim, obs_dim + 1, cfg.model, seed=cfg.seed)
    trainer = ModelTrainer(model, cfg.model_trainer, seed=cfg.seed)
    rollout_generator = torch.Generator().manual_seed(cfg.seed + 1)
    model_buffer = ReplayBuffer(m.model_buffer_size, real.obs_shape, real.action_shape)
    if run.checkpoint is not None:
        tensors = run.checkpoint.tensors
        model.load_state_dict(tensors["model"])
        trainer.optimizer.load_state_dict(tensors["model_optimizer"])
        trainer.generator.set_state(tensors["model_generator"])
        rollout_generator.set_state(tensors["rollout_generator"])
        model_buffer = ReplayBuffer.load(run.checkpoint.buffers["model"])
    model_env = ModelEnv(
        model, termination_for(env), m.propagation, m.model_noise, rollout_generator
    )
    policy = lambda o: agent.act(o, deterministic=True)  # noqa: E731
    n_real = round(m.real_ratio * cfg.sac.batch_size)

    obs = run.reset_env(env)
    episode = EpisodeLog()
    with run.progress():
        while run.env_steps < cfg.total_steps:
            # -- collect one real transition with the current policy
            next_obs, terminated, truncated = collect(run, env, agent, real, obs, episode)

            # -- retrain the world model (Eq. 15) and branch rollouts from real states
            learning = run.env_steps >= cfg.train.learning_starts
            if learning and run.env_steps % m.model_train_freq == 0:
                start = time.perf_counter()
                report = trainer.train(*model_data(real))
                fit_time = time.perf_counter() - start
                k = rollout_length(run.env_steps, m.rollout_schedule)
                start_obs = real.sample(m.rollout_batch_size, run.rng).obs.numpy()
                start = time.perf_counter()
                rollouts = branched_rollout(model_env, agent.act, start_obs, k)
                model_buffer.add(
                    rollouts.obs,
                    rollouts.action,
                    rollouts.reward,
                    rollouts.next_obs,
                    rollouts.terminated,
                    np.zeros(len(rollouts), dtype=bool),
                )
                log_model(
                    run,
                    report,
                    k,
                    len(rollouts),
                    len(model_buffer),
                    fit_time,
                    time.perf_counter() - start,
                )

            # -- update SAC (Eqs. 8-10) on batches of real and model data
            if learning and len(model_buffer) > 0:
                for _ in range(m.updates_per_step):
                    batch = concat_batches(
                        real.sample(n_real, run.rng),
                        model_buffer.sample(cfg.sac.batch_size - n_real, run.rng),
                    )
                    episode.add_losses(agent.update(batch))

            # -- periodic "checkpoint simulation" with the deterministic policy
            evaluate_if_due(run, policy, eval_env, episode)

            # -- episode end: log the row, checkpoint, reset
            if terminated or truncated:
                episode.finish(run, agent, terminated)
                if run.checkpoint_due():
                    tensors = {
                        "agent": agent.state_dict(),
                        "model": model.state_dict(),
                        "model_optimizer": trainer.optimizer.state_dict(),
                        "model_generator": trainer.generator.get_state(),
                        "rollout_generator": rollout_generator.get_state(),
                    }
                    run.save(tensors, {"real": real, "model": model_buffer}, env)
                obs = run.reset_env(env)
            else:
                obs = next_obs

    run.finish(agent.state_dict(), policy, eval_env)


def log_model(
    run: Run,
    report: Any,
    rollout_len: int,
    rollout_count: int,
    buffer_size: int,
    fit_time: float,
    rollout_time: float,
) -> None:
    """One ``model.csv`` row per retrain (the ``model/`` namespace)."""
    record = run.logger.record
    record("model/train_nll", report.train_nll)
    mse = list(report.holdout_mse)
    record("model/holdout_mse", float(np.mean(mse)))
    for i, value in enumerate(mse):
        record(f"model/holdout_mse_{i}", value)
    record("model/elite_mask", float(sum(1 << i for i in report.elites)))
    record("model/logvar_min", report.logvar_min)
    record("model/logvar_max", report.logvar_max)
    record("model/epochs", report.epochs)
    record("model/rollout_length", rollout_len)
    record("model/rollout_transitions", rollout_count)
    record("model/buffer_size", buffer_size)
    record("model/train_time_s", fit_time)
    record("model/rollout_time_s", rollout_time)
    run.logger.dump(run.env_steps)
