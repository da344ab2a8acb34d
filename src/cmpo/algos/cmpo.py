"""Curiosity Model Policy Optimization (paper Section 5, Algorithm 1; SPEC.md section 7).

MBPO's loop (:mod:`cmpo.algos.mbpo`, the world model of :mod:`cmpo.models.world`) with
curiosity: the world model reads the curiosity's features (Eq. 14); every agent batch draws
ξ·N real and (1 − ξ)·N model samples and learns from the total reward
``r^e + η·r^o`` (Eqs. 20, 25) with the current curiosity network; at the model frequency the
curiosity network and η are trained on real batches (Eqs. 18, 24) and ξ is recomputed
(Eq. 26). Since those networks change only at the model frequency, each transition's forward
error and ``r̂`` are computed once per retrain (:class:`ShapingMemo`). The banner comments name
Algorithm 1's lines.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from cmpo.curiosity.learner import BatchStats, CuriosityLearner, import_learner, learner_path
from cmpo.engine.episodes import (
    EpisodeLog,
    checkpoint_if_due,
    collect,
    end_episode,
    evaluate_if_due,
)
from cmpo.engine.run import Run
from cmpo.models.world import WorldModel
from cmpo.replay import Batch, ReplayBuffer, concat_batches
from cmpo.replay_memo import RowMemo

#: Per-episode means of the agent batches' curiosity, as ``metrics.csv`` columns.
EPISODE_KEYS = (
    "eta",
    "xi",
    "ro_real",
    "ro_model",
    "negative_share",
    "intrinsic",
    "intrinsic_fixed",
)


def train(run: Run, learner: type[CuriosityLearner] | None = None) -> None:
    """Train CMPO for ``run.config.total_steps`` env steps (resuming where ``run`` stopped).

    The config's ``cmpo.learner`` (``module:Class``) builds the curiosity part; a subclass of
    :class:`CuriosityLearner` that overrides :meth:`~CuriosityLearner.intrinsic` is a CMPO
    variant with another intrinsic reward (config.json and its checkpoints record it, so that
    a resume needs the same class). ``learner``, if given, must be that class.

    Raises:
        ValueError: If ``cmpo.learner`` cannot be imported, or ``learner`` is another class.
    """
    cfg, c = run.config, run.config.cmpo
    assert cfg.seed is not None
    named = import_learner(c.learner)
    if learner is None:
        learner = named
    elif learner is not named:
        fix = (
            "a resumed run keeps its recorded learner: resume it with train(Run.resume(folder))"
            if run.checkpoint is not None
            else f"set cmpo.learner={learner_path(learner)!r} in its RunConfig (config.json "
            "records it, so that a resume and the experiments know the variant)"
        )
        raise ValueError(
            f"learner={learner_path(learner)} but the run's config has cmpo.learner="
            f"{c.learner!r}: {fix}"
        )
    env, eval_env = run.make_env(), run.make_env(evaluation=True)
    agent = run.make_agent(env)
    real = run.real_buffer(env)
    obs_dim = real.obs_shape[0]
    act_dim = real.action_shape[0]
    space = env.action_space
    curiosity = learner(
        obs_dim,
        np.asarray(space.low),  # type: ignore[attr-defined]
        np.asarray(space.high),  # type: ignore[attr-defined]
        cfg.curiosity,
        c,
        seed=cfg.seed + 2,
    )
    features_only = c.model_input == "features"
    in_dim = cfg.curiosity.feature_dim + act_dim + (0 if features_only else obs_dim)
    world = WorldModel(
        run, env, in_dim, input_transform=lambda x: curiosity.model_input(x, features_only)
    )
    memo = ShapingMemo(real, world.buffer)
    if run.checkpoint is not None:
        curiosity.load_state_dict(run.checkpoint.tensors["curiosity"])
        memo.load_state_dict(run.checkpoint.tensors.get("shaping_memo"))
    obs = run.reset_env(env)
    episode = EpisodeLog.resume(run)
    stats = CuriosityMeans.from_state(run.resumed_extra.get("curiosity_means"))
    with run.progress():
        while run.env_steps < cfg.total_steps:
            # -- collect environment data: a_t ~ π(a_t|s_t), Eq. 29's torques, D_env ∪= {..}
            next_obs, terminated, truncated = collect(run, env, agent, real, obs, episode)

            # -- at the world-model frequency (Algorithm 1's second block)
            if world.due(run):
                # update the ensemble by Eq. 15 on all of D_env, its input (s, φ(s)) read
                # through the features as they are now; D_model ∪= branched rollouts
                curiosity.refresh_snapshot()
                rollout = world.retrain_and_rollout(run, real, agent.act, log=False)
                world.record(run, rollout)
                # update the curiosity network by Eq. 18 and η by Eq. 24 on batches of D_env
                losses = [
                    curiosity.update(real.sample(cfg.curiosity.batch_size, run.rng))
                    for _ in range(cfg.curiosity.updates_per_retrain)
                ]
                # buffer ratio ξ by Eq. 26, from fresh samples of both buffers
                fresh_real = real.sample(c.novelty_samples, run.rng)
                fresh_model = world.buffer.sample(c.novelty_samples, run.rng)
                curiosity.update_xi(fresh_real, fresh_model)
                _, fresh_stats = shaped(
                    curiosity, world, concat_batches(fresh_real, fresh_model), c.novelty_samples
                )
                log_retrain(run, curiosity, losses, fresh_stats)
                memo.invalidate()  # φ, the forward model and the ensemble have all changed

            # -- agent training: ξ·N real and (1 − ξ)·N model samples, total reward by Eq. 25
            if run.env_steps >= cfg.train.learning_starts and len(world.buffer) > 0:
                for _ in range(cfg.mbpo.updates_per_step):
                    batch, batch_stats = curious_batch(run, curiosity, world, real, memo)
                    stats.add(batch_stats)
                    # actor (Eq. 8), critics (Eq. 9), temperature (Eq. 10), soft targets
                    episode.add_losses(agent.update(batch))

            # -- periodic "checkpoint simulation" with the deterministic policy
            evaluate_if_due(run, agent, eval_env, episode)

            # -- episode end ("until environment DONE"): log, checkpoint, reset
            tensors = lambda: {  # noqa: E731
                "agent": agent.state_dict(),
                "curiosity": curiosity.state_dict(),
                "shaping_memo": memo.state_dict(),
                **world.tensors(),
            }
            if terminated or truncated:
                extra = stats.means(curiosity)
                obs = end_episode(
                    run, env, agent, episode, terminated, tensors, world.buffers(real), extra
                )
                stats = CuriosityMeans()
            else:
                obs = next_obs
                sums = {"curiosity_means": stats.state_dict}
                checkpoint_if_due(run, env, obs, episode, tensors, world.buffers(real), sums)

    run.finish(agent, eval_env, {"eta": curiosity.eta, "xi": curiosity.xi})


def curious_batch(
    run: Run, curiosity: CuriosityLearner, world: WorldModel, real: ReplayBuffer, memo: ShapingMemo
) -> tuple[Batch, BatchStats]:
    """One agent batch: ``ξ·N`` real and ``(1 − ξ)·N`` model rows, rewards by Eq. 25.

    Before ``cmpo.real_only_until`` env steps every row is real (spec-notes §79).

    Eq. 17's forward error and Eq. 20's ``r̂_t`` depend only on the transition and on networks
    that change at the model frequency, so ``memo`` keeps them per stored transition until the
    next retrain; the total reward is formed here with the current η.
    """
    n = run.config.sac.batch_size
    real_only = run.env_steps < run.config.cmpo.real_only_until
    n_real = n if real_only else curiosity.real_count(n)
    idx_real, idx_model = world.mixed_indices(run, real, n_real)
    batch = concat_batches(real.gather(idx_real), world.buffer.gather(idx_model))
    real_rows = memo.real.get(idx_real, lambda rows: real_signals(curiosity, world, real, rows))
    model_rows = memo.model.get(
        idx_model, lambda rows: forward_errors(curiosity, world.buffer, rows)
    )
    error = torch.cat([real_rows[:, 0], model_rows[:, 0]])
    return curiosity.shape_batch(batch, n_real, real_rows[:, 1], error=error)


def shaped(
    curiosity: CuriosityLearner, world: WorldModel, batch: Batch, n_real: int
) -> tuple[Batch, BatchStats]:
    """Total rewards (Eqs. 20, 25) of a batch whose first ``n_real`` rows are real."""
    predicted = predicted_reward(curiosity, world, batch.obs[:n_real], batch.action[:n_real])
    return curiosity.shape_batch(batch, n_real, predicted)


def predicted_reward(
    curiosity: CuriosityLearner, world: WorldModel, obs: torch.Tensor, action: torch.Tensor
) -> torch.Tensor:
    """Eq. 20's ``r̂_t`` of real rows: the world model's elite-mean reward (SPEC.md §7).

    Not needed (and not computed: zeros) with ``--no-posneg`` by CMPO's own learner.
    """
    if obs.shape[0] == 0 or not curiosity.needs_predicted_reward:
        return torch.zeros(obs.shape[0])
    return world.model.predict(torch.cat([obs, action], dim=-1), "mean")[0][:, -1]


def forward_errors(
    curiosity: CuriosityLearner, buffer: ReplayBuffer, rows: np.ndarray
) -> torch.Tensor:
    """Eq. 17's forward error of the transitions at ``rows`` of ``buffer``, ``[len(rows)]``."""
    b = buffer.gather(rows)
    return curiosity.error(b.obs, b.action, b.next_obs)


