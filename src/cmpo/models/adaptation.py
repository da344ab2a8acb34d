"""AMPO's unsupervised model adaptation (Shen et al. 2020; SPEC.md section 6).

AMPO reduces the mismatch between real and simulated data by aligning the world model's hidden
features of both: a per-member Wasserstein critic ``f_b`` estimates the Wasserstein-1 distance
between the trunk features ``h_b(s, a)`` of real ``(s, a)`` and of model-buffer ``(s, a)``
through the Kantorovich-Rubinstein dual (Arjovsky et al. 2017),

    ``W1 ~= max_{||f_b||_L <= 1} E_real[f_b(h_b)] - E_model[f_b(h_b)]``,

with the Lipschitz constraint enforced by WGAN-GP's gradient penalty (Gulrajani et al. 2017,
Eq. 3); the trunk then minimises that estimate. One adaptation phase alternates
``critic_steps`` critic steps with one trunk step, ``feature_steps`` times.

:class:`ModelAdapter` attaches to the world model's :class:`GaussianEnsemble`: it owns the
critics and the two Adam optimisers, and changes only the trunk (``model.hidden``, every hidden
layer) and the critics; the output head, the log-variance bounds, the normaliser and the elites
stay as the model trainer left them. The adapted trunk is what the next ``ModelTrainer.train``
warm-starts from. The losses are the pure functions :func:`wasserstein_estimate`,
:func:`gradient_penalty`, :func:`critic_loss` and :func:`feature_loss`.

Each of those keeps the member axis: a member's critic and trunk see only their own terms, and
the optimised scalars are sums over members (like ``gaussian_nll``), so every member is trained
exactly as if it were a separate network; the reported values are means over members.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cmpo.models.ensemble import EnsembleLinear, GaussianEnsemble
from cmpo.validation import is_int, is_real

_BETAS = (0.0, 0.9)
"""Adam's betas in WGAN-GP's Algorithm 1 (Gulrajani et al. 2017), whose other defaults (lambda
10, 5 critic steps, rate 1e-4) are SPEC.md's."""

__all__ = [
    "AdaptReport",
    "AdaptationConfig",
    "ModelAdapter",
    "WassersteinCritic",
    "critic_loss",
    "elite_mse",
    "feature_loss",
    "gradient_penalty",
    "wasserstein_estimate",
]


@dataclass(frozen=True)
class AdaptationConfig:
    """Settings of AMPO's feature adaptation with a WGAN-GP critic (SPEC.md section 6)."""

    critic_hidden_sizes: tuple[int, ...] = (64, 64)
    """Widths of the hidden layers of each member's Wasserstein critic (ReLU)."""
    lr: float = 1e-4
    """Adam learning rate of the critics (SPEC.md section 6; betas (0, 0.9) as in WGAN-GP)."""
    feature_lr: float = 1e-4
    """Adam learning rate of the trunk during adaptation (SPEC.md's 1e-4 read as the rate of
    both; a critic faster than the trunk keeps up better, docs/spec-notes.md)."""
    gradient_penalty: float = 10.0
    """Weight of the WGAN-GP gradient penalty (norm over the feature axis)."""
    critic_steps: int = 5
    """Critic steps per feature (trunk) step."""
    feature_steps: int = 20
    """Feature (trunk) steps per adaptation phase."""
    batch_size: int = 256
    """Real and model (s, a) pairs per member per critic or feature step."""
    stop_after: int = 10_000
    """Env steps after which adaptation stops (the configured epoch of SPEC.md section 6): a
    phase follows every model retrain until then."""
    holdout_size: int = 1000
    """Newest real transitions on which the elites' MSE is measured before and after a phase."""

    def __post_init__(self) -> None:
        """Reject values outside the accepted ranges with the field, value and range."""

        def bad(name: str, accepted: str) -> ValueError:
            return ValueError(
                f"AdaptationConfig.{name}={getattr(self, name)!r}; accepted: {accepted}"
            )

        sizes = self.critic_hidden_sizes
        if not isinstance(sizes, tuple) or not sizes or not all(is_int(h) and h > 0 for h in sizes):
            raise bad("critic_hidden_sizes", "a non-empty tuple of positive ints")
        for name in ("lr", "feature_lr", "gradient_penalty"):
            value = getattr(self, name)
            if not is_real(value) or not math.isfinite(value) or value <= 0:
                raise bad(name, "a finite float > 0")
        for name in ("critic_steps", "feature_steps", "batch_size", "holdout_size"):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise bad(name, "an int >= 1")
        if not is_int(self.stop_after) or self.stop_after < 0:
            raise bad("stop_after", "an int >= 0")


