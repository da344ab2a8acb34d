"""The world-model part every model-based loop shares (MBPO, AMPO, CMPO).

:class:`WorldModel` bundles the Gaussian ensemble (Eqs. 13-15), its trainer, the model buffer
and the rollout machinery, so that ``algos/mbpo.py``, ``algos/ampo.py`` and ``algos/cmpo.py``
hold only what their algorithm adds: one call retrains the ensemble on all real data and
branches ``k``-step rollouts from real states into the model buffer, logging one ``model.csv``
row (the ``model/`` namespace).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from cmpo.engine.run import Run
from cmpo.engine.run_folder import RunError
from cmpo.envs.tracking_env import ManipulatorTrackingEnv
from cmpo.models.ensemble import GaussianEnsemble
from cmpo.models.rollout import ModelEnv, Termination, branched_rollout, rollout_length
from cmpo.models.termination import arm_termination, no_termination
from cmpo.models.trainer import ModelTrainer, TrainReport
from cmpo.replay import Batch, ReplayBuffer, concat_batches

__all__ = ["RetrainLog", "WorldModel", "model_data", "termination_for"]


def termination_for(env: gym.Env[Any, Any]) -> Termination:
    """The pure termination function matching a real env."""
    base = env.unwrapped
    if isinstance(base, ManipulatorTrackingEnv):
        limit = base.config.velocity_limit
        return lambda next_obs: arm_termination(next_obs, limit)
    return no_termination


def model_data(buffer: ReplayBuffer) -> tuple[np.ndarray, np.ndarray]:
    """Raw inputs ``(s, a)`` and targets ``(Δs, r)`` of every real transition (Eq. 14).

    The inputs are raw: an ``input_transform`` on the ensemble (CMPO's ``φ``) maps them.
    """
    d = buffer.data()
    inputs = np.concatenate([d["obs"], d["action"]], axis=1)
    targets = np.concatenate([d["next_obs"] - d["obs"], d["reward"][:, None]], axis=1)
    return inputs, targets


@dataclass(frozen=True)
class RetrainLog:
    """What one retrain-and-rollout round did (also written to ``model.csv``)."""

    report: TrainReport
    rollout_length: int
    rollout_transitions: int
    train_time_s: float
    rollout_time_s: float
    rollout_nonfinite: int = 0
    """Rollout transitions that ended at a non-finite prediction (stored as divergences)."""


class WorldModel:
    """Ensemble, trainer, model buffer and rollouts of one run, restored on resume.

    Args:
        run: The run (its config's ``model``, ``model_trainer``, ``mbpo`` and ``seed``).
        env: The real env (spaces and termination function).
        in_dim: Input size the ensemble's networks see; ``obs + act`` unless an
            ``input_transform`` changes it.
        input_transform: Optional map of raw ``(s, a)`` inputs (CMPO's ``(s, φ(s), a)``).
    """

    def __init__(
        self,
        run: Run,
        env: gym.Env[Any, Any],
        in_dim: int | None = None,
        input_transform: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        cfg = run.config
        assert cfg.seed is not None
        obs_shape, act_shape = env.observation_space.shape, env.action_space.shape
        assert obs_shape is not None and act_shape is not None
        obs_dim, act_dim = obs_shape[0], act_shape[0]
        self.settings = cfg.mbpo
        self.model = GaussianEnsemble(
            in_dim if in_dim is not None else obs_dim + act_dim,
            obs_dim + 1,
            cfg.model,
            seed=cfg.seed,
            input_transform=input_transform,
        )
        self.trainer = ModelTrainer(self.model, cfg.model_trainer, seed=cfg.seed)
        self.rollout_generator = torch.Generator().manual_seed(cfg.seed + 1)
        self.buffer = ReplayBuffer(self.settings.model_buffer_size, obs_shape, act_shape)
        # Transitions of each of the last `retain_rollouts` rounds, oldest first: the model
        # buffer holds these rounds and nothing older (SPEC §6), whatever their length k.
        self.rounds: list[int] = []
        if run.checkpoint is not None:
            tensors = run.checkpoint.tensors
            self.model.load_state_dict(tensors["model"])
            self.trainer.optimizer.load_state_dict(tensors["model_optimizer"])
            self.trainer.generator.set_state(tensors["model_generator"])
            self.rollout_generator.set_state(tensors["rollout_generator"])
            self.buffer = ReplayBuffer.load(run.checkpoint.buffers["model"])
            self.rounds = _saved_rounds(run, tensors, len(self.buffer))
        self.env = ModelEnv(
            self.model,
            termination_for(env),
            self.settings.propagation,
            self.settings.model_noise,
            self.rollout_generator,
        )
        # A predicted divergence (or a non-finite prediction) is stored like a real one
        # (docs/spec-notes.md §21 and §24): r_min/(1−γ) under "absorbing"; under "terminal"
        # the arm's own reward at a divergence, its lower bound r_min.
        self.divergence_value = run.divergence_value(env, cfg.sac.gamma)
        if self.divergence_value is None and isinstance(env.unwrapped, ManipulatorTrackingEnv):
            self.divergence_value = env.unwrapped.config.reward_lower_bound
        self.rollout_nonfinite = 0  # of the latest rollout (model.csv's rollout_nonfinite)

    def due(self, run: Run) -> bool:
        """Whether the model is retrained at this env step (every ``model_train_freq``)."""
        learning = run.env_steps >= run.config.train.learning_starts
        return learning and run.env_steps % self.settings.model_train_freq == 0

    def retrain(self, real: ReplayBuffer) -> tuple[TrainReport, float]:
        """Fit the ensemble (Eq. 15) on all real data, warm started; returns report and seconds."""
        start = time.perf_counter()
        report = self.trainer.train(*model_data(real))
        return report, time.perf_counter() - start

    def rollout(
        self, run: Run, real: ReplayBuffer, policy: Callable[[np.ndarray], np.ndarray]
    ) -> tuple[int, int, float]:
        """Branch ``k``-step rollouts (Eq. 14, TS1) from real states into the model buffer.

        Returns ``(k, transitions added, seconds)``.
        """
        m = self.settings
        k = rollout_length(run.env_steps, m.rollout_schedule)
        start_obs = real.sample(m.rollout_batch_size, run.rng).obs.numpy()
        start = time.perf_counter()
        rollouts = branched_rollout(self.env, policy, start_obs, k)
        self.rollout_nonfinite = rollouts.nonfinite
        reward = rollouts.reward
        if self.divergence_value is not None:
            reward = np.where(rollouts.terminated, self.divergence_value, reward)
        self.buffer.add(
            rollouts.obs,
            rollouts.action,
            reward,
            rollouts.next_obs,
            rollouts.terminated,
            np.zeros(len(rollouts), dtype=bool),
        )
        self.rounds = [*self.rounds, len(rollouts)][-m.retain_rollouts :]
        self.buffer.keep_newest(sum(self.rounds))
        return k, len(rollouts), time.perf_counter() - start

    def retrain_and_rollout(
        self,
        run: Run,
        real: ReplayBuffer,
        policy: Callable[[np.ndarray], np.ndarray],
        log: bool = True,
    ) -> RetrainLog:
        """:meth:`retrain`, then :meth:`rollout`; one ``model.csv`` row unless ``log=False``."""
        report, fit_time = self.retrain(real)
        k, count, rollout_time = self.rollout(run, real, policy)
        result = RetrainLog(report, k, count, fit_time, rollout_time, self.rollout_nonfinite)
        if log:
            self.record(run, result)
            run.logger.dump(run.env_steps)
        return result

    def record(self, run: Run, result: RetrainLog) -> None:
        """Record the ``model/`` namespace of one round (the caller dumps)."""
        record, report = run.logger.record, result.report
        record("model/train_nll", report.train_nll)
        mse = list(report.holdout_mse)
        record("model/holdout_mse", float(np.mean(mse)))
        for i, value in enumerate(mse):
            record(f"model/holdout_mse_{i}", value)
        record("model/elite_mask", float(sum(1 << i for i in report.elites)))
        record("model/logvar_min", report.logvar_min)
        record("model/logvar_max", report.logvar_max)
        record("model/epochs", report.epochs)
        record("model/rollout_length", result.rollout_length)
        record("model/rollout_transitions", result.rollout_transitions)
        record("model/rollout_nonfinite", result.rollout_nonfinite)
        record("model/buffer_size", len(self.buffer))
        record("model/train_time_s", result.train_time_s)
        record("model/rollout_time_s", result.rollout_time_s)

    def mixed_batch(self, run: Run, real: ReplayBuffer, n_real: int) -> Batch:
        """An agent batch: ``n_real`` real rows first, then model rows up to ``sac.batch_size``."""
        idx_real, idx_model = self.mixed_indices(run, real, n_real)
        return concat_batches(real.gather(idx_real), self.buffer.gather(idx_model))

    def mixed_indices(
        self, run: Run, real: ReplayBuffer, n_real: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """The rows of :meth:`mixed_batch`: ``n_real`` of ``real``, the rest of the model buffer.

        A share of zero rows (CMPO's ξ may round to 0 or to the whole batch) draws nothing.
        """
        n = run.config.sac.batch_size
        if not 0 <= n_real <= n:
            raise ValueError(f"n_real={n_real!r}: expected 0 <= n_real <= batch size {n}")
        none = np.empty(0, dtype=np.int64)
        idx_real = real.sample_indices(n_real, run.rng) if n_real else none
        return idx_real, self.buffer.sample_indices(n - n_real, run.rng) if n_real < n else none

    def buffers(self, real: ReplayBuffer) -> dict[str, ReplayBuffer]:
        """The buffers a checkpoint holds: the real one and the model buffer."""
        return {"real": real, "model": self.buffer}

    def tensors(self) -> dict[str, Any]:
        """The checkpoint tensors of the world model (state dicts and generator states)."""
        return {
            "model": self.model.state_dict(),
            "model_optimizer": self.trainer.optimizer.state_dict(),
            "model_generator": self.trainer.generator.get_state(),
            "rollout_generator": self.rollout_generator.get_state(),
            "model_rounds": torch.tensor(self.rounds, dtype=torch.int64),
        }


def _saved_rounds(run: Run, tensors: dict[str, Any], held: int) -> list[int]:
    """The checkpoint's model-buffer rounds, or a clear error for one written without them."""
    if "model_rounds" not in tensors:
        raise RunError(
            f"the checkpoint of {str(run.folder)!r} has no model_rounds: it was written by a "
            "version whose model buffer kept transitions, not rounds (before 2026-12-15); "
            "finish the run with that version, or delete the folder to train it again"
        )
    rounds = [int(n) for n in tensors["model_rounds"].tolist()]
    if sum(rounds) != held or len(rounds) > run.config.mbpo.retain_rollouts:
        raise RunError(
            f"the checkpoint of {str(run.folder)!r} has model_rounds={rounds}, which do not "
            f"add up to the {held} transitions of its model buffer (or exceed "
            f"retain_rollouts={run.config.mbpo.retain_rollouts}): it is damaged; delete the "
            "run folder to train it again"
        )
    return rounds
