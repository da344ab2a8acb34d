"""What CMPO trains besides the agent and the world model: curiosity, η and ξ.

:class:`CuriosityLearner` owns the curiosity networks and their optimiser, the curiosity ratio
η (Eqs. 21-24) and the real-data share ξ (Eq. 26), and a frozen copy of the feature network
that the world model reads (Eq. 14). It calls the pure functions of
:mod:`cmpo.curiosity.equations`; the ablation switches (Fig. 11) each change only their own
step.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from cmpo.curiosity.config import CMPOSettings, CuriosityConfig
from cmpo.curiosity.equations import (
    curiosity_loss,
    forward_error,
    intrinsic_reward,
    inverse_loss,
    novelty_distance,
    novelty_ratio,
    positive_negative_intrinsic,
    total_reward,
    update_eta,
)
from cmpo.curiosity.networks import CuriosityModule, FeatureNetwork
from cmpo.plugins import import_object
from cmpo.replay import Batch

__all__ = ["BatchStats", "CuriosityLearner", "import_learner", "learner_path"]


@dataclass(frozen=True)
class BatchStats:
    """Curiosity statistics of one agent batch (Fig. 7D's data and the sign shares)."""

    ro_real: float
    """Mean signed ``r^o`` (Eq. 20) of the real samples (NaN without real samples)."""
    ro_model: float
    """Mean ``r^o`` of the model samples (NaN without model samples)."""
    negative_share: float
    """Share of real samples whose sign is negative (NaN without real samples)."""
    intrinsic: float
    """Mean ``η·r^o`` with the current η (Eq. 25)."""
    intrinsic_fixed: float
    """Mean ``η_init·r^o``: what a fixed ratio would have given."""


class CuriosityLearner:
    """Curiosity networks, optimiser, η and ξ of one CMPO run.

    Args:
        obs_dim: Observation size.
        action_low: Lower bounds of the action box (actions are normalised to [-1, 1]).
        action_high: Upper bounds of the action box.
        config: Networks, Eq. 18's β and the optimiser.
        schedule: η and ξ settings and the ablation switches.
        seed: Seed of the initial weights.

    Example:
        >>> import numpy as np
        >>> from cmpo.curiosity.config import CMPOSettings, CuriosityConfig
        >>> learner = CuriosityLearner(8, -np.ones(6), np.ones(6),
        ...                            CuriosityConfig(feature_dim=4, hidden_size=8),
        ...                            CMPOSettings(), seed=0)
        >>> learner.eta, learner.xi
        (0.1, 0.05)
    """

    def __init__(
        self,
        obs_dim: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        config: CuriosityConfig,
        schedule: CMPOSettings,
        seed: int,
    ) -> None:
        low = torch.as_tensor(np.asarray(action_low, dtype=np.float32))
        high = torch.as_tensor(np.asarray(action_high, dtype=np.float32))
        if low.shape != high.shape or not bool(torch.isfinite(low).all() & (high > low).all()):
            raise ValueError(
                f"action box low={action_low!r}, high={action_high!r}; accepted: finite "
                "bounds of the same shape with high > low"
            )
        self.config = config
        self.schedule = schedule
        self.obs_dim = obs_dim
        self._low, self._high = low, high
        self.module = CuriosityModule(obs_dim, int(low.numel()), config, seed)
        self.optimizer = torch.optim.Adam(self.module.parameters(), lr=config.lr)
        # The world model reads phi through this frozen copy, refreshed at every retrain, so
        # that its inputs stay those it was trained on while phi itself keeps learning.
        self.snapshot: FeatureNetwork = copy.deepcopy(self.module.phi).requires_grad_(False)
        self.eta = float(schedule.eta_init)
        self.xi = float(schedule.xi_init)
        # The last update_xi's mean forward errors and Eq. 26's distance (NaN before the first).
        nan = float("nan")
        self.novelty: dict[str, float] = {"error_real": nan, "error_model": nan, "distance": nan}

    # ------------------------------------------------------------------ features
    def normalize_action(self, action: Tensor) -> Tensor:
        """Map actions from the env's box to [-1, 1] (the inverse model's target space)."""
        return 2.0 * (action - self._low) / (self._high - self._low) - 1.0

    @torch.no_grad()
    def error(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """Eq. 17's ``‖φ̂(s_{t+1}) − φ(s_{t+1})‖²`` per sample, without gradients, ``[N]``."""
        phi = self.module.phi
        predicted = self.module.forward_model(phi(obs), self.normalize_action(action))
        return forward_error(predicted, phi(next_obs))

    def refresh_snapshot(self) -> None:
        """Copy the current ``φ`` into the world model's frozen feature network."""
        self.snapshot.load_state_dict(self.module.phi.state_dict())

    @torch.no_grad()
    def model_input(self, x_raw: Tensor, features_only: bool) -> Tensor:
        """Eq. 14's world-model input from raw ``(s, a)``: ``(s, φ(s), a)`` or ``(φ(s), a)``."""
        obs, action = x_raw[:, : self.obs_dim], x_raw[:, self.obs_dim :]
        phi = self.snapshot(obs)
        parts = [phi, action] if features_only else [obs, phi, action]
        return torch.cat(parts, dim=-1)

    # ------------------------------------------------------------------ training
    def update(self, batch: Batch) -> dict[str, float]:
        """One step on Eq. 18 over a real batch, then (with expansion) one η step (Eq. 24).

        η descends Eq. 24's gradient ``mean r^o − R̄`` with the batch's forward error before
        the step, the magnitude of Eq. 17 (docs/spec-notes.md: the sign of Eq. 20 belongs to
        the reward, not to the constraint), so ``--no-posneg`` leaves η's path unchanged.
        """
        module = self.module
        phi, phi_next = module.phi(batch.obs), module.phi(batch.next_obs)
        action = self.normalize_action(batch.action)
        errors = forward_error(module.forward_model(phi, action), phi_next)
        fwd = errors.mean()
        inv = inverse_loss(action, module.inverse(phi, phi_next))
        loss = curiosity_loss(fwd, inv, self.config.beta)
        if not math.isfinite(float(loss.detach())):  # stop at the source, not at η's NaN later
            raise FloatingPointError(
                f"curiosity update: a non-finite loss (Eq. 18 {float(loss.detach())}: forward "
                f"{float(fwd.detach())}, inverse {float(inv.detach())}); check the curiosity's "
                f"learning rate (--curiosity.lr, now {self.config.lr:g})"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        mean_error = float(fwd.detach())
        s = self.schedule
        if s.expansion:
            self.eta = update_eta(self.eta, mean_error, s.eta_target, s.eta_lr, s.eta_max)
        return {"forward_loss": mean_error, "inverse_loss": float(inv.detach()), "eta": self.eta}

    def update_xi(self, real: Batch, model: Batch) -> float:
        """Recompute ξ by Eq. 26 from fresh samples of both buffers (unless the scheduler is off).

        Eq. 26 takes ``|r^o|`` of real samples, so the sign of Eq. 20 drops out: both means are
        of Eq. 17's forward error. They are kept in :attr:`novelty` (``error_real``,
        ``error_model``, ``distance``) for the log, with the scheduler off too.
        """
        env_error = self.error(real.obs, real.action, real.next_obs)
        model_error = self.error(model.obs, model.action, model.next_obs)
        self.novelty = {
            "error_real": float(env_error.mean()),
            "error_model": float(model_error.mean()),
            "distance": novelty_distance(env_error, model_error),
        }
        if self.schedule.scheduler:
            s = self.schedule
            self.xi = novelty_ratio(env_error, model_error, s.kappa, s.xi_min, s.xi_max)
        return self.xi

    def real_count(self, batch_size: int) -> int:
        """``ξ·N`` real samples of an agent batch of ``N`` (the rest come from the model)."""
        return round(self.xi * batch_size)

    @torch.no_grad()
    def shape_batch(
        self, batch: Batch, n_real: int, predicted_reward: Tensor, error: Tensor | None = None
    ) -> tuple[Batch, BatchStats]:
        """Replace an agent batch's rewards by Eq. 25's total ``r^e + η·r^o``.

        Args:
            batch: The first ``n_real`` rows real, the rest from the model buffer.
            n_real: Number of real rows.
            predicted_reward: The world model's reward for the real rows, ``[n_real]``
                (Eq. 20's ``r̂_t``).
            error: Eq. 17's forward error of every row, ``[N]``, if already known (the CMPO
                loop memoises it per transition); computed with :meth:`error` when None.
        """
        n = batch.reward.shape[0]
        if predicted_reward.shape != (n_real,):
            raise ValueError(
                f"predicted_reward has shape {tuple(predicted_reward.shape)}; expected ({n_real},)"
            )
        if not torch.isfinite(predicted_reward).all():
            # torch.sign(nan) is 0: Eq. 20 would silently give such rows no curiosity.
            raise FloatingPointError(
                "the world model's predicted rewards r̂ of the real rows are not finite (its "
                "weights may no longer be usable: check --model.lr)"
            )
        if error is None:
            error = self.error(batch.obs, batch.action, batch.next_obs)
        elif error.shape != (n,):
            raise ValueError(f"error has shape {tuple(error.shape)}; expected ({n},)")
        is_real = torch.arange(n) < n_real
        full = torch.zeros(n)
        full[:n_real] = predicted_reward
        curiosity = self.intrinsic(error, batch.reward, full, is_real)
        if not isinstance(curiosity, Tensor) or curiosity.shape != (n,):
            got = tuple(curiosity.shape) if isinstance(curiosity, Tensor) else type(curiosity)
            raise ValueError(
                f"{type(self).__name__}.intrinsic returned {got}: expected a tensor of shape "
                f"({n},), one r^o per row of the agent batch"
            )
        if not torch.isfinite(curiosity).all():
            name = f"{type(self).__name__}.intrinsic"
            if not (torch.isfinite(error).all() and torch.isfinite(batch.reward).all()):
                cause = (
                    "the forward errors or rewards it got are not finite (the curiosity "
                    "network's weights may no longer be usable: check --curiosity.lr)"
                )
            else:
                first = curiosity[~torch.isfinite(curiosity)][0].item()
                cause = f"(first: {first}) for a batch of finite forward errors and rewards"
            raise FloatingPointError(f"{name} returned a non-finite r^o: {cause}")
        reward = total_reward(batch.reward, curiosity, self.eta)
        nan = float("nan")
        real_part, model_part = curiosity[:n_real], curiosity[n_real:]
        stats = BatchStats(
            ro_real=float(real_part.mean()) if n_real else nan,
            ro_model=float(model_part.mean()) if n > n_real else nan,
            negative_share=float((real_part < 0).float().mean()) if n_real else nan,
            intrinsic=float(intrinsic_reward(curiosity, self.eta).mean()),
            intrinsic_fixed=float(intrinsic_reward(curiosity, self.schedule.eta_init).mean()),
        )
        return replace(batch, reward=reward), stats

    # --------------------------------------------------------------- intrinsic reward
    def intrinsic(
        self, error: Tensor, extrinsic: Tensor, predicted: Tensor, is_real: Tensor
    ) -> Tensor:
        """The intrinsic signal ``r^o`` of every row of an agent batch.

        Eq. 20's sign times Eq. 17's forward error (:func:`positive_negative_intrinsic`), or,
        with ``--no-posneg``, the error itself. The extension point for another intrinsic
        reward: a subclass that overrides this changes the ``r^o`` of the agent's rewards
        (Eq. 25) and of the curiosity log, and nothing else of CMPO (η's update, Eq. 24, and
        ξ, Eq. 26, keep reading Eq. 17's forward error); a run uses it when its config names
        it (``cmpo.learner = "module:Subclass"``, :func:`learner_path`).

        Args:
            error: Eq. 17's forward error of every row, ``[N]``.
            extrinsic: The rows' rewards ``r^e``, ``[N]``.
            predicted: The world model's reward ``r̂`` for the real rows (0 for model rows).
            is_real: Which rows are real, ``[N]``.
        """
        if self.schedule.posneg:
            return positive_negative_intrinsic(error, extrinsic, predicted, is_real)
        return error  # --no-posneg: every sign +1

    @property
    def needs_predicted_reward(self) -> bool:
        """Whether :meth:`intrinsic` reads ``predicted`` (Eq. 20's sign rule, or any override).

        Only CMPO's own rule with ``--no-posneg`` does without the world model's reward,
        which then is not computed (zeros).
        """
        return self.schedule.posneg or type(self).intrinsic is not CuriosityLearner.intrinsic

    # ------------------------------------------------------------------ checkpoints
    #: The name a checkpoint records of its learner. A class that sets its own keeps it
    #: wherever it is defined or imported from; one that does not records ``module.Class``.
    checkpoint_name: ClassVar[str] = "cmpo.curiosity.learner.CuriosityLearner"

    @classmethod
    def qualified_name(cls) -> str:
        """What a checkpoint records of the learner that wrote it.

        The class's own :attr:`checkpoint_name` (not an inherited one, so that a subclass is
        never taken for its parent), else ``module.Class``.
        """
        own = cls.__dict__.get("checkpoint_name")
        return own if isinstance(own, str) else f"{cls.__module__}.{cls.__qualname__}"

    def state_dict(self) -> dict[str, Any]:
        """Tensors and plain numbers only (``torch.load(weights_only=True)`` reads them)."""
        return {
            "learner": self.qualified_name(),
            "module": self.module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "snapshot": self.snapshot.state_dict(),
            "eta": self.eta,
            "xi": self.xi,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output.

        Raises:
            ValueError: If another learner class wrote it (a run trained with a subclass
                resumes only with that subclass; before, it silently went on as stock CMPO).
        """
        written = state.get("learner", CuriosityLearner.qualified_name())
        if written != self.qualified_name():
            raise ValueError(
                f"this run's curiosity was trained by {written}, not {self.qualified_name()}: "
                f"resume it with that learner (its config's cmpo.learner names the class; "
                "config.json may have been edited)"
            )
        self.module.load_state_dict(state["module"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.snapshot.load_state_dict(state["snapshot"])
        self.eta = float(state["eta"])
        self.xi = float(state["xi"])


def learner_path(cls: type[CuriosityLearner]) -> str:
    """The ``cmpo.learner`` value that names ``cls``: ``module:Class``.

    >>> learner_path(CuriosityLearner)
    'cmpo.curiosity.learner:CuriosityLearner'
    """
    return f"{cls.__module__}:{cls.__qualname__}"


def import_learner(path: str) -> type[CuriosityLearner]:
    """The learner class ``cmpo.learner`` names (``module:Class``), or a clear ValueError.

    A class defined in a script (``__main__:Class``) is found only in that script's process:
    such a run starts and resumes from the script (``cmpo.algos.cmpo.train``).

    >>> import_learner("cmpo.curiosity.learner:CuriosityLearner") is CuriosityLearner
    True
    """
    script = (
        "; a learner defined in a script is found only when that script runs the loop "
        "(cmpo.algos.cmpo.train(Run.resume(folder)) there)"
        if path.startswith("__main__:")
        else ""
    )
    where = f"cmpo.learner={path!r}"
    obj = import_object(path, where, script)
    if not (isinstance(obj, type) and issubclass(obj, CuriosityLearner)):
        raise ValueError(
            f"{where}: {obj!r} is not a subclass of cmpo.curiosity.learner.CuriosityLearner"
        )
    return obj