# ----------------------------------------------------------------------------------------------
# Pure functions: the Wasserstein-1 estimate, the gradient penalty and the two losses
# ----------------------------------------------------------------------------------------------


def wasserstein_estimate(critic_real: Tensor, critic_model: Tensor) -> Tensor:
    """Dual estimate of W1 per member: ``mean f_b(h_real) - mean f_b(h_model)``.

    The Kantorovich-Rubinstein dual (Arjovsky et al. 2017; AMPO's distance between the feature
    distributions of real and simulated data) evaluated with the current critic: a
    lower bound of W1 for a 1-Lipschitz critic, tight for the best one.

    Args:
        critic_real: Critic outputs on features of real ``(s, a)``, shape ``[B, N]``.
        critic_model: Critic outputs on features of model ``(s, a)``, shape ``[B, M]``.

    Returns:
        The estimate of each member, shape ``[B]``.

    Example:
        >>> wasserstein_estimate(torch.tensor([[1.0, 3.0]]), torch.tensor([[0.5, 0.5]]))
        tensor([1.5000])
    """
    return critic_real.mean(dim=-1) - critic_model.mean(dim=-1)


def gradient_penalty(
    critic: Callable[[Tensor], Tensor], real: Tensor, fake: Tensor, eps: Tensor
) -> Tensor:
    """WGAN-GP's penalty per member: ``mean_n (||grad_h f_b(h_hat)|| - 1)^2`` (Gulrajani, Eq. 3).

    ``h_hat = eps * real + (1 - eps) * fake`` lies on the segment between paired real and model
    features. The norm is taken over the feature axis only (the last one), so every sample of
    every member gets its own gradient norm; a norm over the whole ``[B, N, H]`` tensor would
    constrain the sum of all samples instead of each critic's slope. The graph is kept
    (``create_graph``) so that the penalty trains the critic.

    Args:
        critic: Maps features ``[B, N, H]`` to scores ``[B, N]``, each member on its slice.
        real: Features of real ``(s, a)``, shape ``[B, N, H]``.
        fake: Features of model ``(s, a)``, shape ``[B, N, H]``.
        eps: Interpolation weights in [0, 1], broadcastable to ``real`` (e.g. ``[B, N, 1]``).

    Returns:
        The unweighted penalty of each member, shape ``[B]``.

    Example:
        >>> w = torch.tensor([3.0, 4.0])  # a linear critic f(h) = w.h has ||grad f|| = 5
        >>> h = torch.zeros(1, 2, 2)
        >>> gradient_penalty(lambda x: x @ w, h, h + 1.0, torch.full((1, 2, 1), 0.5))
        tensor([16.])
    """
    mixed = (eps * real + (1.0 - eps) * fake).detach().requires_grad_(True)
    (grad,) = torch.autograd.grad(critic(mixed).sum(), mixed, create_graph=True)
    # sqrt(. + tiny) instead of .norm(): finite second derivative at a zero gradient.
    norm = torch.sqrt(grad.square().sum(dim=-1) + 1e-12)
    return (norm - 1.0).square().mean(dim=-1)


def critic_loss(estimate: Tensor, penalty: Tensor, weight: float) -> Tensor:
    """The critics' loss, WGAN-GP's Eq. 3: ``sum_b (-W_b + weight * GP_b)``.

    Minimising it maximises each member's W1 estimate under the soft 1-Lipschitz constraint.

    Args:
        estimate: :func:`wasserstein_estimate` of each member, shape ``[B]``.
        penalty: :func:`gradient_penalty` of each member, shape ``[B]``.
        weight: The penalty weight lambda (10 in WGAN-GP and AMPO).

    Returns:
        The scalar loss, summed over members.

    Example:
        >>> critic_loss(torch.tensor([2.0, 1.0]), torch.tensor([0.1, 0.0]), 10.0)
        tensor(-2.)
    """
    return (-estimate + weight * penalty).sum()


