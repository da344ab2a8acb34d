"""Soft Actor-Critic (Haarnoja et al., 2019; paper Section 4.2, Eqs. 7-10).

The losses are pure functions of tensors, named after their equations; the ``SAC`` learner only
owns the networks, the optimisers and the target update (the jaxrl layout of STYLE.md). It works
with any Gymnasium ``Box`` observation and (finite) ``Box`` action space.

Conventions:
    * Actions are squashed to ``(-1, 1)`` by ``tanh`` and rescaled affinely to the action box for
      the environment. The critics see and the log-probabilities refer to the ``(-1, 1)`` action,
      so the default target entropy ``-dim(A)`` means the same for every box; ``update`` maps the
      stored environment actions back to ``(-1, 1)``.
    * All three losses are evaluated at the same (pre-update) parameters and minimised by one
      backward pass: the critic loss depends only on the critics, the actor loss only on the
      actor (critic weights detached), the temperature loss only on ``log alpha``
      (log-probabilities detached), so their gradients never mix. Stable-Baselines3 and CleanRL
      instead score the actor with the critic just updated; the difference is a one-step lag
      that leaves the fixed point unchanged, and one backward pass is cheaper. Then the target
      critics are moved by Polyak averaging.
    * The target bootstraps through ``1 - terminated`` only: a time-limit truncation is not a
      terminal state (STYLE.md, convention 5).
"""

from __future__ import annotations

import copy
import itertools
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, cast

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cmpo.agents.fused_adam import FusedAdam
from cmpo.validation import is_real

__all__ = [
    "SAC",
    "SACConfig",
    "SquashedGaussianActor",
    "TwinCritic",
    "actor_loss",
    "critic_loss",
    "policy_state",
    "polyak_update",
    "squashed_gaussian_log_prob",
    "temperature_loss",
]

_LOG_2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_STATE_VERSION = 1


@dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters of Soft Actor-Critic (defaults: SPEC.md section 6 and Haarnoja et al.)."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Widths of the hidden ReLU layers of the actor and of each critic."""
    lr_actor: float = 3e-4
    """Adam learning rate of the actor (Eq. 8)."""
    lr_critic: float = 3e-4
    """Adam learning rate of the twin critics (Eq. 9)."""
    lr_alpha: float = 3e-4
    """Adam learning rate of the log-temperature (Eq. 10)."""
    gamma: float = 0.99
    """Discount factor in the soft Bellman target (Eq. 9), in [0, 1]."""
    tau: float = 0.005
    """Polyak coefficient of the target critics, in (0, 1]; 1 copies the online weights."""
    batch_size: int = 256
    """Transitions per gradient step; read by the training loop that draws the batches."""
    init_alpha: float = 1.0
    """Initial temperature alpha (> 0); the fixed value under `--sac.no-learn-alpha`."""
    target_entropy: float | None = None
    """Entropy lower bound H-bar of Eq. 10; None means -dim(A)."""
    learn_alpha: bool = True
    """Whether alpha is learned by Eq. 10 (otherwise it stays `--sac.init-alpha`)."""
    log_std_min: float = -20.0
    """Lower clamp of the actor's log standard deviation (the SAC reference value)."""
    log_std_max: float = 2.0
    """Upper clamp of the actor's log standard deviation; std <= e^2 keeps tanh informative."""
    actor_critics: Literal["min", "mean"] = "min"
    """How the actor's loss combines the twin critics: their minimum (Eq. 8, SAC) or their mean
    (REDQ's policy update; off-paper, docs/spec-notes.md §73)."""
    init_action: tuple[float, ...] | None = None
    """Where the untrained actor starts, in env action units, one float per action component
    (the arm's 6: Kp1 Kp2 Ki1 Ki2 Kd1 Kd2 in [-1, 1]; None: the random init). The mean head's
    weights are zeroed and its bias set so that the deterministic policy outputs this action
    in every state; each component must lie strictly inside the action box."""
    lr_schedule: Literal["constant", "linear"] = "constant"
    """How the three learning rates move over a run: constant (SPEC §6), or falling linearly
    from their values to 0 at the run's last env step (Stable-Baselines3's linear schedule;
    off-paper, docs/spec-notes.md §76). The training loop applies it through
    `set_lr_fraction`."""
    policy_reg: float = 0.0
    """Weight of `mean(μ² + (log σ)²)` of the actor's pre-squash Gaussian added to Eq. 8 (the
    1e-3 policy regulariser of softlearning and rlkit): keeps the tanh from drifting into
    saturation, where its gradient vanishes, when Q is nearly flat in the action. 0 is off."""

    def __post_init__(self) -> None:
        """Reject values outside the accepted ranges with the field, value and range."""

        def bad(name: str, accepted: str) -> ValueError:
            return ValueError(f"SACConfig.{name}={getattr(self, name)!r}; accepted: {accepted}")

        sizes = self.hidden_sizes
        if (
            not isinstance(sizes, tuple)
            or len(sizes) == 0
            or not all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in sizes)
        ):
            raise bad("hidden_sizes", "a non-empty tuple of positive ints")
        for name in ("lr_actor", "lr_critic", "lr_alpha", "init_alpha"):
            value = getattr(self, name)
            if not is_real(value) or not (math.isfinite(value) and value > 0):
                raise bad(name, "a finite float > 0")
        if not is_real(self.gamma) or not 0.0 <= self.gamma <= 1.0:
            raise bad("gamma", "a float in [0, 1]")
        if not is_real(self.tau) or not 0.0 < self.tau <= 1.0:
            raise bad("tau", "a float in (0, 1]")
        if (
            isinstance(self.batch_size, bool)
            or not isinstance(self.batch_size, int)
            or self.batch_size < 1
        ):
            raise bad("batch_size", "an int >= 1")
        if self.target_entropy is not None and (
            not is_real(self.target_entropy) or not math.isfinite(self.target_entropy)
        ):
            raise bad("target_entropy", "None (meaning -dim(A)) or a finite float")
        if not isinstance(self.learn_alpha, bool):
            raise bad("learn_alpha", "a bool")
        for name in ("log_std_min", "log_std_max"):
            if not is_real(getattr(self, name)) or not math.isfinite(getattr(self, name)):
                raise bad(name, "a finite float")
        if self.log_std_min >= self.log_std_max:
            raise bad("log_std_min", f"a float < log_std_max={self.log_std_max!r}")
        if self.actor_critics not in ("min", "mean"):
            raise bad("actor_critics", "'min' or 'mean'")
        if self.lr_schedule not in ("constant", "linear"):
            raise bad("lr_schedule", "'constant' or 'linear'")
        if self.init_action is not None and (
            not isinstance(self.init_action, tuple)
            or len(self.init_action) == 0
            or not all(is_real(a) and math.isfinite(a) for a in self.init_action)
        ):
            raise bad("init_action", "None or a non-empty tuple of finite floats")
        if (
            not is_real(self.policy_reg)
            or not math.isfinite(self.policy_reg)
            or self.policy_reg < 0
        ):
            raise bad("policy_reg", "a finite float >= 0")


