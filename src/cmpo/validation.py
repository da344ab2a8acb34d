"""Type predicates shared by the config dataclasses' validation (bools are not numbers here)."""

from __future__ import annotations

import math

__all__ = ["SEED_LIMIT", "is_finite_real", "is_int", "is_real", "is_seed"]

#: Seeds are integers in ``[0, SEED_LIMIT)``: what every generator a run or evaluation seeds
#: accepts (numpy's and Gymnasium's).
SEED_LIMIT = 2**32


def is_int(value: object) -> bool:
    """Whether ``value`` is an ``int`` (``True``/``False`` are not)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_real(value: object) -> bool:
    """Whether ``value`` is an ``int`` or a ``float`` (``True``/``False`` are not)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def is_finite_real(value: object) -> bool:
    """Whether ``value`` is a finite ``int`` or ``float``."""
    return is_real(value) and math.isfinite(value)  # type: ignore[arg-type]


def is_seed(value: object) -> bool:
    """Whether ``value`` is a seed: an integer in ``[0, 2**32)`` (:data:`SEED_LIMIT`)."""
    return is_int(value) and 0 <= value < SEED_LIMIT  # type: ignore[operator]