def feature_loss(estimate: Tensor) -> Tensor:
    """The trunk's loss: ``sum_b W_b``, the estimated distance it minimises (AMPO).

    The critics are held fixed; the gradient reaches the trunk through the features of both the
    real and the model ``(s, a)``.

    Args:
        estimate: :func:`wasserstein_estimate` of each member, shape ``[B]``.

    Returns:
        The scalar loss, summed over members.

    Example:
        >>> feature_loss(torch.tensor([0.5, 1.5]))
        tensor(2.)
    """
    return estimate.sum()


@torch.no_grad()
def elite_mse(model: GaussianEnsemble, inputs: Tensor, targets: Tensor) -> float:
    """Mean over the elites of each elite's MSE of its predicted means (targets' units).

    The same score the trainer ranks members by, restricted to the elites (the members that
    rollouts use).

    Args:
        model: The ensemble.
        inputs: Raw inputs ``[N, raw_dim]``, ``N >= 1``.
        targets: Targets ``[N, out_dim]``.

    Returns:
        The mean elite MSE.
    """
    members = torch.tensor(model.elites, dtype=torch.long, device=model.output.weight.device)
    mean, _ = model(model.preprocess(inputs), members)
    return float((mean - targets.to(mean.dtype)).square().mean(dim=(1, 2)).mean())


# ----------------------------------------------------------------------------------------------
# The critics and the adapter
# ----------------------------------------------------------------------------------------------


