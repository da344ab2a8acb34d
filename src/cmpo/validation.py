"""Type predicates shared by the config dataclasses' validation (bools are not numbers here)."""

from __future__ import annotations

import math

__all__ = ["is_finite_real", "is_int", "is_real"]


def is_int(value: object) -> bool:
    """Whether ``value`` is an ``int`` (``True``/``False`` are not)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_real(value: object) -> bool:
    """Whether ``value`` is an ``int`` or a ``float`` (``True``/``False`` are not)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def is_finite_real(value: object) -> bool:
    """Whether ``value`` is a finite ``int`` or ``float``."""
    return is_real(value) and math.isfinite(value)  # type: ignore[arg-type]
