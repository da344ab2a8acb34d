"""The curiosity networks of CMPO (paper Section 5.3.1; SPEC.md section 7).

One shared feature network ``φ`` (L2-normalised output), an inverse model
``(φ(s_t), φ(s_{t+1})) → â_t`` (Eq. 16) and a residual forward model
``(φ(s_t), a_t) → φ̂(s_{t+1})`` with the action fed to every block (Eq. 17; Li et al. 2020).
All three live in one :class:`CuriosityModule`, so one ``state_dict`` and one optimiser hold
every parameter.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cmpo.curiosity.config import CuriosityConfig

__all__ = [
    "CuriosityModule",
    "FeatureNetwork",
    "InverseModel",
    "ResidualForwardModel",
]


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class FeatureNetwork(nn.Module):
    """``φ``: an MLP whose output is L2-normalised, so ``‖φ̂ − φ‖² ∈ [0, 4]`` (SPEC.md §7)."""

    def __init__(self, obs_dim: int, feature_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.net = _mlp([obs_dim, *([hidden] * layers), feature_dim])

    def forward(self, obs: Tensor) -> Tensor:
        """Unit-norm features ``[N, feature_dim]`` of observations ``[N, obs_dim]``."""
        return F.normalize(self.net(obs), dim=-1)


class InverseModel(nn.Module):
    """Eq. 16's inverse network: ``(φ(s_t), φ(s_{t+1})) → â_t`` in the normalised box [-1, 1]."""

    def __init__(self, feature_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = _mlp([2 * feature_dim, hidden, hidden, act_dim])

    def forward(self, phi: Tensor, phi_next: Tensor) -> Tensor:
        """Predicted normalised action ``[N, act_dim]``."""
        return torch.tanh(self.net(torch.cat([phi, phi_next], dim=-1)))


class ResidualForwardModel(nn.Module):
    """Eq. 17's forward network: residual blocks over ``φ(s_t)``, the action fed to each block.

    ``h_0 = W [φ(s_t), a_t]``, ``h_{i+1} = h_i + MLP_i([h_i, a_t])``,
    ``φ̂(s_{t+1}) = normalize(W' h)``: the prediction is unit-norm like its target (Li et al.
    2020's residual forward model).
    """

    def __init__(self, feature_dim: int, act_dim: int, hidden: int, blocks: int) -> None:
        super().__init__()
        self.inp = nn.Linear(feature_dim + act_dim, hidden)
        self.blocks = nn.ModuleList(
            [_mlp([hidden + act_dim, hidden, hidden]) for _ in range(blocks)]
        )
        self.out = nn.Linear(hidden + act_dim, feature_dim)

    def forward(self, phi: Tensor, action: Tensor) -> Tensor:
        """Predicted unit-norm next feature ``[N, feature_dim]``."""
        h = F.silu(self.inp(torch.cat([phi, action], dim=-1)))
        for block in self.blocks:
            h = h + block(torch.cat([h, action], dim=-1))
        return F.normalize(self.out(torch.cat([h, action], dim=-1)), dim=-1)


class CuriosityModule(nn.Module):
    """Feature network, inverse model and forward model as registered submodules.

    Args:
        obs_dim: Observation size.
        act_dim: Action size (actions are fed normalised to [-1, 1]).
        config: Architecture.
        seed: Seed of the initial weights (the global torch generator is left untouched).

    Example:
        >>> module = CuriosityModule(8, 6, CuriosityConfig(feature_dim=4, hidden_size=8), seed=0)
        >>> phi = module.phi(torch.zeros(3, 8))
        >>> phi.shape, torch.allclose(phi.norm(dim=-1), torch.ones(3))
        (torch.Size([3, 4]), True)
    """

    def __init__(self, obs_dim: int, act_dim: int, config: CuriosityConfig, seed: int) -> None:
        super().__init__()
        self.config = config
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            self.phi = FeatureNetwork(
                obs_dim, config.feature_dim, config.hidden_size, config.feature_layers
            )
            self.inverse = InverseModel(config.feature_dim, act_dim, config.hidden_size)
            self.forward_model = ResidualForwardModel(
                config.feature_dim, act_dim, config.hidden_size, config.forward_blocks
            )
