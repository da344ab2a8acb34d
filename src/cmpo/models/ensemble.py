"""Probabilistic ensemble world model of MBPO (paper Section 5.2, Eqs. 13-15; SPEC.md section 6).

``GaussianEnsemble`` holds B Gaussian MLPs that predict the mean and log-variance of the targets
(for the world model, ``(delta s, r)``: SPEC.md section 6 reads Eq. 14's ``(s_{t+1}, r_t) +`` as
the current state plus a predicted change, and the reward directly). Every layer keeps the
members' weights in one ``[B, in, out]`` tensor, so a forward pass is one batched matmul per
layer and never a Python loop over members (the mbrl-lib layout).

Conventions:
    * ``forward``/``trunk`` take *normalised* inputs of shape ``[B, N, in]`` (or ``[N, in]``,
      shared by all members); ``preprocess`` maps raw inputs to them (optional
      ``input_transform``, then the float64 ``Normalizer``). ``predict`` takes raw inputs.
    * Targets are not normalised: means and variances are in the targets' own units.
    * ``predict`` returns a mean and a variance and never samples: the rollout code draws
      ``mean + sqrt(var) * eps`` itself, with its own generator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from cmpo.models.normalizer import Normalizer
from cmpo.validation import is_finite_real, is_int

__all__ = [
    "EnsembleConfig",
    "EnsembleLinear",
    "GaussianEnsemble",
    "PredictMode",
    "gaussian_nll",
    "soft_clamp_logvar",
]

_PREDICT_CHUNK = 1024
"""Rows per forward pass inside ``predict`` (see the comment there)."""

PredictMode = Literal["ts1", "member", "mean"]
"""How ``GaussianEnsemble.predict`` combines members: see its docstring."""

_ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {
    "silu": F.silu,
    "relu": F.relu,
    "tanh": torch.tanh,
}


@dataclass(frozen=True)
class EnsembleConfig:
    """Architecture and optimiser settings of the Gaussian ensemble (SPEC.md section 6)."""

    ensemble_size: int = 7
    """Number of members B (MBPO's 7)."""
    num_elites: int = 5
    """Members with the lowest hold-out MSE used for prediction, in [1, `--model.ensemble-size`]."""
    hidden_sizes: tuple[int, ...] = (200, 200, 200, 200)
    """Widths of the hidden layers of every member (MBPO's 4 x 200)."""
    activation: Literal["silu", "relu", "tanh"] = "silu"
    """Hidden activation: "silu" (MBPO's swish, the default), "relu" or "tanh"."""
    learn_logvar_bounds: bool = True
    """Whether the soft log-variance bounds are trained (PETS) or stay at their initial values."""
    max_logvar: float = 0.5
    """Initial upper soft bound of the predicted log-variance (MBPO's +0.5)."""
    min_logvar: float = -10.0
    """Initial lower soft bound of the predicted log-variance (MBPO's -10)."""
    lr: float = 1e-3
    """Adam learning rate of the model (MBPO's 1e-3)."""
    weight_decay: float = 5e-5
    """L2 coefficient on the weight matrices (not biases or bounds): adds `wd/2 * ||W||^2`
    to the loss. MBPO's TF code uses 2.5e-5 ... 1e-4 from the first to the last layer; one
    value, their middle, keeps the configuration flat."""
    logvar_bound_weight: float = 0.01
    """Weight of the regulariser `sum(max_logvar) - sum(min_logvar)` that keeps the learned
    bounds tight (PETS, MBPO: 0.01); unused when the bounds are frozen."""

    def __post_init__(self) -> None:
        """Reject values outside the accepted ranges with the field, value and range."""

        def bad(name: str, accepted: str) -> ValueError:
            return ValueError(
                f"EnsembleConfig.{name}={getattr(self, name)!r}; accepted: {accepted}"
            )

        if not is_int(self.ensemble_size) or self.ensemble_size < 1:
            raise bad("ensemble_size", "an int >= 1")
        if not is_int(self.num_elites) or not 1 <= self.num_elites <= self.ensemble_size:
            raise bad("num_elites", f"an int in [1, ensemble_size={self.ensemble_size}]")
        sizes = self.hidden_sizes
        if (
            not isinstance(sizes, tuple)
            or len(sizes) == 0
            or not all(is_int(h) and h > 0 for h in sizes)
        ):
            raise bad("hidden_sizes", "a non-empty tuple of positive ints")
        if self.activation not in _ACTIVATIONS:
            raise bad("activation", f"one of {sorted(_ACTIVATIONS)}")
        if not isinstance(self.learn_logvar_bounds, bool):
            raise bad("learn_logvar_bounds", "a bool")
        for name in ("max_logvar", "min_logvar"):
            if not is_finite_real(getattr(self, name)):
                raise bad(name, "a finite float")
        if self.min_logvar >= self.max_logvar:
            raise bad("min_logvar", f"a float < max_logvar={self.max_logvar!r}")
        if not is_finite_real(self.lr) or self.lr <= 0:
            raise bad("lr", "a finite float > 0")
        for name in ("weight_decay", "logvar_bound_weight"):
            if not is_finite_real(getattr(self, name)) or getattr(self, name) < 0:
                raise bad(name, "a finite float >= 0")


# ----------------------------------------------------------------------------------------------
# Pure functions: the loss of Eq. 15 and the soft log-variance bounds
# ----------------------------------------------------------------------------------------------


def gaussian_nll(mean: Tensor, logvar: Tensor, target: Tensor) -> Tensor:
    """Gaussian negative log-likelihood of the ensemble, Eq. 15 (PETS, Chua et al. 2018).

    With a diagonal covariance ``Sigma = diag(e^lv)``, Eq. 15's
    ``(mu - y)^T Sigma^-1 (mu - y) + log det Sigma`` is ``sum_d (mu_d - y_d)^2 e^{-lv_d} + lv_d``;
    it is averaged over samples and output dimensions (so the scale does not depend on the batch
    size or on the number of targets) and summed over members (each member's gradient is then
    that of its own mean loss). The constant ``log 2 pi`` and the factor 1/2 are left out.

    Args:
        mean: Predicted means, shape ``[B, N, d]``.
        logvar: Predicted log-variances, shape ``[B, N, d]``.
        target: Targets, shape ``[B, N, d]`` or ``[N, d]`` (the same for every member).

    Returns:
        The scalar loss.

    Example:
        >>> mean = torch.tensor([[[1.0, 0.0]], [[0.0, 2.0]]])
        >>> logvar = torch.tensor([[[0.0, 0.0]], [[0.0, math.log(4.0)]]])
        >>> # member 0: (1 + 0) / 2; member 1: (0 + 4 / 4 + log 4) / 2
        >>> round(gaussian_nll(mean, logvar, torch.zeros(1, 2)).item(), 6)
        1.693147
    """
    per_element = (mean - target).square() * torch.exp(-logvar) + logvar
    return per_element.mean(dim=(-2, -1)).sum()


def soft_clamp_logvar(logvar: Tensor, min_logvar: Tensor, max_logvar: Tensor) -> Tensor:
    """Softly bound a log-variance to ``(min_logvar, max_logvar)`` (SPEC §6; PETS / MBPO).

    ``lv <- max - softplus(max - lv)``, then ``lv <- min + softplus(lv - min)``: smooth, close to
    the identity well inside the bounds, and with a non-zero gradient everywhere, so that the
    bounds themselves can be learned (a hard clamp would stop both gradients).

    Args:
        logvar: Raw log-variance output.
        min_logvar: Lower bound, broadcastable to ``logvar``.
        max_logvar: Upper bound, broadcastable to ``logvar``.

    Returns:
        The bounded log-variance, same shape as ``logvar``.

    Example:
        >>> lo, hi = torch.tensor(-10.0), torch.tensor(0.5)
        >>> soft_clamp_logvar(torch.tensor([-50.0, -3.0, 50.0]), lo, hi)
        tensor([-10.0000,  -3.0288,   0.5000])
    """
    logvar = max_logvar - F.softplus(max_logvar - logvar)
    return min_logvar + F.softplus(logvar - min_logvar)


# ----------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------


class EnsembleLinear(nn.Module):
    """B affine layers evaluated together: ``y_b = x_b W_b + b_b`` as one batched matmul.

    Weights have shape ``[B, in, out]`` and biases ``[B, 1, out]``; each member is initialised
    like ``nn.Linear`` (``U(-1/sqrt(in), 1/sqrt(in))``) from the given generator, so a seed fixes
    the weights without touching torch's global RNG.

    Args:
        in_dim: Input features.
        out_dim: Output features.
        ensemble_size: Number of members B.
        generator: Source of the initial weights (a fixed seed 0 if None).

    Example:
        >>> layer = EnsembleLinear(3, 2, ensemble_size=4)
        >>> layer(torch.zeros(4, 10, 3)).shape
        torch.Size([4, 10, 2])
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        ensemble_size: int,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        bound = 1.0 / math.sqrt(in_dim)
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.ensemble_size = ensemble_size
        weight = torch.empty(ensemble_size, in_dim, out_dim).uniform_(-bound, bound, generator=gen)
        bias = torch.empty(ensemble_size, 1, out_dim).uniform_(-bound, bound, generator=gen)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(bias)

    def forward(self, x: Tensor, members: Tensor | None = None) -> Tensor:
        """Apply every member (or the ``members`` subset) to its own slice of ``x``.

        Args:
            x: Inputs of shape ``[B', N, in]``, slice ``b`` going to member ``members[b]``
                (``B' = B`` and member ``b`` when ``members`` is None).
            members: Optional 1-D long tensor of member indices.

        Returns:
            Outputs of shape ``[B', N, out]``.
        """
        weight: Tensor = self.weight
        bias: Tensor = self.bias
        if members is not None:
            weight, bias = weight[members], bias[members]
        return torch.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        """Sizes shown by ``print(module)``."""
        return f"in_dim={self.in_dim}, out_dim={self.out_dim}, ensemble_size={self.ensemble_size}"


class GaussianEnsemble(nn.Module):
    """B bootstrapped Gaussian MLPs ``x -> (mean, logvar)`` of Eq. 13, batched as one network.

    Hidden layers: ``EnsembleLinear`` + activation; the output layer gives ``2 * out_dim``
    values per member, the means and the raw log-variances, which are soft-clamped between
    per-member bounds ``min_logvar``/``max_logvar`` of shape ``[B, 1, out_dim]`` (parameters,
    trained or frozen by ``config.learn_logvar_bounds``). The bounds are per member, unlike
    MBPO's shared ones, so that restoring one member's best weights (``ModelTrainer``) restores
    everything that member's predictions depend on.

    The state dict holds the weights, the bounds, the input ``Normalizer`` and the elites (a long
    tensor), all tensors, so it survives ``torch.load(weights_only=True)``. ``input_transform``
    is not part of it.

    Args:
        in_dim: Input size seen by the networks (after ``input_transform``, if any).
        out_dim: Number of predicted targets.
        config: Architecture and optimiser settings.
        seed: Seed of the initial weights.
        input_transform: Optional map applied to raw inputs before normalisation (for CMPO,
            ``(s, a) -> (s, phi(s), a)``); see the property of that name.

    Example:
        >>> model = GaussianEnsemble(3, 2, EnsembleConfig(hidden_sizes=(8,)), seed=0)
        >>> mean, var = model.predict(torch.zeros(5, 3), "mean")
        >>> mean.shape, bool((var > 0).all())
        (torch.Size([5, 2]), True)
    """

    max_logvar: nn.Parameter
    min_logvar: nn.Parameter
    _elites: Tensor

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        config: EnsembleConfig | None = None,
        seed: int = 0,
        input_transform: Callable[[Tensor], Tensor] | None = None,
    ) -> None:
        super().__init__()
        cfg = config if config is not None else EnsembleConfig()
        for name, value in (("in_dim", in_dim), ("out_dim", out_dim)):
            if not is_int(value) or value < 1:
                raise ValueError(f"GaussianEnsemble.{name}={value!r}; accepted: an int >= 1")
        self.config = cfg
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.ensemble_size = cfg.ensemble_size
        self.num_elites = cfg.num_elites
        self._activation = _ACTIVATIONS[cfg.activation]
        gen = torch.Generator().manual_seed(seed)
        sizes = [in_dim, *cfg.hidden_sizes]
        self.hidden = nn.ModuleList(
            EnsembleLinear(sizes[i], sizes[i + 1], cfg.ensemble_size, gen)
            for i in range(len(sizes) - 1)
        )
        self.output = EnsembleLinear(sizes[-1], 2 * out_dim, cfg.ensemble_size, gen)
        shape = (cfg.ensemble_size, 1, out_dim)
        self.max_logvar = nn.Parameter(
            torch.full(shape, float(cfg.max_logvar)), requires_grad=cfg.learn_logvar_bounds
        )
        self.min_logvar = nn.Parameter(
            torch.full(shape, float(cfg.min_logvar)), requires_grad=cfg.learn_logvar_bounds
        )
        self.normalizer = Normalizer(in_dim)
        self.register_buffer("_elites", torch.arange(cfg.num_elites, dtype=torch.long))
        self._input_transform: Callable[[Tensor], Tensor] | None = None
        self.input_transform = input_transform

    # -- attributes -----------------------------------------------------------------------------

    def __setattr__(self, name: str, value: Any) -> None:
        # nn.Module.__setattr__ would register an nn.Module transform (CMPO's phi) as a
        # submodule, putting phi's weights into this model's parameters and state dict; the
        # property setter stores it as a plain reference instead.
        if name == "input_transform":
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    @property
    def input_transform(self) -> Callable[[Tensor], Tensor] | None:
        """Optional map ``raw inputs [N, raw] -> [N, in_dim]`` applied before normalisation.

        The model only calls it; it is not trained here (the trainer applies it under
        ``no_grad``, SPEC.md section 7: the world model sees ``phi(s).detach()``) and it is not
        saved in the state dict. The normaliser must be refitted when it changes, which
        ``ModelTrainer.train`` does.
        """
        return self._input_transform

    @input_transform.setter
    def input_transform(self, fn: Callable[[Tensor], Tensor] | None) -> None:
        if fn is not None and not callable(fn):
            raise ValueError(f"input_transform={fn!r}; accepted: None or a callable")
        object.__setattr__(self, "_input_transform", fn)

    @property
    def elites(self) -> list[int]:
        """Indices of the elite members, best first after training (initially the first ones)."""
        return [int(i) for i in self._elites.tolist()]

    @elites.setter
    def elites(self, indices: Sequence[int]) -> None:
        values = [int(i) for i in indices]
        if (
            len(values) != self.num_elites
            or len(set(values)) != len(values)
            or not all(0 <= i < self.ensemble_size for i in values)
        ):
            raise ValueError(
                f"elites={list(indices)!r}; accepted: {self.num_elites} distinct member "
                f"indices in [0, {self.ensemble_size})"
            )
        with torch.no_grad():
            self._elites.copy_(torch.tensor(values, dtype=torch.long))

    def weight_parameters(self) -> list[nn.Parameter]:
        """The weight matrices of all layers, the parameters that weight decay applies to."""
        return [layer.weight for layer in (*self.hidden, self.output)]

    def member_parameters(self) -> list[nn.Parameter]:
        """Every parameter whose leading axis indexes members, each sliced ``[b]`` per member.

        That is all of them: weights, biases and the log-variance bounds.
        """
        layers = (*self.hidden, self.output)
        return [
            *(layer.weight for layer in layers),
            *(layer.bias for layer in layers),
            self.max_logvar,
            self.min_logvar,
        ]

    # -- computation ------------------------------------------------------------------------------

    def preprocess(self, x_raw: Tensor) -> Tensor:
        """Map raw inputs to the networks' inputs: ``input_transform`` (if set), then z-scoring.

        Args:
            x_raw: Raw inputs, shape ``[..., raw_dim]``.

        Returns:
            Normalised float32 inputs, shape ``[..., in_dim]``.
        """
        x = x_raw if self._input_transform is None else self._input_transform(x_raw)
        if x.shape[-1:] != (self.in_dim,):
            given = "inputs" if self._input_transform is None else "transformed inputs"
            raise ValueError(
                f"{given} of shape {tuple(x.shape)}: this ensemble takes {self.in_dim} per row"
            )
        return self.normalizer.normalize(x)

    def _expand(self, x: Tensor, members: Tensor | None) -> Tensor:
        count = self.ensemble_size if members is None else int(members.shape[0])
        if x.dim() == 2:
            return x.unsqueeze(0).expand(count, *x.shape)
        if x.dim() != 3 or x.shape[0] != count:
            raise ValueError(f"expected inputs [N, in] or [{count}, N, in], got {tuple(x.shape)}")
        return x

    def trunk(self, x: Tensor, members: Tensor | None = None) -> Tensor:
        """Hidden features of the last hidden layer (the representation AMPO aligns).

        Args:
            x: Normalised inputs ``[B, N, in]`` (or ``[N, in]`` shared by all members).
            members: Optional 1-D long tensor selecting members; ``x`` then has that many slices.

        Returns:
            Features of shape ``[B', N, hidden_sizes[-1]]``.
        """
        h = self._expand(x, members)
        for layer in self.hidden:
            h = self._activation(layer(h, members))
        return h

    def forward(self, x: Tensor, members: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Means and soft-clamped log-variances of every (or the selected) member.

        Args:
            x: Normalised inputs ``[B, N, in]`` (or ``[N, in]`` shared by all members).
            members: Optional 1-D long tensor selecting members; ``x`` then has that many slices.

        Returns:
            ``(mean, logvar)``, each of shape ``[B', N, out_dim]``.
        """
        out = self.output(self.trunk(x, members), members)
        mean, raw_logvar = out.split(self.out_dim, dim=-1)
        max_lv: Tensor = self.max_logvar
        min_lv: Tensor = self.min_logvar
        if members is not None:
            max_lv, min_lv = max_lv[members], min_lv[members]
        return mean, soft_clamp_logvar(raw_logvar, min_lv, max_lv)

    @torch.no_grad()
    def predict(
        self,
        x_raw: Tensor,
        mode: PredictMode = "ts1",
        member: int | None = None,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Predictive mean and variance for raw inputs, without sampling noise (no gradients).

        Modes (Section 5.2; Chua et al. 2018):
            * ``"ts1"``: every sample gets a random elite, drawn with ``generator``, a fresh draw
              on each call, so a rollout that calls this once per step re-draws the member at
              every step (TS1).
            * ``"member"``: member ``member`` for every sample.
            * ``"mean"``: the elites as one mixture: mean of the means, and variance = mean of
              the variances + (population) variance of the means.

        Args:
            x_raw: Raw inputs, shape ``[N, raw_dim]``.
            mode: One of ``"ts1"``, ``"member"``, ``"mean"``.
            member: The member index, required by ``"member"`` and rejected by the others.
            generator: Source of the TS1 draws (torch's global RNG if None).

        Returns:
            ``(mean, var)``, each ``[N, out_dim]`` float32, in the targets' units.

        Raises:
            ValueError: On an unknown mode, a missing, superfluous or out-of-range member, or
                inputs that are not 2-D.
        """
        if x_raw.dim() != 2:
            raise ValueError(f"predict expects inputs [N, in], got {tuple(x_raw.shape)}")
        if mode == "member":
            if member is None or not is_int(member) or not 0 <= member < self.ensemble_size:
                raise ValueError(
                    f"member={member!r}; accepted with mode='member': an int in "
                    f"[0, {self.ensemble_size})"
                )
        elif mode in ("ts1", "mean"):
            if member is not None:
                raise ValueError(f"member={member!r}; accepted with mode={mode!r}: None")
        else:
            raise ValueError(f"mode={mode!r}; accepted: 'ts1', 'member', 'mean'")
        x = self.preprocess(x_raw)
        device = self._elites.device
        n = x.shape[0]
        members = torch.tensor([member], device=device) if mode == "member" else self._elites
        choice = None
        if mode == "ts1":
            # Drawn for the whole batch at once, so the draw does not depend on the chunking.
            choice = torch.randint(self.num_elites, (n,), generator=generator, device=device)
        means, variances = [], []
        # Rows are independent, so chunking changes nothing but speed: [B, 1024, 200] float32
        # activations stay in cache, where [B, 100k, 200] ones (560 MB) make a CPU forward pass
        # 2x slower (benchmarks/results/ensemble_speed.md).
        for start in range(0, n, _PREDICT_CHUNK):
            stop = min(start + _PREDICT_CHUNK, n)
            # Only the elites are evaluated in "ts1" and "mean": the others never contribute.
            mean, logvar = self(x[start:stop], members)
            if mode == "member":
                means.append(mean[0])
                variances.append(logvar[0].exp())
            elif mode == "mean":
                means.append(mean.mean(dim=0))
                variances.append(logvar.exp().mean(dim=0) + mean.var(dim=0, unbiased=False))
            else:
                assert choice is not None
                rows = torch.arange(stop - start, device=device)
                pick = choice[start:stop]
                means.append(mean[pick, rows])
                variances.append(logvar[pick, rows].exp())
        if n == 0:
            empty = x.new_zeros(0, self.out_dim)
            return empty, empty.clone()
        return torch.cat(means), torch.cat(variances)
