"""Adam with ``torch.optim.Adam(fused=True)``'s arithmetic and less Python per step.

SAC takes three optimiser steps per gradient step, and on one CPU thread the Python around
``torch.optim.Adam.step`` (grad checks, state initialisation, grouping the tensors by device
and dtype, the profiler hook) costs about as much as the fused kernel itself. :class:`FusedAdam`
keeps a ``torch.optim.Adam(fused=True)`` as the holder of the state, so that state dicts and
checkpoints are unchanged, and after the first step calls the same kernel,
``torch._fused_adam_``, on cached lists of the parameters and their moments. The result is
bit-for-bit the optimiser's own (``tests/test_sac.py`` checks it against ``Adam.step``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from torch import Tensor

__all__ = ["FusedAdam"]

#: Options of a group that the lean step does not implement (all False for SAC's optimisers).
_UNSUPPORTED = ("amsgrad", "maximize", "capturable", "differentiable", "decoupled_weight_decay")


class FusedAdam:
    """``torch.optim.Adam(params, lr, fused=True)`` with a lean :meth:`step` (CPU, float32).

    Args:
        params: The parameters (one group).
        lr: Learning rate.

    Example:
        >>> w = torch.nn.Parameter(torch.ones(2))
        >>> opt = FusedAdam([w], lr=0.1)
        >>> (w ** 2).sum().backward(); opt.step()
        >>> w.detach()  # Adam's first step moves each weight by lr against its gradient's sign
        tensor([0.9000, 0.9000])
    """

    def __init__(self, params: Iterable[Tensor], lr: float) -> None:
        self.optimizer = torch.optim.Adam(params, lr=lr, fused=True)
        self._params: list[Tensor] = list(self.optimizer.param_groups[0]["params"])
        self._state: tuple[list[Tensor], list[Tensor], list[Tensor]] | None = None
        self._one = torch.ones((), dtype=torch.float32)
        self._steps_flat = torch.zeros(0)

    def _group(self) -> dict[str, Any]:
        """The one parameter group, read afresh (``load_state_dict`` replaces the dict)."""
        groups = self.optimizer.param_groups
        group = groups[0]
        if len(groups) != 1 or any(group.get(k, False) for k in _UNSUPPORTED):
            options = {k: group.get(k, False) for k in _UNSUPPORTED}
            raise ValueError(
                f"FusedAdam steps one plain Adam group; got {len(groups)} group(s), {options}"
            )
        return group

    def zero_grad(self) -> None:
        """Drop every gradient (``zero_grad(set_to_none=True)``)."""
        for p in self._params:
            p.grad = None

    def step(self) -> None:
        """One Adam step on every parameter that has a gradient."""
        grads = [p.grad for p in self._params]
        if self._state is None or any(g is None for g in grads):
            # The first step creates the state; a missing gradient takes torch's own path,
            # which skips that parameter. Both leave the cached tensors valid.
            self.optimizer.step()
            self._cache_state()
            return
        exp_avgs, exp_avg_sqs, steps = self._state
        group = self._group()
        beta1, beta2 = group["betas"]
        # One add on the shared counter storage (see _cache_state): torch._foreach_add_ runs
        # a per-tensor loop on CPU that wraps and casts the Python 1 for every parameter.
        self._steps_flat.add_(self._one)
        torch._fused_adam_(
            self._params,
            grads,  # type: ignore[arg-type]  # checked above: none is None
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            amsgrad=False,
            lr=float(group["lr"]),
            beta1=float(beta1),
            beta2=float(beta2),
            weight_decay=float(group["weight_decay"]),
            eps=float(group["eps"]),
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )

    def _cache_state(self) -> None:
        state = self.optimizer.state
        if not all(p in state for p in self._params):
            self._state = None  # some parameter has never had a gradient yet
            return
        # The step counters become views of one tensor, so that a step increments them all in
        # one operator. They stay the optimiser's state entries (same values, same dtype), so
        # state dicts and checkpoints are unchanged.
        self._steps_flat = torch.stack([state[p]["step"] for p in self._params])
        for i, p in enumerate(self._params):
            state[p]["step"] = self._steps_flat[i]
        self._state = (
            [state[p]["exp_avg"] for p in self._params],
            [state[p]["exp_avg_sq"] for p in self._params],
            [state[p]["step"] for p in self._params],
        )

    def state_dict(self) -> dict[str, Any]:
        """The wrapped optimiser's state dict (the same as a plain fused Adam's)."""
        return self.optimizer.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; the cached tensors are rebuilt at the next step."""
        self.optimizer.load_state_dict(state)
        self._state = None