def real_signals(
    curiosity: CuriosityLearner, world: WorldModel, real: ReplayBuffer, rows: np.ndarray
) -> torch.Tensor:
    """``(forward error, r̂_t)`` of real transitions at ``rows``, ``[len(rows), 2]``."""
    b = real.gather(rows)
    error = curiosity.error(b.obs, b.action, b.next_obs)
    return torch.stack([error, predicted_reward(curiosity, world, b.obs, b.action)], dim=1)


class ShapingMemo:
    """Per-transition curiosity signals of both buffers, valid until the next retrain.

    ``real`` holds ``(forward error, r̂_t)`` per real transition, ``model`` the forward error per
    model transition (:class:`cmpo.replay_memo.RowMemo`); both travel in the checkpoint, so a
    resumed run continues with exactly the entries the killed one had.
    """

    def __init__(self, real: ReplayBuffer, model: ReplayBuffer) -> None:
        self.real = RowMemo(real, width=2)
        self.model = RowMemo(model, width=1)

    def invalidate(self) -> None:
        """Mark every entry stale (after a retrain of the world model and the curiosity)."""
        self.real.invalidate()
        self.model.invalidate()

    def state_dict(self) -> dict[str, dict[str, torch.Tensor]]:
        """Both memos' entries as tensors."""
        return {"real": self.real.state_dict(), "model": self.model.state_dict()}

    def load_state_dict(self, state: dict[str, dict[str, torch.Tensor]] | None) -> None:
        """Restore :meth:`state_dict`.

        None (a checkpoint written before the memo existed) leaves both empty: every entry is
        then computed afresh.
        """
        if state is not None:
            self.real.load_state_dict(state["real"])
            self.model.load_state_dict(state["model"])


