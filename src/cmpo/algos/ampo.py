"""AMPO: MBPO with unsupervised model adaptation (Shen et al. 2020; SPEC.md section 6).

MBPO's loop (``algos/mbpo.py``, called, not copied) with one addition: after each model
training and rollout, and until ``ampo.stop_after`` env steps, an adaptation phase aligns the
ensemble trunk's features of
real and model-buffer ``(s, a)`` by minimising a WGAN-GP estimate of their Wasserstein-1
distance (:class:`cmpo.models.adaptation.ModelAdapter`); the next model training warm-starts
from the adapted trunk. Each phase writes one ``adapt.csv`` row (the ``adapt/`` namespace).
"""

from __future__ import annotations

from typing import Any

import torch

from cmpo.algos import mbpo
from cmpo.engine.run import Run
from cmpo.models.adaptation import AdaptReport, ModelAdapter, elite_mse
from cmpo.models.world import WorldModel, model_data
from cmpo.replay import ReplayBuffer


def train(run: Run) -> None:
    """Train AMPO for ``run.config.total_steps`` env steps: MBPO's loop with :class:`Adaptation`."""
    mbpo.train(run, attach=Adaptation)


class Adaptation:
    """AMPO's part: critics and optimisers attached to the world model's ensemble.

    After each retrain-and-rollout round, and until ``ampo.stop_after`` env steps, one
    adaptation phase (:func:`adaptation_phase`) aligns the trunk's features of real and model
    ``(s, a)``; the next retrain warm-starts from the adapted trunk.
    """

    def __init__(self, run: Run, world: WorldModel) -> None:
        cfg = run.config
        assert cfg.seed is not None
        self.world = world
        self.adapter = ModelAdapter(world.model, cfg.ampo, seed=cfg.seed + 3)
        # the adaptation minibatches' generator (WorldModel uses seed and seed + 1)
        self.generator = torch.Generator().manual_seed(cfg.seed + 2)
        if run.checkpoint is not None:
            self.adapter.load_state_dict(run.checkpoint.tensors["adapter"])
            self.generator.set_state(run.checkpoint.tensors["adapt_generator"])

    def after_rollout(self, run: Run, real: ReplayBuffer) -> None:
        """One adaptation phase while adaptation is on and model data exist."""
        if run.env_steps <= run.config.ampo.stop_after and len(self.world.buffer) > 0:
            adaptation_phase(run, self.world, self.adapter, real, self.generator)

    def tensors(self) -> dict[str, Any]:
        """The adapter's state and the minibatch generator's state."""
        return {"adapter": self.adapter.state_dict(), "adapt_generator": self.generator.get_state()}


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
    rows = real.newest(run.config.ampo.holdout_size)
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
