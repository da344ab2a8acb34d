"""Pure termination functions for rollouts over a learned model (mbrl-lib's convention)."""

from __future__ import annotations

import torch
from torch import Tensor


def arm_termination(next_obs: Tensor, velocity_limit: float = 50.0) -> Tensor:
    """Divergence of the arm (SPEC §1): a non-finite state or ``|q̇| ≥ velocity_limit``.

    ``next_obs`` is ``[N, 8]`` in the env's layout ``(q, q_d, q̇, q̇_d)``; returns ``[N]`` bools.
    The env ends an episode at ``|q̇| > velocity_limit`` of the true state but clips the
    observation to the limit, so a real divergence is observed at exactly ``|q̇| =
    velocity_limit``: ``≥`` flags it (a state that does not diverge stays strictly inside).

    >>> arm_termination(torch.tensor([[0.0] * 4 + [60.0, 0.0] + [0.0] * 2,
    ...                               [0.0] * 8, [float("nan")] * 8])).tolist()
    [True, False, True]
    """
    finite = torch.isfinite(next_obs).all(dim=-1)
    fast = next_obs[:, 4:6].abs().amax(dim=-1) >= velocity_limit
    return ~finite | fast


def no_termination(next_obs: Tensor) -> Tensor:
    """For tasks that never terminate (e.g. Pendulum-v1): only a non-finite state ends."""
    return ~torch.isfinite(next_obs).all(dim=-1)