class CuriosityMeans:
    """Running means of the agent batches' :class:`BatchStats` over a training episode."""

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}

    @classmethod
    def from_state(cls, state: dict[str, Any] | None) -> CuriosityMeans:
        """New sums, or those :meth:`state_dict` saved inside an episode."""
        means = cls()
        if state is not None:
            means._sums = {k: float(v) for k, v in state["sums"].items()}
            means._counts = {k: int(v) for k, v in state["counts"].items()}
        return means

    def state_dict(self) -> dict[str, Any]:
        """The running sums and counts as plain data."""
        return {"sums": dict(self._sums), "counts": dict(self._counts)}

    def add(self, stats: BatchStats) -> None:
        """Add one batch's statistics (NaN entries are skipped)."""
        for key in EPISODE_KEYS[2:]:
            value = float(getattr(stats, key))
            if math.isfinite(value):
                self._sums[key] = self._sums.get(key, 0.0) + value
                self._counts[key] = self._counts.get(key, 0) + 1

    def means(self, curiosity: CuriosityLearner) -> dict[str, float]:
        """``curiosity_<name>`` columns: η and ξ now, and the episode's means (NaN if none)."""
        values = {"eta": curiosity.eta, "xi": curiosity.xi}
        for key in EPISODE_KEYS[2:]:
            count = self._counts.get(key, 0)
            values[key] = self._sums[key] / count if count else float("nan")
        return {f"curiosity_{key}": values[key] for key in EPISODE_KEYS}


def log_retrain(
    run: Run, curiosity: CuriosityLearner, losses: list[dict[str, float]], fresh: BatchStats
) -> None:
    """One ``curiosity.csv`` row per world-model retrain (the ``curiosity/`` namespace).

    ``fresh`` holds the curiosity of the fresh samples Eq. 26 was computed from.
    """
    record = run.logger.record
    nan = float("nan")
    record("curiosity/eta", curiosity.eta)
    record("curiosity/xi", curiosity.xi)
    for key in ("forward_loss", "inverse_loss"):
        record(f"curiosity/{key}", float(np.mean([x[key] for x in losses])) if losses else nan)
        record(f"curiosity/{key}_last", losses[-1][key] if losses else nan)
    for key in EPISODE_KEYS[2:]:
        record(f"curiosity/{key}", getattr(fresh, key))
    for key, value in curiosity.novelty.items():  # Eq. 26's two means and their distance
        record(f"curiosity/novelty_{key}", value)
    run.logger.dump(run.env_steps)
