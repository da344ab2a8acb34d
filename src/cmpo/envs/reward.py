"""The extrinsic tracking reward (paper Eq. 27 in SPEC §3's bounded form)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

#: SPEC §3's σ and ς: the env's and the run config's defaults, and the gentle term of ``tail``.
SPEC_SIGMA, SPEC_VARSIGMA = 0.35, 2.0
#: SPEC §3's reward as ``(σ, ς, tail)``: what an evaluation's ``return`` sums by default.
SPEC_REWARD = (SPEC_SIGMA, SPEC_VARSIGMA, 0.0)


def tracking_reward(
    e1: Any,
    e2: Any,
    ed1: Any,
    ed2: Any,
    sigma: float,
    varsigma: float,
    velocity_weight: tuple[tuple[float, float], tuple[float, float]],
    tanh: Callable[[Any], Any] = math.tanh,
    absolute: Callable[[Any], Any] = abs,
    tail: float = 0.0,
) -> Any:
    """Extrinsic reward ``r^e = mean_j tanh(ς(σ − |e_j|)/2) − ėᵀAė`` (Eq. 27, SPEC §3).

    The printed ``1 − 2/exp(−ς(e − σ))`` is unbounded below and rewards large negative errors;
    SPEC §3 takes the bounded logistic form that the text describes (σ is the error at which
    the reward changes sign). Range ``(−1, tanh(ςσ/2)]`` when ``A = 0``.

    With ``tail = w > 0`` (off-SPEC, docs/spec-notes.md §70) the position term is
    ``(1 − w)·`` that of ``(σ, ς)`` ``+ w·`` that of SPEC's own ``(σ, ς) = (0.35, 2)``: a steep
    reward keeps a slope at errors where it is flat by itself (``ς = 100`` is flat beyond
    ~0.1 rad), so that recovering from a large error still pays. The lower bound, −1, is kept.

    >>> round(tracking_reward(0.0, 0.35, 0.0, 0.0, 0.35, 2.0, ((0, 0), (0, 0))), 6)
    0.168188
    >>> round(tracking_reward(0.5, 0.5, 0.0, 0.0, 0.02, 100.0, ((0, 0), (0, 0)), tail=0.1), 6)
    -0.914889
    """
    (a11, a12), (a21, a22) = velocity_weight
    position = _position_term(e1, e2, sigma, varsigma, tanh, absolute)
    if tail:
        gentle = _position_term(e1, e2, SPEC_SIGMA, SPEC_VARSIGMA, tanh, absolute)
        position = (1.0 - tail) * position + tail * gentle
    if a11 == a12 == a21 == a22 == 0.0:
        return position
    return position - (ed1 * (a11 * ed1 + a12 * ed2) + ed2 * (a21 * ed1 + a22 * ed2))


def _position_term(
    e1: Any,
    e2: Any,
    sigma: float,
    varsigma: float,
    tanh: Callable[[Any], Any],
    absolute: Callable[[Any], Any],
) -> Any:
    """Eq. 27's position term, ``mean_j tanh(ς(σ − |e_j|)/2)``."""
    return 0.5 * (
        tanh(0.5 * varsigma * (sigma - absolute(e1)))
        + tanh(0.5 * varsigma * (sigma - absolute(e2)))
    )
