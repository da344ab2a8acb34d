"""The three arm variants of the paper's experiments (SPEC §1; the paper's Appendix A is lost)."""

from __future__ import annotations

import dataclasses

from cmpo.envs.dynamics import ArmParams

#: The nominal arm; also the model that model-based controllers know (Eq. 2's known part).
BASIC = ArmParams(m1=2.6, m2=1.74, l1=1.0, l2=1.0, lc1=0.5, lc2=0.5, I1=0.51, I2=0.325)

VARIANTS: dict[str, ArmParams] = {
    "basic": BASIC,
    # Every mass and inertia x 1.15.
    "small-change": dataclasses.replace(
        BASIC, m1=BASIC.m1 * 1.15, m2=BASIC.m2 * 1.15, I1=BASIC.I1 * 1.15, I2=BASIC.I2 * 1.15
    ),
    # A 0.75 kg point payload at the tip: the 60 N·m saturation bites.
    "large-change": dataclasses.replace(BASIC, payload=0.75),
}


def arm_params(variant: str) -> ArmParams:
    """Physical parameters of a named variant.

    Args:
        variant: One of ``basic``, ``small-change``, ``large-change``.

    >>> arm_params("large-change").payload
    0.75
    """
    try:
        return VARIANTS[variant]
    except KeyError:
        raise ValueError(
            f"unknown variant {variant!r}: expected one of {', '.join(VARIANTS)}"
        ) from None
