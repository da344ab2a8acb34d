"""Training of the Gaussian ensemble: bootstrap, hold-out early stop, elites (SPEC.md section 6).

One ``train`` call is MBPO's model-training step: a random hold-out split scored by per-member
MSE, a bootstrap resample (with replacement) of the training rows for every member, Adam on the
summed NLL of Eq. 15 plus the log-variance bound regulariser, epochs until no member improves its
hold-out MSE by ``min_improvement`` (relative) for ``patience`` epochs, then each member's best
weights restored and the elites ranked. Later calls warm-start from the current weights and keep
Adam's state (SPEC.md: retrain every 250 env steps, warm started).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from cmpo.models.ensemble import GaussianEnsemble, gaussian_nll

__all__ = ["ModelTrainer", "ModelTrainingError", "TrainReport", "TrainerConfig"]


class ModelTrainingError(FloatingPointError, ValueError):
    """The ensemble's training diverged: a non-finite loss or NaN predictions.

    A :class:`FloatingPointError` like SAC's non-finite loss, and a :class:`ValueError` so that
    the command line reports it as ``cmpo: error: ...`` (the settings are what to change).
    """


@dataclass(frozen=True)
class TrainerConfig:
    """Settings of one model-training call (SPEC.md section 6; MBPO's defaults)."""

    holdout_ratio: float = 0.2
    """Share of the rows held out to score members and stop early, in [0, 1). With no hold-out
    rows (small data or 0), members are scored on the training rows instead."""
    max_holdout: int = 5000
    """Upper limit on the hold-out rows (MBPO's 5000), so scoring stays cheap on large buffers."""
    batch_size: int = 256
    """Rows per member per gradient step."""
    max_epochs: int | None = None
    """Upper limit on epochs per call; None stops only by `--model-trainer.patience`."""
    patience: int = 5
    """Consecutive epochs without a member's improvement after which training stops."""
    min_improvement: float = 0.01
    """Relative drop of a member's hold-out MSE that counts as an improvement (1 %), in [0, 1)."""
    bootstrap: bool = True
    """Whether each member trains on its own resample with replacement of the training rows
    (otherwise all members see the same rows in the same order)."""

    def __post_init__(self) -> None:
        """Reject values outside the accepted ranges with the field, value and range."""

        def bad(name: str, accepted: str) -> ValueError:
            return ValueError(f"TrainerConfig.{name}={getattr(self, name)!r}; accepted: {accepted}")

        def is_int(value: object) -> bool:
            return isinstance(value, int) and not isinstance(value, bool)

        def is_real(value: object) -> bool:
            return isinstance(value, int | float) and not isinstance(value, bool)

        if not is_real(self.holdout_ratio) or not 0.0 <= self.holdout_ratio < 1.0:
            raise bad("holdout_ratio", "a float in [0, 1)")
        if not is_int(self.max_holdout) or self.max_holdout < 0:
            raise bad("max_holdout", "an int >= 0")
        if not is_int(self.batch_size) or self.batch_size < 1:
            raise bad("batch_size", "an int >= 1")
        if self.max_epochs is not None and (not is_int(self.max_epochs) or self.max_epochs < 1):
            raise bad("max_epochs", "None or an int >= 1")
        if not is_int(self.patience) or self.patience < 1:
            raise bad("patience", "an int >= 1")
        if not is_real(self.min_improvement) or not 0.0 <= self.min_improvement < 1.0:
            raise bad("min_improvement", "a float in [0, 1)")
        if not isinstance(self.bootstrap, bool):
            raise bad("bootstrap", "a bool")


@dataclass
class TrainReport:
    """What one ``ModelTrainer.train`` call did (for the ``model/`` log namespace)."""

    train_nll: float
    """Mean over the last epoch's gradient steps of the loss of Eq. 15 (summed over members,
    without the regularisers)."""
    holdout_mse: list[float]
    """Per-member hold-out MSE of the restored (best) weights, evaluated after restoring."""
    elites: list[int]
    """The elite members, lowest hold-out MSE first."""
    epochs: int
    """Epochs run in this call."""
    logvar_min: float
    """Smallest predicted log-variance on the hold-out rows (all members, restored weights)."""
    logvar_max: float
    """Largest predicted log-variance on the hold-out rows (all members, restored weights)."""
    wall_time_s: float
    """Wall-clock duration of the call in seconds."""
    holdout_mse_history: list[list[float]]
    """Per-member hold-out MSE before training (row 0) and after each epoch."""


class ModelTrainer:
    """Owns the optimiser and the random streams that train one ``GaussianEnsemble``.

    Adam runs on all trainable parameters; ``model.config.weight_decay`` is applied (coupled,
    i.e. as ``wd/2 * ||W||^2`` in the loss) to the weight matrices only. Adam's update is
    element-wise, so each member's slice of the batched parameters is trained exactly as if it
    were a separate network.

    Args:
        model: The ensemble to train (its parameters are updated in place).
        config: Training settings.
        seed: Seed of the hold-out splits, bootstrap resamples and shuffles.
    """

    def __init__(
        self, model: GaussianEnsemble, config: TrainerConfig | None = None, seed: int = 0
    ) -> None:
        self.model = model
        self.config = config if config is not None else TrainerConfig()
        self.generator = torch.Generator().manual_seed(seed)
        weights = {id(p) for p in model.weight_parameters()}
        decayed = [p for p in model.parameters() if p.requires_grad and id(p) in weights]
        others = [p for p in model.parameters() if p.requires_grad and id(p) not in weights]
        self.optimizer = torch.optim.Adam(
            [
                {"params": decayed, "weight_decay": model.config.weight_decay},
                {"params": others, "weight_decay": 0.0},
            ],
            lr=model.config.lr,
        )

    def _holdout_scores(self, x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
        # Per-member MSE of the means (what MBPO ranks by) and the predicted log-variances.
        with torch.no_grad():
            mean, logvar = self.model(x)
            return (mean - y).square().mean(dim=(1, 2)), logvar

    def train(self, inputs: np.ndarray, targets: np.ndarray) -> TrainReport:
        """Fit the ensemble to ``(inputs, targets)`` rows, warm-starting from the current weights.

        Args:
            inputs: Raw inputs ``[N, raw_dim]``; ``input_transform``, if set, receives them as a
                tensor of this array's dtype.
            targets: Targets ``[N, out_dim]`` (for the world model, ``(delta s, r)``).

        Returns:
            The report of this call.

        Raises:
            ValueError: On mismatched shapes, fewer than 2 rows or non-finite values.
            ModelTrainingError: If an epoch's training loss is not finite or a member's hold-out
                MSE is NaN (the weights diverged, e.g. from too large a learning rate).
        """
        start = time.perf_counter()
        cfg, model = self.config, self.model
        x_all = np.asarray(inputs)
        y_all = np.asarray(targets, dtype=np.float32)
        n = x_all.shape[0] if x_all.ndim == 2 else -1
        if n < 2 or y_all.shape != (n, model.out_dim):
            raise ValueError(
                f"train expects inputs [N >= 2, raw] and targets [N, {model.out_dim}], "
                f"got {x_all.shape} and {y_all.shape}"
            )
        if not (np.all(np.isfinite(x_all)) and np.all(np.isfinite(y_all))):
            raise ValueError("train got non-finite inputs or targets")

        # Split: a fresh random hold-out each call (MBPO), capped at max_holdout rows.
        perm = torch.randperm(n, generator=self.generator)
        n_hold = min(int(n * cfg.holdout_ratio), cfg.max_holdout, n - 1)
        hold_idx, train_idx = perm[:n_hold], perm[n_hold:]
        n_train = int(train_idx.shape[0])

        # The transform (CMPO's phi) is not trained by the model loss: SPEC.md section 7 feeds
        # phi(s).detach(). The normaliser is refitted on the training rows every call, since
        # both the data and the transform change between calls.
        with torch.no_grad():
            x_raw = torch.from_numpy(x_all)
            x_in = x_raw if model.input_transform is None else model.input_transform(x_raw)
            model.normalizer.fit(x_in[train_idx].detach().to(torch.float64).cpu().numpy())
            x = model.normalizer.normalize(x_in)
        y = torch.from_numpy(y_all)
        x_train, y_train = x[train_idx], y[train_idx]
        # Without hold-out rows, members are scored on what they train on (mbrl-lib's fallback).
        x_hold, y_hold = (x[hold_idx], y[hold_idx]) if n_hold > 0 else (x_train, y_train)

        size = model.ensemble_size
        if cfg.bootstrap:
            # Row b: member b's resample with replacement, drawn once per call (MBPO).
            rows = torch.randint(n_train, (size, n_train), generator=self.generator)
        else:
            rows = torch.arange(n_train).expand(size, n_train)

        params = model.member_parameters()
        best_params = [p.detach().clone() for p in params]
        best_mse, _ = self._holdout_scores(x_hold, y_hold)
        best_mse = best_mse.clone()
        history = [best_mse.tolist()]
        bound_weight = model.config.logvar_bound_weight if model.config.learn_logvar_bounds else 0.0

        epochs, stale, train_nll = 0, 0, math.nan
        while cfg.max_epochs is None or epochs < cfg.max_epochs:
            if cfg.bootstrap:
                # Each member visits its own resample in its own order.
                order = torch.argsort(torch.rand(size, n_train, generator=self.generator), dim=1)
                epoch_rows = torch.gather(rows, 1, order)
            else:
                # One order for all members: identical members stay identical.
                epoch_rows = rows[:, torch.randperm(n_train, generator=self.generator)]
            losses = []
            for s in range(0, n_train, cfg.batch_size):
                batch = epoch_rows[:, s : s + cfg.batch_size]
                mean, logvar = model(x_train[batch])
                nll = gaussian_nll(mean, logvar, y_train[batch])
                loss = nll
                if bound_weight > 0.0:
                    # PETS/MBPO: keeps the learned bounds from drifting apart.
                    loss = loss + bound_weight * (model.max_logvar.sum() - model.min_logvar.sum())
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                losses.append(nll.detach())
            train_nll = float(torch.stack(losses).mean())
            epochs += 1

            mse, _ = self._holdout_scores(x_hold, y_hold)
            # Stop at the source: NaN scores never count as improvements, so the restore below
            # would hide the divergence behind the pre-training weights and a NaN train_nll.
            if not math.isfinite(train_nll) or bool(mse.isnan().any()):
                raise ModelTrainingError(
                    f"world-model training diverged at epoch {epochs} of this call: training "
                    f"loss (Eq. 15 NLL) {train_nll}, hold-out MSE per member {mse.tolist()}; "
                    f"check the model's learning rate (--model.lr, now {model.config.lr:g}) "
                    "and weight decay (--model.weight-decay)"
                )
            history.append(mse.tolist())
            # (best - mse) / best >= min_improvement, written without dividing by a zero best.
            improved = mse <= best_mse * (1.0 - cfg.min_improvement)
            if cfg.min_improvement == 0.0:
                improved &= mse < best_mse
            if bool(improved.any()):
                best_mse = torch.where(improved, mse, best_mse)
                members = improved.nonzero().flatten()
                with torch.no_grad():
                    for best, p in zip(best_params, params, strict=True):
                        best[members] = p.detach()[members]
                stale = 0
            else:
                stale += 1
                if stale >= cfg.patience:
                    break

        # Restore every member's best slice (the pre-training weights if it never improved).
        with torch.no_grad():
            for best, p in zip(best_params, params, strict=True):
                p.copy_(best)
        mse, logvar = self._holdout_scores(x_hold, y_hold)
        ranking = torch.argsort(mse, stable=True)
        model.elites = ranking[: model.num_elites].tolist()
        return TrainReport(
            train_nll=train_nll,
            holdout_mse=mse.tolist(),
            elites=model.elites,
            epochs=epochs,
            logvar_min=float(logvar.min()),
            logvar_max=float(logvar.max()),
            wall_time_s=time.perf_counter() - start,
            holdout_mse_history=history,
        )