# ----------------------------------------------------------------------------------------------
# Pure functions: the squashed Gaussian and the losses of Eqs. 8-10
# ----------------------------------------------------------------------------------------------


def squashed_gaussian_log_prob(
    pre_tanh: Tensor, mean: Tensor, log_std: Tensor, noise: Tensor | None = None
) -> Tensor:
    """Log-density of ``a = tanh(u)``, ``u ~ N(mean, exp(log_std)^2)``, summed over the last axis.

    By the change of variables, ``log pi(a) = log N(u) - sum_i log(1 - tanh(u_i)^2)``, and
    ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` is the form that stays finite where
    ``tanh(u)`` rounds to +-1 (Haarnoja et al., 2018, Appendix C). Written out,
    ``log pi = -sum_i [z_i^2 / 2 + log_std_i - 2 (u_i + softplus(-2 u_i))]
    - d (log(2 pi) / 2 + 2 log 2)`` with ``z = (u - mean) / std``.

    Args:
        pre_tanh: The Gaussian sample ``u``, shape ``[..., d]``.
        mean: Gaussian mean, broadcastable to ``pre_tanh``.
        log_std: Gaussian log standard deviation, broadcastable to ``pre_tanh``.
        noise: The standard normal draw with ``u = mean + std * noise``, if known; it equals
            ``z`` and saves recomputing it (the gradients are the same: ``z`` does not depend on
            ``mean`` or ``std`` along a reparameterised sample).

    Returns:
        ``log pi(tanh(u))`` with the last axis summed, shape ``[...]``.

    Example:
        >>> u = torch.zeros(1, 1)
        >>> round(squashed_gaussian_log_prob(u, u, u).item(), 4)  # N(0; 0, 1) at tanh'(0) = 1
        -0.9189
    """
    z = (pre_tanh - mean) * torch.exp(-log_std) if noise is None else noise
    # u + softplus(-2u) = log 2 - log(1 - tanh(u)^2) / 2; the constant log 2 is moved out.
    half_log_det = pre_tanh + F.softplus(-2.0 * pre_tanh)
    per_dim = torch.addcmul(log_std, z, z, value=0.5).sub_(half_log_det, alpha=2.0)
    dim = pre_tanh.shape[-1]
    return per_dim.sum(dim=-1).neg_().sub_(dim * (_HALF_LOG_2PI + 2.0 * _LOG_2))


