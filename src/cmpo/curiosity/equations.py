"""CMPO's curiosity equations, one named pure function each (paper Eqs. 16-26; SPEC.md §7).

Every function takes tensors (or floats) and returns new values; none holds state. The
learner (:mod:`cmpo.curiosity.learner`) and the loop (:mod:`cmpo.algos.cmpo`) call them.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "curiosity_loss",
    "eta_loss",
    "forward_error",
    "intrinsic_reward",
    "inverse_loss",
    "novelty_distance",
    "novelty_ratio",
    "positive_negative_intrinsic",
    "total_reward",
    "update_eta",
]


def inverse_loss(action: Tensor, predicted_action: Tensor) -> Tensor:
    """Eq. 16: ``L_inv = 1/B Σ_n (a_n − â_n)²``, the MSE on the normalised action.

    Averaged over the batch and the action dimensions (SPEC.md §7: "MSE on the normalised
    action"), so its scale does not depend on the number of gains.

    >>> inverse_loss(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 0.0]])).item()
    0.5
    """
    return ((action - predicted_action) ** 2).mean()


def forward_error(predicted_feature: Tensor, feature: Tensor) -> Tensor:
    """Eq. 17: ``r^o = ‖φ̂(s_{t+1}) − φ(s_{t+1})‖²`` per sample, the target detached.

    The target ``φ(s_{t+1})`` is detached (SPEC.md §7): the forward loss trains the forward
    model and, through ``φ(s_t)``, the features, but never pulls the target features towards
    the prediction (which would collapse them). Returns shape ``[N]``.

    >>> forward_error(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]])).tolist()
    [2.0]
    """
    return ((predicted_feature - feature.detach()) ** 2).sum(dim=-1)


def curiosity_loss(forward: Tensor, inverse: Tensor, beta: float) -> Tensor:
    """Eq. 18: ``L = β L_fwd + (1 − β) L_inv``, with ``L_fwd`` the batch mean of Eq. 17.

    >>> curiosity_loss(torch.tensor(2.0), torch.tensor(1.0), 0.2).item()
    1.2000000476837158
    """
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta={beta!r}; accepted: a float in [0, 1]")
    return beta * forward + (1.0 - beta) * inverse


def positive_negative_intrinsic(
    error: Tensor, reward: Tensor, predicted_reward: Tensor, is_real: Tensor
) -> Tensor:
    """Eq. 20: the signed curiosity ``r^o``.

    For real samples ``sgn(r_t − r̂_t)·‖φ̂ − φ‖²`` with ``r̂_t`` the world model's prediction
    (SPEC.md §7: the elite mean); for model samples the sign is +1. ``sgn(0) = 0``: a real
    reward exactly equal to the prediction earns no curiosity.

    Args:
        error: Eq. 17's forward error per sample, ``[N]``.
        reward: Reward of each sample, ``[N]``.
        predicted_reward: The world model's reward for the same ``(s, a)``, ``[N]`` (ignored
            where ``is_real`` is False).
        is_real: Which samples come from the real buffer, ``[N]`` bools.

    >>> positive_negative_intrinsic(torch.tensor([1.0, 1.0, 1.0]), torch.tensor([0.0, 0.0, 0.0]),
    ...     torch.tensor([1.0, -1.0, 1.0]), torch.tensor([True, True, False])).tolist()
    [-1.0, 1.0, 1.0]
    """
    sign = torch.where(is_real, torch.sign(reward - predicted_reward), torch.ones_like(error))
    return sign * error


def eta_loss(eta: Tensor, curiosity: Tensor, target: float) -> Tensor:
    """Eq. 24: ``L_η = (η − 1)·r^o − η·R̄`` with ``r^o`` the batch mean.

    Its gradient in η is ``mean r^o − R̄``: descending it lowers η while curiosity is above
    its lower bound R̄ and raises it when curiosity dies out.

    >>> eta_loss(torch.tensor(0.5), torch.tensor(0.2), 0.1).item()
    -0.15000000596046448
    """
    return (eta - 1.0) * curiosity - eta * target


def update_eta(
    eta: float, mean_curiosity: float, target: float, lr: float, eta_max: float
) -> float:
    """One gradient step on Eq. 24, clipped: ``η ← clip(η − λ_η·∂L_η/∂η, 0, η_max)``.

    SPEC.md §7; η is a dual variable, so it never goes below 0. The gradient is taken of
    :func:`eta_loss` itself (``mean r^o − R̄``), so the step cannot drift from the loss.

    >>> update_eta(0.5, 0.375, 0.125, 1.0, 1.0)
    0.25
    >>> update_eta(0.05, 0.3, 0.1, 1.0, 1.0)
    0.0
    """
    if not math.isfinite(mean_curiosity):
        raise ValueError(f"mean_curiosity={mean_curiosity!r}; accepted: a finite float")
    with torch.enable_grad():  # callers may sit in no_grad (η is not a network weight)
        eta_t = torch.tensor(eta, dtype=torch.float64, requires_grad=True)
        curiosity = torch.tensor(mean_curiosity, dtype=torch.float64)
        (grad,) = torch.autograd.grad(eta_loss(eta_t, curiosity, target), eta_t)
    value = eta - lr * float(grad)
    return float(min(max(value, 0.0), eta_max))


def intrinsic_reward(curiosity: Tensor, eta: float) -> Tensor:
    """Eq. 25's intrinsic reward ``r^i = η·r^o``.

    >>> intrinsic_reward(torch.tensor([-0.5]), 0.25).tolist()
    [-0.125]
    """
    return eta * curiosity


def total_reward(extrinsic: Tensor, curiosity: Tensor, eta: float) -> Tensor:
    """Eq. 25: ``r = r^e + r^i`` with ``r^i = η·r^o`` (:func:`intrinsic_reward`).

    >>> total_reward(torch.tensor([0.25]), torch.tensor([-0.5]), 0.25).tolist()
    [0.125]
    """
    return extrinsic + intrinsic_reward(curiosity, eta)


def novelty_distance(env_curiosity: Tensor, model_curiosity: Tensor) -> float:
    """Eq. 26's distance with SPEC.md §7's means: ``mean_env |r^o| − mean_model r^o``.

    Args:
        env_curiosity: ``r^o`` of samples of the real buffer (signed or not: the absolute
            value is taken).
        model_curiosity: ``r^o`` of samples of the model buffer.

    >>> novelty_distance(torch.tensor([-0.5, 0.25]), torch.tensor([0.125]))
    0.25
    """
    return float(env_curiosity.abs().mean() - model_curiosity.mean())


def novelty_ratio(
    env_curiosity: Tensor,
    model_curiosity: Tensor,
    kappa: float = 1.0,
    xi_min: float = 0.05,
    xi_max: float = 0.5,
) -> float:
    """Eq. 26 with SPEC.md §7's means: the real-data share ξ of every agent batch.

    ``ξ = clip(exp(−κ·(mean_env |r^o| − mean_model r^o)²), ξ_min, ξ_max)``. The printed sums
    grow with the buffer sizes, so the means over fresh samples of each buffer replace them.

    Args:
        env_curiosity: ``r^o`` of samples of the real buffer (signed or not: the absolute
            value is taken).
        model_curiosity: ``r^o`` of samples of the model buffer.
        kappa: Scale κ of the squared distance.
        xi_min: Lower clip.
        xi_max: Upper clip.

    >>> novelty_ratio(torch.tensor([-0.5, 0.5]), torch.tensor([0.5]))
    0.5
    >>> round(novelty_ratio(torch.tensor([2.0]), torch.tensor([0.0])), 4)
    0.05
    >>> round(novelty_ratio(torch.tensor([1.0]), torch.tensor([0.5]), xi_max=1.0), 4)
    0.7788
    """
    if not 0.0 <= xi_min <= xi_max <= 1.0:
        raise ValueError(f"xi_min={xi_min!r}, xi_max={xi_max!r}; accepted: 0 <= min <= max <= 1")
    distance = novelty_distance(env_curiosity, model_curiosity)
    if not math.isfinite(distance):
        raise ValueError(f"Eq. 26's distance is {distance}; accepted: finite forward errors")
    value = math.exp(-kappa * distance**2)
    return float(min(max(value, xi_min), xi_max))
