"""Seeded Bernoulli-uniform joint disturbance (SPEC §1), reproducible per env and per step.

Every step each joint is disturbed with probability ``p_d`` by ``d ~ U(−bound, bound)``. The
draw for (episode key, step, joint) comes from a counter-based generator (SplitMix64 of
``key + n·γ``): the same integer arithmetic runs on Python ints (single env) and on numpy
``uint64`` arrays (vector env), so N batched arms reproduce N single envs exactly. The key of an
episode is drawn from the env's ``np_random`` at reset.
"""

from __future__ import annotations

from typing import Any

MASK64 = (1 << 64) - 1
GOLDEN_GAMMA = 0x9E3779B97F4A7C15
MIX1, MIX2 = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB
TWO_POW_M32 = 2.0**-32


def splitmix64(x: Any) -> Any:
    """SplitMix64 finaliser of a 64-bit integer (Python int or numpy ``uint64`` array)."""
    z = x & MASK64
    z = ((z ^ (z >> 30)) * MIX1) & MASK64
    z = ((z ^ (z >> 27)) * MIX2) & MASK64
    return z ^ (z >> 31)


def disturbance_uniforms(key: Any, counter: Any) -> tuple[Any, Any]:
    """Two independent ``U[0, 1)`` numbers (32-bit) for one (key, counter) pair."""
    h = splitmix64(key + counter * GOLDEN_GAMMA)
    return (h >> 32) * TWO_POW_M32, (h & 0xFFFFFFFF) * TWO_POW_M32


def joint_disturbance(key: Any, step: Any, joint: int, prob: float, bound: float) -> Any:
    """Disturbance of one joint at one step: ``U(−bound, bound)`` with probability ``prob``.

    ``step`` and ``key`` may be Python ints or numpy ``uint64`` arrays of the same shape.
    """
    u_event, u_value = disturbance_uniforms(key, 2 * step + joint)
    return (u_event < prob) * (bound * (2.0 * u_value - 1.0))