def critic_loss(
    q: Tensor,
    reward: Tensor,
    terminated: Tensor,
    next_q_target: Tensor,
    next_log_prob: Tensor,
    alpha: Tensor | float,
    gamma: float,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Soft Bellman residual of the twin critics (Eq. 9).

    ``y = r + gamma (1 - terminated) (min_i Qbar_i(s', a') - alpha log pi(a'|s'))`` with
    ``a' ~ pi(.|s')``, and ``L = sum_i mean(1/2 (Q_i(s, a) - y)^2)``. The soft value of ``s'`` is
    estimated with the target critics (Eq. 9's ``V_Qbar``), their minimum countering
    over-estimation (Fujimoto et al., 2018). Only ``terminated`` stops the bootstrap: a
    time-limit truncation is bootstrapped through.

    Args:
        q: Online critics at the batch actions, shape ``[n_critics, B]``.
        reward: Rewards, shape ``[B]``.
        terminated: 1.0 where ``s'`` is terminal, else 0.0, shape ``[B]``.
        next_q_target: Target critics at ``(s', a')``, shape ``[n_critics, B]``.
        next_log_prob: ``log pi(a'|s')``, shape ``[B]``.
        alpha: Temperature.
        gamma: Discount factor.

    Returns:
        The scalar loss and an info dict with ``q_mean`` and ``target_mean`` (detached).

    Example:
        >>> q = torch.tensor([[1.0], [2.0]])
        >>> one, zero = torch.ones(1), torch.zeros(1)
        >>> loss, _ = critic_loss(q, one, one, q, zero, 0.0, 0.99)  # terminal: y = r = 1
        >>> loss.item()  # (0 + 1^2) / 2
        0.5
    """
    with torch.no_grad():
        soft_value = next_q_target.amin(dim=0) - alpha * next_log_prob
        target = torch.addcmul(reward, (1.0 - terminated) * gamma, soft_value)
    # sum_i mean_b (q_ib - y_b)^2 / 2 = (n / 2) * mean_ib (q_ib - y_b)^2: one fused op.
    loss = F.mse_loss(q, target.expand_as(q)) * (0.5 * q.shape[0])
    return loss, {"q_mean": q.detach().mean(), "target_mean": target.mean()}


def actor_loss(
    q_pi: Tensor, log_prob: Tensor, alpha: Tensor | float, critics: str = "min"
) -> tuple[Tensor, dict[str, Tensor]]:
    """Policy loss of Eq. 8: ``mean(alpha log pi(a|s) - min_i Q_i(s, a))``, ``a ~ pi(.|s)``.

    The gradient flows through the reparameterised action into ``q_pi`` and ``log_prob``; the
    critic weights and alpha should be detached by the caller. The minimum over the twin critics
    is the usual choice (Haarnoja et al., 2019); ``critics="mean"`` averages them instead, as
    REDQ's policy update does (Chen et al., 2021), which is less pessimistic about actions the
    data holds few of. The critics' own targets (Eq. 9) keep the minimum either way.

    Args:
        q_pi: Critics at the policy's actions, shape ``[n_critics, B]``.
        log_prob: ``log pi(a|s)`` of those actions, shape ``[B]``.
        alpha: Temperature (a constant for this loss).
        critics: ``"min"`` (Eq. 8) or ``"mean"`` over the critics.

    Returns:
        The scalar loss and an info dict with ``entropy`` (``-mean log pi``, detached).

    Example:
        >>> loss, info = actor_loss(torch.tensor([[3.0], [1.0]]), torch.tensor([-2.0]), 0.5)
        >>> loss.item(), info["entropy"].item()  # 0.5 * -2 - min(3, 1)
        (-2.0, 2.0)
        >>> actor_loss(torch.tensor([[3.0], [1.0]]), torch.tensor([-2.0]), 0.5, "mean")[0].item()
        -3.0
    """
    if critics == "min":
        q = q_pi.amin(dim=0)
    elif critics == "mean":
        q = q_pi.mean(dim=0)
    else:
        raise ValueError(f"critics={critics!r}: expected 'min' or 'mean'")
    loss = (alpha * log_prob - q).mean()
    return loss, {"entropy": -log_prob.detach().mean()}


def policy_regularizer(mean: Tensor, log_std: Tensor, weight: float) -> Tensor:
    """``weight · mean(μ² + (log σ)²)`` over batch and action dimensions (softlearning, rlkit).

    Not part of Eq. 8; added to it when ``SACConfig.policy_reg > 0``.

    >>> policy_regularizer(torch.tensor([[1.0, 3.0]]), torch.tensor([[0.0, 2.0]]), 0.5).item()
    3.5
    """
    return weight * (mean.pow(2).mean() + log_std.pow(2).mean())


def temperature_loss(
    log_alpha: Tensor, log_prob: Tensor, target_entropy: float
) -> tuple[Tensor, dict[str, Tensor]]:
    """Temperature loss of Eq. 10: ``mean(-alpha log pi(a|s) - alpha H_bar)``, alpha = e^log_alpha.

    Minimising it raises alpha while the policy's entropy ``-E[log pi]`` is below ``H_bar`` and
    lowers it while above. ``log_prob`` is detached here, so only ``log_alpha`` is trained, and
    the log-parameterisation keeps alpha positive.

    Args:
        log_alpha: Scalar log-temperature (a leaf that requires grad when alpha is learned).
        log_prob: ``log pi(a|s)`` of fresh policy actions, shape ``[B]``.
        target_entropy: The entropy lower bound ``H_bar``.

    Returns:
        The scalar loss and an info dict with ``alpha`` (detached).

    Example:
        >>> loss, _ = temperature_loss(torch.zeros(()), torch.tensor([0.5, 1.5]), -2.0)
        >>> loss.item()  # -alpha * (mean log pi + H_bar) = -1 * (1 - 2)
        1.0
    """
    alpha = log_alpha.exp()
    # mean_b(-alpha (log pi_b + H)) = -alpha (mean_b log pi_b + H): alpha is shared by the batch.
    loss = -alpha * (log_prob.detach().mean() + target_entropy)
    return loss, {"alpha": alpha.detach()}


@torch.no_grad()
def polyak_update(online: Sequence[Tensor], target: Sequence[Tensor], tau: float) -> None:
    """Soft target update ``target <- tau * online + (1 - tau) * target``, in place (SPEC §6).

    Args:
        online: Online parameters.
        target: Target parameters, same shapes, updated in place.
        tau: Interpolation coefficient in ``[0, 1]``.

    Raises:
        ValueError: If the two sequences differ in length.
    """
    if len(online) != len(target):
        raise ValueError(f"{len(online)} online tensors vs {len(target)} target tensors")
    # One fused multi-tensor lerp instead of a Python loop of mul_/add_ pairs.
    torch._foreach_lerp_(list(target), list(online), tau)


# ----------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------


def _uniform_(tensor: Tensor, fan_in: int, generator: torch.Generator) -> Tensor:
    # The default init of nn.Linear, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), drawn from our own
    # generator so that a seed fixes the weights without touching torch's global RNG.
    bound = 1.0 / math.sqrt(fan_in)
    with torch.no_grad():
        return tensor.uniform_(-bound, bound, generator=generator)


class TwinCritic(nn.Module):
    """``n`` Q-networks evaluated together: every layer is one batched matmul over members.

    Layer ``l`` holds weights of shape ``[n, in, out]`` and biases ``[n, 1, out]``; the forward
    pass is one ``baddbmm`` per layer instead of a loop over ``n`` separate MLPs (the mbrl-lib
    ensemble layout).

    Args:
        obs_dim: Flattened observation size.
        action_dim: Flattened action size.
        hidden_sizes: Widths of the hidden ReLU layers.
        n_critics: Number of members (2 for SAC's clipped double Q).
        generator: Source of the initial weights.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int],
        n_critics: int = 2,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        sizes = [obs_dim + action_dim, *hidden_sizes, 1]
        self.n_critics = n_critics
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            w = _uniform_(torch.empty(n_critics, fan_in, fan_out), fan_in, gen)
            b = _uniform_(torch.empty(n_critics, 1, fan_out), fan_in, gen)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, obs: Tensor, action: Tensor, detach_params: bool = False) -> Tensor:
        """Evaluate every member on the same ``(obs, action)`` batch.

        Args:
            obs: Observations, shape ``[B, obs_dim]``.
            action: Actions in ``(-1, 1)``, shape ``[B, action_dim]``.
            detach_params: Use detached weights, so that gradients reach ``action`` but not the
                critic (the actor's loss, Eq. 8, must not train the critic).

        Returns:
            Q-values, shape ``[n_critics, B]``.
        """
        x = torch.cat([obs, action], dim=-1)
        h = x.unsqueeze(0).expand(self.n_critics, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if detach_params:
                w, b = w.detach(), b.detach()
            # bmm then an in-place broadcast add: baddbmm would first copy the stride-0 bias
            # into the output, a slow strided copy (~25% of the critic's forward on CPU).
            h = torch.bmm(h, w).add_(b)
            if i < last:
                # In place: the fresh matmul output is not needed by its own backward, and one
                # fewer [n, B, width] buffer saves memory traffic (measured ~5% of an update).
                h = torch.relu_(h)
        return h.squeeze(-1)


class SquashedGaussianActor(nn.Module):
    """Gaussian policy with state-dependent mean and log-std, squashed by ``tanh``.

    ``log_std`` is clamped to ``[log_std_min, log_std_max]`` (SAC reference values −20 and 2):
    the lower bound keeps the density finite, the upper one keeps ``tanh`` from saturating.

    Args:
        obs_dim: Flattened observation size.
        action_dim: Flattened action size.
        hidden_sizes: Widths of the hidden ReLU layers.
        log_std_min: Lower clamp of the log standard deviation.
        log_std_max: Upper clamp of the log standard deviation.
        generator: Source of the initial weights.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int],
        log_std_min: float = -20.0,
        log_std_max: float = 2.0,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        sizes = [obs_dim, *hidden_sizes]
        self.trunk = nn.ModuleList(nn.Linear(i, o) for i, o in itertools.pairwise(sizes))
        # One head for mean and log-std: a single matmul, split afterwards.
        self.head = nn.Linear(sizes[-1], 2 * action_dim)
        for layer in (*self.trunk, self.head):
            _uniform_(layer.weight, layer.in_features, gen)
            _uniform_(layer.bias, layer.in_features, gen)
        self.action_dim = action_dim
        self.log_std_min = float(log_std_min)
        self.log_std_max = float(log_std_max)

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Compute the pre-squash Gaussian's parameters.

        Args:
            obs: Observations, shape ``[B, obs_dim]``.

        Returns:
            ``(mean, log_std)``, each of shape ``[B, action_dim]``.
        """
        h = obs
        for module in self.trunk:
            layer = cast(nn.Linear, module)
            # mm then an in-place bias add, not F.linear: addmm first copies the stride-0 bias
            # into its output, a slow strided copy (as in TwinCritic); the result is the same
            # bit for bit. relu_ is safe in place: mm's backward reads its inputs, not its output.
            h = torch.relu_(torch.mm(h, layer.weight.t()).add_(layer.bias))
        # The head's output is [B, 2·dim(A)]: its bias copy is negligible, F.linear stays.
        mean, log_std = F.linear(h, self.head.weight, self.head.bias).split(self.action_dim, -1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def start_at(self, squashed: Tensor) -> None:
        """Make the deterministic policy ``tanh(μ(s))`` equal ``squashed`` in every state.

        The mean head's weights are zeroed and its bias set to ``atanh(squashed)``; the trunk
        and the log-std head keep their random init, so the gradient reaches the weights at once.

        >>> actor = SquashedGaussianActor(3, 2, (8,))
        >>> actor.start_at(torch.tensor([0.5, -0.75]))
        >>> torch.tanh(actor(torch.randn(4, 3))[0]).round(decimals=6).unique().tolist()
        [-0.75, 0.5]
        """
        if squashed.shape != (self.action_dim,) or not bool((squashed.abs() < 1).all()):
            raise ValueError(
                f"start action {squashed.tolist()}: expected {self.action_dim} values strictly "
                "inside (-1, 1) after scaling to the unit box"
            )
        with torch.no_grad():
            self.head.weight[: self.action_dim].zero_()
            self.head.bias[: self.action_dim].copy_(torch.atanh(squashed))

    def sample(
        self, obs: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """Draw a reparameterised action in ``(-1, 1)`` and its log-probability.

        Args:
            obs: Observations, shape ``[B, obs_dim]``.
            generator: Source of the Gaussian noise.

        Returns:
            ``(action, log_prob)`` of shapes ``[B, action_dim]`` and ``[B]``.
        """
        mean, log_std = self(obs)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        u = torch.addcmul(mean, log_std.exp(), noise)
        return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std, noise)


# ----------------------------------------------------------------------------------------------
# The learner
# ----------------------------------------------------------------------------------------------


class BatchLike(Protocol):
    """What ``SAC.update`` reads from a batch (``cmpo.replay.Batch`` satisfies it)."""

    @property
    def obs(self) -> Tensor: ...

    @property
    def action(self) -> Tensor: ...

    @property
    def reward(self) -> Tensor: ...

    @property
    def next_obs(self) -> Tensor: ...

    @property
    def terminated(self) -> Tensor: ...


class SAC:
    """Soft Actor-Critic learner: networks, optimisers, temperature and target updates.

    Args:
        observation_space: A ``Box`` observation space (flattened internally).
        action_space: A ``Box`` action space with finite bounds.
        config: Hyper-parameters.
        seed: Seed of the generator that draws the initial weights and all policy noise; the
            same seed gives identical weights, actions and updates.

    Raises:
        ValueError: If a space is not a ``Box`` or the action bounds are not finite.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        >>> agent = SAC(box, box, SACConfig(hidden_sizes=(8,)), seed=0)
        >>> agent.act(np.zeros(2, np.float32), deterministic=True).shape
        (2,)
    """

    def __init__(
        self,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        config: SACConfig | None = None,
        seed: int | None = None,
    ) -> None:
        if not isinstance(observation_space, gym.spaces.Box):
            raise ValueError(f"observation_space must be a Box, got {observation_space!r}")
        if not isinstance(action_space, gym.spaces.Box):
            raise ValueError(f"action_space must be a Box, got {action_space!r}")
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0
        ):
            raise ValueError(f"seed={seed!r}: expected None or an integer >= 0")
        seed = int(seed) if seed is not None else None  # a numpy integer too
        if config is not None and not isinstance(config, SACConfig):
            raise ValueError(f"config={config!r}: expected a SACConfig (or None: the defaults)")
        low = np.asarray(action_space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(action_space.high, dtype=np.float64).reshape(-1)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(
                f"action_space needs finite bounds with high > low, got {action_space}"
            )
        self.config = config if config is not None else SACConfig()
        cfg = self.config
        self.obs_shape: tuple[int, ...] = tuple(observation_space.shape)
        self.action_shape: tuple[int, ...] = tuple(action_space.shape)
        self.obs_dim = int(np.prod(self.obs_shape))
        self.action_dim = int(np.prod(self.action_shape))
        self.target_entropy = (
            float(cfg.target_entropy) if cfg.target_entropy is not None else -float(self.action_dim)
        )
        # env action = center + half_range * squashed action, and back again in ``update``.
        center, half_range = (high + low) / 2.0, (high - low) / 2.0
        self._center_np = center.astype(np.float32)
        self._half_range_np = half_range.astype(np.float32)
        self._inv_scale = torch.as_tensor(1.0 / half_range, dtype=torch.float32)
        self._inv_offset = torch.as_tensor(-center / half_range, dtype=torch.float32)
        self._unit_box = bool(np.all(center == 0.0) and np.all(half_range == 1.0))

        self.generator = torch.Generator()
        self.generator.manual_seed(
            seed if seed is not None else int(torch.randint(2**62, (1,)).item())
        )
        self.actor = SquashedGaussianActor(
            self.obs_dim,
            self.action_dim,
            cfg.hidden_sizes,
            cfg.log_std_min,
            cfg.log_std_max,
            generator=self.generator,
        )
        if cfg.init_action is not None:
            if len(cfg.init_action) != self.action_dim:
                raise ValueError(
                    f"SACConfig.init_action={cfg.init_action!r} has {len(cfg.init_action)} "
                    f"values; the action space {action_space} has {self.action_dim}"
                )
            unit = (np.asarray(cfg.init_action, dtype=np.float64) - center) / half_range
            if not np.all(np.abs(unit) < 1):
                raise ValueError(
                    f"SACConfig.init_action={cfg.init_action!r} is not strictly inside the "
                    f"action box [{low.tolist()}, {high.tolist()}]: tanh reaches its bounds "
                    "only at infinity"
                )
            self.actor.start_at(torch.as_tensor(unit, dtype=torch.float32))
        self.critic = TwinCritic(self.obs_dim, self.action_dim, cfg.hidden_sizes, 2, self.generator)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), requires_grad=cfg.learn_alpha)

        # Fused Adam: one C++ pass per tensor for the whole step; on one CPU thread it
        # measured about 2x faster than foreach=True (a list kernel per arithmetic step) for
        # these [256, 256] networks, and ~5 % more of an update comes from skipping
        # Optimizer.step's Python (FusedAdam: the same kernel and state dicts, bit for bit).
        self.actor_optimizer = FusedAdam(self.actor.parameters(), lr=cfg.lr_actor)
        self.critic_optimizer = FusedAdam(self.critic.parameters(), lr=cfg.lr_critic)
        self.alpha_optimizer = FusedAdam([self.log_alpha], lr=cfg.lr_alpha)
        self._critic_params = list(self.critic.parameters())
        self._target_params = list(self.critic_target.parameters())
        self.num_updates = 0

    @property
    def alpha(self) -> float:
        """The current temperature ``exp(log_alpha)``."""
        return float(self.log_alpha.detach().exp())

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Choose actions in the environment's action box.

        Args:
            obs: One observation of ``observation_space.shape`` or a batch ``[N, *shape]``.
            deterministic: Return ``tanh(mean)`` instead of a sample.

        Returns:
            Float32 action(s) of ``action_space.shape`` (or ``[N, *shape]`` for a batch).

        Raises:
            ValueError: If ``obs`` has neither shape, or is not finite (its action would be NaN).
        """
        obs_a = np.asarray(obs, dtype=np.float32)
        single = obs_a.shape == self.obs_shape
        if not single and obs_a.shape[1:] != self.obs_shape:
            raise ValueError(
                f"obs must have shape {self.obs_shape} or (N, *{self.obs_shape}), got {obs_a.shape}"
            )
        if not np.isfinite(obs_a).all():
            raise ValueError(
                f"obs {obs_a.tolist() if single else 'batch'} is not finite (as float32): "
                "the agent acts on finite observations only"
            )
        x = torch.from_numpy(obs_a.reshape(-1, self.obs_dim))
        # Acting needs no log-probability: sample u and squash, nothing more (it runs once per
        # env step, so its op count matters as much as the update's).
        with torch.inference_mode():
            pre_tanh, log_std = self.actor(x)
            if not deterministic:
                noise = torch.randn(pre_tanh.shape, generator=self.generator)
                pre_tanh = torch.addcmul(pre_tanh, log_std.exp(), noise)
            squashed = torch.tanh(pre_tanh)
        action = self._center_np + self._half_range_np * squashed.numpy()
        shape = self.action_shape if single else (obs_a.shape[0], *self.action_shape)
        return action.reshape(shape).astype(np.float32, copy=False)

    def set_lr_fraction(self, fraction: float) -> None:
        """Scale the actor's, critics' and temperature's learning rates (``lr_schedule``).

        Each becomes ``fraction`` times its configured value; the Adam moments are kept.

        Raises:
            ValueError: If ``fraction`` is not in ``[0, 1]``.
        """
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"learning-rate fraction {fraction!r}; accepted: a float in [0, 1]")
        cfg = self.config
        for optimizer, lr in (
            (self.actor_optimizer, cfg.lr_actor),
            (self.critic_optimizer, cfg.lr_critic),
            (self.alpha_optimizer, cfg.lr_alpha),
        ):
            optimizer.optimizer.param_groups[0]["lr"] = lr * fraction

    def update(self, batch: BatchLike) -> dict[str, float]:
        """One gradient step on critics (Eq. 9), actor (Eq. 8), temperature (Eq. 10); then Polyak.

        Args:
            batch: Transitions with ``obs``, ``action`` (environment space), ``reward``,
                ``next_obs`` and ``terminated`` tensors (e.g. ``cmpo.replay.Batch``).

        Returns:
            ``losses/critic``, ``losses/actor``, ``losses/temperature``, ``losses/alpha`` (the
            alpha used in this step), ``losses/entropy`` (``-mean log pi``) and ``losses/q_mean``.

        Raises:
            FloatingPointError: If any of them is not finite (e.g. a NaN reward in the batch).
        """
        cfg = self.config
        batch_size = batch.obs.shape[0]
        obs = batch.obs.reshape(batch_size, self.obs_dim)
        next_obs = batch.next_obs.reshape(batch_size, self.obs_dim)
        action = batch.action.reshape(batch_size, self.action_dim)
        if not self._unit_box:
            action = torch.addcmul(self._inv_offset, action, self._inv_scale)
        alpha = self.log_alpha.detach().exp()

        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(next_obs, self.generator)
            next_q_target = self.critic_target(next_obs, next_action)
        q = self.critic(obs, action)
        loss_q, info_q = critic_loss(
            q, batch.reward, batch.terminated, next_q_target, next_log_prob, alpha, cfg.gamma
        )

        action_pi, log_prob = self.actor.sample(obs, self.generator)
        q_pi = self.critic(obs, action_pi, detach_params=True)
        loss_pi, info_pi = actor_loss(q_pi, log_prob, alpha, cfg.actor_critics)
        if cfg.policy_reg > 0:
            mean, log_std = self.actor(obs)
            loss_pi = loss_pi + policy_regularizer(mean, log_std, cfg.policy_reg)
        loss_alpha, _ = temperature_loss(self.log_alpha, log_prob, self.target_entropy)

        self.critic_optimizer.zero_grad()
        self.actor_optimizer.zero_grad()
        total = loss_q + loss_pi
        if cfg.learn_alpha:
            self.alpha_optimizer.zero_grad()
            total = total + loss_alpha
        # The three losses have disjoint parameters (see the module docstring): one backward.
        total.backward()
        self.critic_optimizer.step()
        self.actor_optimizer.step()
        if cfg.learn_alpha:
            self.alpha_optimizer.step()
        polyak_update(self._critic_params, self._target_params, cfg.tau)
        self.num_updates += 1

        # One conversion to Python for all metrics instead of an .item() per loss.
        values = torch.stack(
            [
                loss_q.detach(),
                loss_pi.detach(),
                loss_alpha.detach(),
                alpha,
                info_pi["entropy"],
                info_q["q_mean"],
            ]
        ).tolist()
        if not all(math.isfinite(v) for v in values):  # stop at the source, not an env later
            bad = ", ".join(f"{k}={v}" for k, v in zip(METRIC_KEYS, values, strict=True))
            raise FloatingPointError(
                f"SAC update {self.num_updates}: a non-finite loss ({bad}); the weights are "
                f"no longer usable. Check the batch's rewards, {self.settings_to_check()}."
            )
        return dict(zip(METRIC_KEYS, values, strict=True))

    def settings_to_check(self) -> str:
        """The settings that make the weights non-finite, with their values, for an error."""
        cfg = self.config
        return (
            f"the learning rates (--sac.lr-actor {cfg.lr_actor:g}, --sac.lr-critic "
            f"{cfg.lr_critic:g}, --sac.lr-alpha {cfg.lr_alpha:g}) and the temperature (now "
            f"{self.alpha:g}; --sac.init-alpha {cfg.init_alpha:g})"
        )

    def check_action(self, action: np.ndarray) -> np.ndarray:
        """``action``, or a :class:`FloatingPointError` if it is not finite.

        An update whose losses were finite can still leave non-finite weights (a step of a huge
        learning rate); the actor's next action is where that shows first.
        """
        if not np.isfinite(action).all():
            raise FloatingPointError(
                f"the actor's action {np.asarray(action).tolist()} is not finite after "
                f"SAC update {self.num_updates}: the weights are no longer usable. Check "
                f"{self.settings_to_check()}."
            )
        return action

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-exactly, as tensors and plain data.

        Returns:
            Networks, target networks, ``log_alpha``, the three optimiser states, the generator
            state and the update counter; loadable with ``torch.load(weights_only=True)``.
        """
        return {
            "version": _STATE_VERSION,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "alpha_optimizer": self.alpha_optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a state written by ``state_dict`` (networks must have the same shapes).

        An exported policy (:func:`policy_state`) has no optimiser states: the optimisers
        then stay as built (fresh), which is what evaluation and ``--init-from`` use anyway.

        Args:
            state: A dict from ``state_dict`` or :func:`policy_state`, possibly round-tripped
                through ``torch.save``.

        Raises:
            ValueError: If the state's version is unknown.
        """
        if state.get("version") != _STATE_VERSION:
            raise ValueError(
                f"SAC state version {state.get('version')!r}, expected {_STATE_VERSION}"
            )
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        if "actor_optimizer" in state:  # absent only from an exported policy
            self.actor_optimizer.load_state_dict(state["actor_optimizer"])
            self.critic_optimizer.load_state_dict(state["critic_optimizer"])
            self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.generator.set_state(state["generator"])
        self.num_updates = int(state["num_updates"])


OPTIMIZER_KEYS = ("actor_optimizer", "critic_optimizer", "alpha_optimizer")


def policy_state(state: Mapping[str, Any]) -> dict[str, Any]:
    """A trained agent's state without its optimiser moments: networks, temperature, counters.

    Half the size of a full ``state_dict``; enough to evaluate the policy and to fine-tune
    from it (``--init-from`` copies networks only), not to resume its training.
    """
    return {k: v for k, v in state.items() if k not in OPTIMIZER_KEYS}


#: Names of the scalars ``SAC.update`` returns, in its order.
METRIC_KEYS = (
    "losses/critic",
    "losses/actor",
    "losses/temperature",
    "losses/alpha",
    "losses/entropy",
    "losses/q_mean",
)
