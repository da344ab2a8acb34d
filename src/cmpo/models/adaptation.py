"""AMPO's unsupervised model adaptation (Shen et al. 2020; SPEC.md section 6).

Placeholder for issue 6: only the configuration exists so far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["AdaptationConfig"]


@dataclass(frozen=True)
class AdaptationConfig:
    """Settings of AMPO's feature adaptation with a WGAN-GP critic (SPEC.md section 6)."""

    critic_hidden_sizes: tuple[int, ...] = (64, 64)
    """Widths of the hidden layers of each member's Wasserstein critic."""
    lr: float = 1e-4
    """Adam learning rate of the critics and of the trunk during adaptation."""
    gradient_penalty: float = 10.0
    """Weight of the WGAN-GP gradient penalty (norm over the feature axis)."""
    critic_steps: int = 5
    """Critic steps per feature (trunk) step."""
    feature_steps: int = 20
    """Feature (trunk) steps per adaptation phase."""
    batch_size: int = 256
    """Real and model (s, a) pairs per critic or feature step."""
    stop_after: int = 10_000
    """Env steps after which adaptation stops (the configured epoch of SPEC.md section 6)."""

    def __post_init__(self) -> None:
        """Reject values outside the accepted ranges with the field, value and range."""

        def bad(name: str, accepted: str) -> ValueError:
            return ValueError(
                f"AdaptationConfig.{name}={getattr(self, name)!r}; accepted: {accepted}"
            )

        sizes = self.critic_hidden_sizes
        if (
            not isinstance(sizes, tuple)
            or not sizes
            or not all(_is_int(h) and h > 0 for h in sizes)
        ):
            raise bad("critic_hidden_sizes", "a non-empty tuple of positive ints")
        for name in ("lr", "gradient_penalty"):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value) or value <= 0:
                raise bad(name, "a finite float > 0")
        for name in ("critic_steps", "feature_steps", "batch_size"):
            if not _is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise bad(name, "an int >= 1")
        if not _is_int(self.stop_after) or self.stop_after < 0:
            raise bad("stop_after", "an int >= 0")


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)