class WassersteinCritic(nn.Module):
    """B critic MLPs ``h -> f_b(h)``, one per ensemble member, batched like the ensemble.

    ``EnsembleLinear`` layers keep the members' weights in ``[B, in, out]`` tensors: a forward
    pass is one batched matmul per layer, and since Adam is element-wise and the losses are sums
    over members, each member's critic trains exactly as a separate network would. ReLU hidden
    layers and no normalisation layer (a batch norm would couple the samples that the gradient
    penalty treats one by one, Gulrajani et al. 2017, Section 4).

    Args:
        feature_dim: Width H of the trunk's features.
        hidden_sizes: Widths of the hidden layers.
        ensemble_size: Number of members B.
        generator: Source of the initial weights.

    Example:
        >>> critic = WassersteinCritic(8, (16,), ensemble_size=3)
        >>> critic(torch.zeros(3, 5, 8)).shape
        torch.Size([3, 5])
    """

    def __init__(
        self,
        feature_dim: int,
        hidden_sizes: tuple[int, ...],
        ensemble_size: int,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        sizes = [feature_dim, *hidden_sizes]
        self.hidden = nn.ModuleList(
            EnsembleLinear(sizes[i], sizes[i + 1], ensemble_size, gen)
            for i in range(len(sizes) - 1)
        )
        self.output = EnsembleLinear(sizes[-1], 1, ensemble_size, gen)

    def forward(self, h: Tensor) -> Tensor:
        """Scores of features ``[B, N, H]``, member ``b`` on slice ``b``; shape ``[B, N]``."""
        for layer in self.hidden:
            h = F.relu(layer(h))
        out: Tensor = self.output(h)
        return out.squeeze(-1)


@dataclass(frozen=True)
class AdaptReport:
    """What one adaptation phase did (for the ``adapt/`` log namespace); means over members."""

    distance_before: float
    """W1 estimate on the phase's evaluation batch before the first trunk step (after the
    first ``critic_steps`` critic steps on the unchanged trunk)."""
    distance_after: float
    """W1 estimate on the same batch after the last trunk step and ``critic_steps`` more
    critic steps."""
    critic_loss: float
    """Mean over the phase's critic steps of ``-W + lambda * GP``."""
    feature_loss: float
    """Mean over the phase's trunk steps of the W1 estimate the trunk minimised."""
    gradient_penalty: float
    """Mean over the phase's critic steps of the unweighted penalty ``(||grad f|| - 1)^2``."""
    wall_time_s: float
    """Wall-clock duration of the phase in seconds."""


class ModelAdapter:
    """AMPO's adaptation part, attached to a world model's ensemble (SPEC.md section 6).

    It owns one Wasserstein critic per member (:class:`WassersteinCritic`), the critics' Adam
    (``config.lr``) and a second Adam over the trunk's parameters (weights and biases of
    ``model.hidden``, ``config.feature_lr``), both without weight decay. Critics and optimisers
    persist across phases and are part of :meth:`state_dict`, so a resumed run continues them
    exactly.

    Args:
        model: The ensemble whose trunk is adapted (in place).
        config: Adaptation settings.
        seed: Seed of the critics' initial weights.

    Example:
        >>> from cmpo.models.ensemble import EnsembleConfig
        >>> model = GaussianEnsemble(3, 2, EnsembleConfig(3, 2, hidden_sizes=(8,)), seed=0)
        >>> adapter = ModelAdapter(model, AdaptationConfig(feature_steps=2, batch_size=16))
        >>> gen = torch.Generator().manual_seed(0)
        >>> report = adapter.adapt(torch.randn(40, 3), torch.randn(30, 3) + 1.0, gen)
        >>> math.isfinite(report.distance_after)
        True
    """

    def __init__(
        self, model: GaussianEnsemble, config: AdaptationConfig | None = None, seed: int = 0
    ) -> None:
        self.model = model
        self.config = config if config is not None else AdaptationConfig()
        feature_dim = model.config.hidden_sizes[-1]
        self.critic = WassersteinCritic(
            feature_dim,
            self.config.critic_hidden_sizes,
            model.ensemble_size,
            torch.Generator().manual_seed(seed),
        )
        # The trunk: every hidden layer's weights and biases (not the output head or bounds).
        self.trunk_parameters: list[nn.Parameter] = list(model.hidden.parameters())
        self.critic_optimizer = torch.optim.Adam(
            self.critic.parameters(), lr=self.config.lr, betas=_BETAS
        )
        self.trunk_optimizer = torch.optim.Adam(
            self.trunk_parameters, lr=self.config.feature_lr, betas=_BETAS
        )

    # -- steps ----------------------------------------------------------------------------------

    def _draw(
        self, x_real: Tensor, x_model: Tensor, generator: torch.Generator
    ) -> tuple[Tensor, Tensor]:
        # Every member gets its own rows (with replacement) from both sets: [B, batch, in].
        shape = (self.model.ensemble_size, self.config.batch_size)
        real = torch.randint(x_real.shape[0], shape, generator=generator)
        model = torch.randint(x_model.shape[0], shape, generator=generator)
        return x_real[real], x_model[model]

    def _features(self, x_real: Tensor, x_model: Tensor) -> tuple[Tensor, Tensor]:
        # One trunk pass over both batches (rows are independent, so this only saves calls).
        h = self.model.trunk(torch.cat([x_real, x_model], dim=1))
        return h[:, : x_real.shape[1]], h[:, x_real.shape[1] :]

    def distance(self, x_real: Tensor, x_model: Tensor) -> Tensor:
        """Each member's W1 estimate between the features of two normalised input batches.

        Args:
            x_real: Normalised real inputs ``[B, N, in]``.
            x_model: Normalised model inputs ``[B, M, in]``.

        Returns:
            The estimates, shape ``[B]`` (no gradients).
        """
        with torch.no_grad():
            h_real, h_model = self._features(x_real, x_model)
            return wasserstein_estimate(self.critic(h_real), self.critic(h_model))

    def critic_step(
        self, x_real: Tensor, x_model: Tensor, generator: torch.Generator
    ) -> tuple[float, float]:
        """One Adam step of the critics on fixed features; returns (loss, penalty) per member.

        Args:
            x_real: Normalised real inputs ``[B, N, in]``.
            x_model: Normalised model inputs ``[B, N, in]``.
            generator: Source of the interpolation weights.

        Returns:
            ``(critic loss, unweighted gradient penalty)``, both means over members.
        """
        with torch.no_grad():  # the trunk is not trained by the critics' loss
            h_real, h_model = self._features(x_real, x_model)
        eps = torch.rand(*h_real.shape[:2], 1, generator=generator)
        estimate = wasserstein_estimate(self.critic(h_real), self.critic(h_model))
        penalty = gradient_penalty(self.critic, h_real, h_model, eps)
        loss = critic_loss(estimate, penalty, self.config.gradient_penalty)
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_optimizer.step()
        count = self.model.ensemble_size
        return float(loss.detach()) / count, float(penalty.detach().mean())

    def feature_step(self, x_real: Tensor, x_model: Tensor) -> float:
        """One Adam step of the trunk towards a smaller W1 estimate; returns it per member.

        Args:
            x_real: Normalised real inputs ``[B, N, in]``.
            x_model: Normalised model inputs ``[B, N, in]``.

        Returns:
            The feature loss (the estimate before the step), mean over members.
        """
        h_real, h_model = self._features(x_real, x_model)
        loss = feature_loss(wasserstein_estimate(self.critic(h_real), self.critic(h_model)))
        self.trunk_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.trunk_optimizer.step()
        # The backward pass also filled the critics' gradients; they are not applied.
        self.critic_optimizer.zero_grad(set_to_none=True)
        return float(loss.detach()) / self.model.ensemble_size

    # -- a phase --------------------------------------------------------------------------------

    def adapt(
        self, real_inputs: Tensor, model_inputs: Tensor, generator: torch.Generator
    ) -> AdaptReport:
        """One adaptation phase: ``feature_steps`` x (``critic_steps`` critic steps, 1 trunk step).

        The inputs are normalised once with the model's current normaliser (fitted by the last
        model training, unchanged here). The distance before and after is measured on one
        evaluation batch drawn at the start, each time with a critic that has had
        ``critic_steps`` steps on the current trunk, so both are estimates of equal quality.

        Args:
            real_inputs: Raw real ``(s, a)`` ``[N, raw_dim]``, ``N >= 1``.
            model_inputs: Raw model-buffer ``(s, a)`` ``[M, raw_dim]``, ``M >= 1``.
            generator: Source of every minibatch and interpolation weight.

        Returns:
            The phase's report.

        Raises:
            ValueError: On empty or mis-shaped inputs.
        """
        start = time.perf_counter()
        cfg = self.config
        for name, value in (("real_inputs", real_inputs), ("model_inputs", model_inputs)):
            if value.dim() != 2 or value.shape[0] == 0:
                raise ValueError(
                    f"adapt expects {name} [N >= 1, raw_dim], got {tuple(value.shape)}"
                )
        if real_inputs.shape[1] != model_inputs.shape[1]:
            raise ValueError(
                f"adapt got real_inputs {tuple(real_inputs.shape)} and model_inputs "
                f"{tuple(model_inputs.shape)}: the raw widths differ"
            )
        with torch.no_grad():  # an input transform (CMPO's phi) is never trained here
            x_real = self.model.preprocess(real_inputs)
            x_model = self.model.preprocess(model_inputs)
        eval_real, eval_model = self._draw(x_real, x_model, generator)

        critic_losses: list[float] = []
        penalties: list[float] = []
        feature_losses: list[float] = []

        def train_critic() -> None:
            for _ in range(cfg.critic_steps):
                loss, penalty = self.critic_step(*self._draw(x_real, x_model, generator), generator)
                critic_losses.append(loss)
                penalties.append(penalty)

        before = math.nan
        for step in range(cfg.feature_steps):
            train_critic()
            if step == 0:
                before = float(self.distance(eval_real, eval_model).mean())
            feature_losses.append(self.feature_step(*self._draw(x_real, x_model, generator)))
        train_critic()
        after = float(self.distance(eval_real, eval_model).mean())
        for p in (*self.trunk_parameters, *self.critic.parameters()):
            p.grad = None  # no stale gradient is left for the model trainer
        return AdaptReport(
            distance_before=before,
            distance_after=after,
            critic_loss=_mean(critic_losses),
            feature_loss=_mean(feature_losses),
            gradient_penalty=_mean(penalties),
            wall_time_s=time.perf_counter() - start,
        )

    # -- checkpoints ----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """The critics' weights and both optimisers' states (tensors and plain data)."""
        return {
            "critic": self.critic.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "trunk_optimizer": self.trunk_optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (the trunk itself lives in the model)."""
        self.critic.load_state_dict(state["critic"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.trunk_optimizer.load_state_dict(state["trunk_optimizer"])


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else math.nan
