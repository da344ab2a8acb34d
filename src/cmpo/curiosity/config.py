"""Configuration of CMPO's curiosity: the networks and the η/ξ schedule (SPEC.md section 7).

The paper's Appendix B with its values is not available; the defaults here are our choices,
recorded with their reasons in docs/spec-notes.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from cmpo.plugins import PATH_PATTERN
from cmpo.validation import is_int, is_real

__all__ = ["DEFAULT_LEARNER", "CMPOSettings", "CuriosityConfig"]

#: CMPO's own curiosity learner (``cmpo.curiosity.learner.CuriosityLearner``).
DEFAULT_LEARNER = "cmpo.curiosity.learner:CuriosityLearner"


@dataclass(frozen=True)
class CuriosityConfig:
    """Architecture, loss weight and optimiser of the curiosity module (SPEC.md section 7)."""

    feature_dim: int = 32
    """Size of the L2-normalised feature `φ(s)`."""
    hidden_size: int = 128
    """Width of the hidden layers of the feature, inverse and forward networks."""
    feature_layers: int = 2
    """Hidden layers of the feature network."""
    forward_blocks: int = 2
    """Residual blocks of the forward model; the action enters every block."""
    beta: float = 0.2
    """Weight of the forward loss in Eq. 18, `β L_fwd + (1 − β) L_inv`, in [0, 1]."""
    lr: float = 1e-3
    """Adam learning rate of the curiosity network (the paper's λ_icm, Fig. 12C)."""
    batch_size: int = 256
    """Real transitions per curiosity (and η) update."""
    updates_per_retrain: int = 50
    """Curiosity updates (each with an η step) after every world-model retrain."""

    def __post_init__(self) -> None:
        """Reject values outside the accepted ranges with the field, value and range."""

        def bad(name: str, accepted: str) -> ValueError:
            return ValueError(
                f"CuriosityConfig.{name}={getattr(self, name)!r}; accepted: {accepted}"
            )

        for name in ("feature_dim", "hidden_size", "feature_layers", "forward_blocks"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise bad(name, "an int >= 1")
        for name in ("batch_size",):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise bad(name, "an int >= 1")
        if not is_int(self.updates_per_retrain) or self.updates_per_retrain < 0:
            raise bad("updates_per_retrain", "an int >= 0")
        if not is_real(self.beta) or not 0.0 <= self.beta <= 1.0:
            raise bad("beta", "a float in [0, 1]")
        if not is_real(self.lr) or not math.isfinite(self.lr) or self.lr <= 0:
            raise bad("lr", "a finite float > 0")


@dataclass(frozen=True)
class CMPOSettings:
    """CMPO's curiosity expansion, buffer schedule and ablations (Eqs. 20-26; SPEC.md §7)."""

    eta_init: float = 0.1
    """Initial curiosity ratio η; the fixed ratio under `--no-expansion` (Fig. 7D's "fixed")."""
    eta_lr: float = 1e-3
    """Step size λ_η of the η update (the gradient of Eq. 24), one step per curiosity batch."""
    eta_target: float = 0.1
    """Lower bound R̄ of the mean forward error in Eq. 21 (η grows while it is below R̄)."""
    eta_max: float = 1.0
    """Upper clip of η (η is never below 0)."""
    kappa: float = 1.0
    """Scale κ of the novelty distance in Eq. 26."""
    xi_min: float = 0.05
    """Lower clip ξ_min of the real-data share (Eq. 26)."""
    xi_max: float = 0.5
    """Upper clip ξ_max of the real-data share (Eq. 26)."""
    xi_init: float = 0.05
    """Real-data share before the first Eq. 26 evaluation; the fixed share under `--no-scheduler`
    (MBPO's real ratio)."""
    real_only_until: int = 0
    """Env steps before model samples enter agent batches: until then every batch is real, as
    if ξ were 1 (Eq. 26's ξ is still computed and logged). 0 (SPEC): from the first batch."""
    novelty_samples: int = 1024
    """Fresh samples drawn from each buffer for Eq. 26's means."""
    model_input: Literal["state_features", "features"] = "state_features"
    """World-model input (Eq. 14): `(s, φ(s).detach(), a)` or, as printed, `(φ(s), a)`."""
    expansion: bool = True
    """Curiosity expansion (Eqs. 21-24): adapt η; off (`--no-expansion`) keeps η at
    `--cmpo.eta-init`."""
    posneg: bool = True
    """Positive-negative intrinsic (Eq. 20); off (`--no-posneg`) makes every sign +1."""
    scheduler: bool = True
    """Adaptive buffer schedule (Eq. 26); off (`--no-scheduler`) keeps ξ = `--cmpo.xi-init`."""
    learner: str = DEFAULT_LEARNER
    """The curiosity learner, as `module:Class`: a CMPO variant is a subclass of
    CuriosityLearner (e.g. with its own `intrinsic`) in a module the run can import
    (`--cmpo.learner mypkg.curiosity:PlainCuriosity`). Recorded in config.json, so that a
    resume and the experiments know the variant."""

    def __post_init__(self) -> None:
        """Reject values outside the accepted ranges with the field, value and range."""

        def bad(name: str, accepted: str) -> ValueError:
            return ValueError(f"CMPOSettings.{name}={getattr(self, name)!r}; accepted: {accepted}")

        for name in ("eta_init", "eta_lr", "eta_target", "eta_max", "kappa"):
            value = getattr(self, name)
            if not is_real(value) or not math.isfinite(value) or value < 0:
                raise bad(name, "a finite float >= 0")
        if self.eta_init > self.eta_max:
            raise bad("eta_init", f"a float <= eta_max={self.eta_max!r}")
        for name in ("xi_min", "xi_max", "xi_init"):
            value = getattr(self, name)
            if not is_real(value) or not 0.0 <= value <= 1.0:
                raise bad(name, "a float in [0, 1]")
        if self.xi_min > self.xi_max:
            raise bad("xi_min", f"a float <= xi_max={self.xi_max!r}")
        if not is_int(self.real_only_until) or self.real_only_until < 0:
            raise bad("real_only_until", "an int >= 0")
        if not is_int(self.novelty_samples) or self.novelty_samples < 1:
            raise bad("novelty_samples", "an int >= 1")
        if self.model_input not in ("state_features", "features"):
            raise bad("model_input", "'state_features' or 'features'")
        for name in ("expansion", "posneg", "scheduler"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "a bool")
        if not isinstance(self.learner, str) or not PATH_PATTERN.fullmatch(self.learner):
            raise bad("learner", "'module:Class', e.g. 'mypkg.curiosity:PlainCuriosity'")
