"""The vector env's closed-loop step fused into one CPU kernel by Inductor (opt-in).

numpy runs the step of :mod:`cmpo.envs.closed_loop` as ~350 separate passes over the N arms,
one per elementwise operation; at N = 4096 the passes cost more than the arithmetic
(BENCHMARKS.md). Here the *same* functions (:func:`~cmpo.control.gains.log_scaled_gains`,
:func:`~cmpo.envs.closed_loop.pid_command`, :func:`~cmpo.envs.closed_loop.plant_step` and
everything they call) run on torch tensors with :data:`TORCH_OPS`, and torch's compiler
(Inductor) compiles them once into one loop over the arms with vectorised trigonometry.

One piece is ported rather than shared: the disturbance's SplitMix64 needs unsigned 64-bit
arithmetic, which torch lacks, so :func:`joint_disturbance_int64` computes the same bits on
``int64`` (a test checks equality with :func:`~cmpo.envs.disturbance.joint_disturbance`).

Compiling needs a C++ compiler (Inductor's requirement) and takes ~20 s per env the first time
on the project's machine; Inductor caches the generated code on disk, so a rebuild takes ~4 s.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch
import torch._inductor
from torch.fx.experimental.proxy_tensor import make_fx

from cmpo.control.gains import log_scaled_gains
from cmpo.envs.closed_loop import (
    LoopConstants,
    LoopState,
    Ops,
    observation_rows,
    pid_command,
    plant_step,
)
from cmpo.envs.disturbance import GOLDEN_GAMMA, MIX1, MIX2, TWO_POW_M32


def _cos_sin(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.cos(x), torch.sin(x)


def _minimum(x: Any, y: Any) -> Any:
    return torch.minimum(x, y) if isinstance(y, torch.Tensor) else torch.clamp(x, max=float(y))


def _maximum(x: Any, y: Any) -> Any:
    return torch.maximum(x, y) if isinstance(y, torch.Tensor) else torch.clamp(x, min=float(y))


TORCH_OPS = Ops(
    _cos_sin,
    torch.tanh,
    torch.abs,
    _minimum,
    _maximum,
    torch.where,
    torch.isfinite,
    torch.logical_not,
    torch.exp,
)
"""The closed loop's elementwise operations on torch tensors (Python-float bounds allowed)."""


def _signed(c: int) -> int:
    return c - (1 << 64) if c >= 1 << 63 else c


def _shift_right(z: torch.Tensor, n: int) -> torch.Tensor:
    """Logical right shift of ``int64`` (``>>`` alone copies the sign bit)."""
    return (z >> n) & ((1 << (64 - n)) - 1)


def joint_disturbance_int64(
    key: torch.Tensor, step: torch.Tensor, joint: int, prob: float, bound: float
) -> torch.Tensor:
    """:func:`~cmpo.envs.disturbance.joint_disturbance` on ``int64`` tensors, bit for bit.

    ``key`` and ``step`` are the ``uint64`` values viewed as ``int64``. Two's-complement
    addition, multiplication and xor wrap like their unsigned versions, so only the constants
    (taken into the signed range) and the right shifts (made logical) change.
    """
    z = key + (2 * step + joint) * _signed(GOLDEN_GAMMA)
    z = (z ^ _shift_right(z, 30)) * _signed(MIX1)
    z = (z ^ _shift_right(z, 27)) * _signed(MIX2)
    h = z ^ _shift_right(z, 31)
    u_event = _shift_right(h, 32).to(torch.float64) * TWO_POW_M32
    u_value = (h & 0xFFFFFFFF).to(torch.float64) * TWO_POW_M32
    return (u_event < prob) * (bound * (2.0 * u_value - 1.0))


class KernelOutput(NamedTuple):
    """One compiled step's results as numpy arrays over the N arms (views of fresh arrays)."""

    state: np.ndarray
    """``(12, N)``: the float fields of the next :class:`LoopState`, in its order."""
    reward: np.ndarray
    diverged: np.ndarray
    error: np.ndarray
    """``(N, 2)`` position error ``e_{k+1}`` (not a view of ``state``)."""
    error_rate: np.ndarray
    torque: np.ndarray
    """``(N, 2)`` applied (clipped) torque."""
    torque_unclipped: np.ndarray
    disturbance: np.ndarray
    frozen: np.ndarray
    """``(N, 2)`` booleans: anti-windup froze the joint's integral."""
    gains: np.ndarray
    """``(N, 6)`` gains of the clipped actions."""
    observation: np.ndarray
    """``(N, 8)`` float32 observation of the next state (SPEC §1's order and clipping; ``(N, 10)``
    with the integral when ``bounds`` has its bound and unit, :func:`observation_bounds`)."""
    max_abs_action: float
    """Largest ``|a|`` over all arms (NaN if any is NaN), for the caller's validity check."""


def _step(
    c: LoopConstants,
    bounds: tuple[float, ...],
    last_step: int,
    x: torch.Tensor,
    actions: torch.Tensor,
    key: torch.Tensor,
    step: torch.Tensor,
    table: torch.Tensor,
    low: tuple[float, ...],
    half_log_ratio: tuple[float, ...],
) -> tuple[torch.Tensor, ...]:
    # One gain per column of the (N, 6) actions: computed inside the loop over arms.
    gains = [
        log_scaled_gains(actions[:, i], low[i], half_log_ratio[i], TORCH_OPS) for i in range(6)
    ]
    d1 = joint_disturbance_int64(key, step, 0, c.prob, c.bound)
    d2 = joint_disturbance_int64(key, step, 1, c.prob, c.bound)
    # Arms about to be autoreset are stepped too (and discarded): keep their index valid.
    desired = table[:, torch.clamp(step + 1, max=last_step)]
    s = LoopState._make([*x.unbind(0), 0, None])  # step and key are not used here
    command = pid_command(c, s, tuple(gains), TORCH_OPS)
    qd_1, qd_2, vd_1, vd_2 = desired.unbind(0)
    new, out = plant_step(c, s, command, (qd_1, qd_2, vd_1, vd_2), TORCH_OPS, disturbance=(d1, d2))
    rows = (
        *new[:12],
        out.reward,
        out.diverged.to(x.dtype),
        out.tau1,
        out.tau2,
        out.tau_unclipped1,
        out.tau_unclipped2,
        out.frozen1.to(x.dtype),
        out.frozen2.to(x.dtype),
        new.e1,
        new.e2,
        new.ed1,
        new.ed2,
        d1,
        d2,
        *gains,
    )
    obs = observation_rows(new, (qd_1, qd_2, vd_1, vd_2), bounds, TORCH_OPS)
    max_abs = actions.abs().amax()
    return torch.stack(rows), torch.stack(obs, dim=1).to(torch.float32), max_abs


class CompiledStep:
    """The closed-loop step of ``num_envs`` arms as one compiled kernel, called with numpy.

    ``table`` is the ``(4, steps + 1)`` desired trajectory; ``low`` and ``half_log_ratio`` the
    gain ranges' ``lo`` and ``log(hi/lo)/2`` as ``(6, 1)`` columns; ``bounds`` the
    observation's clip bounds (:func:`~cmpo.envs.closed_loop.observation_bounds`). Construction
    traces :func:`_step` into an FX graph (``make_fx``) and compiles it with Inductor
    (``torch._inductor.compile``, the entry point for graphs captured without Dynamo): the
    kernel then runs with no guard evaluation per call, ~140 µs less per step at N = 4096 than
    through ``torch.compile``. Raises ``RuntimeError`` naming what is missing if Inductor
    cannot build it (it needs a C++ compiler).
    """

    def __init__(
        self,
        num_envs: int,
        c: LoopConstants,
        table: np.ndarray,
        low: np.ndarray,
        half_log_ratio: np.ndarray,
        bounds: tuple[float, ...],
    ) -> None:
        self.num_envs = num_envs
        self._args = (num_envs, c, table, low, half_log_ratio, bounds)  # to rebuild on unpickling
        bounds = tuple(float(b) for b in bounds)
        last_step = table.shape[1] - 1
        desired = torch.from_numpy(np.array(table, dtype=np.float64))
        gains = (
            tuple(float(v) for v in np.ravel(low)),
            tuple(float(v) for v in np.ravel(half_log_ratio)),
        )

        def step(x: torch.Tensor, a: torch.Tensor, key: torch.Tensor, k: torch.Tensor) -> Any:
            return _step(c, bounds, last_step, x, a, key, k, desired, *gains)

        n, f64 = num_envs, torch.float64
        examples: list[Any] = [
            torch.zeros(12, n, dtype=f64),
            torch.zeros(n, 6, dtype=f64),
            torch.zeros(n, dtype=torch.int64),
            torch.zeros(n, dtype=torch.int64),
        ]
        graph = make_fx(step)(*examples)  # plain torch: a failure here is not the compiler's
        try:
            self._kernel = torch._inductor.compile(graph, examples)
        except Exception as error:  # Inductor's failures have many types; name them all
            raise RuntimeError(
                "kernel='compiled' could not build its Inductor kernel (it needs a working C++ "
                f"compiler; kernel='numpy' needs none): {error}"
            ) from error

    def __getstate__(self) -> dict[str, Any]:
        """Pickle the constructor's arguments: a compiled kernel cannot be pickled."""
        return {"args": self._args}

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild the kernel (a few seconds, from Inductor's disk cache) from the arguments."""
        self.__init__(*state["args"])  # type: ignore[misc]

    def __call__(
        self, x: np.ndarray, actions: np.ndarray, key: np.ndarray, step: np.ndarray
    ) -> KernelOutput:
        """Step the arms.

        ``x`` is the float state ``(12, N)``, ``actions`` float64 ``(N, 6)``, ``key`` and
        ``step`` the episodes' ``uint64`` keys and step indices ``(N,)``. (The kernel itself
        asserts its inputs' sizes and strides.)
        """
        result = self._kernel(
            torch.from_numpy(np.ascontiguousarray(x)),
            # (a read-only caller's array is copied: torch warns on every non-writable one)
            torch.from_numpy(np.require(actions, requirements=("C", "W"))),
            torch.from_numpy(key.view(np.int64)),
            torch.from_numpy(step.view(np.int64)),
        )
        rows, obs = result[0].numpy(), result[1].numpy()
        return KernelOutput(
            state=rows[:12],
            reward=rows[12],
            diverged=rows[13] != 0.0,
            torque=rows[14:16].T,
            torque_unclipped=rows[16:18].T,
            frozen=rows[18:20].T != 0.0,
            error=rows[20:22].T,
            error_rate=rows[22:24].T,
            disturbance=rows[24:26].T,
            gains=rows[26:32].T,
            observation=obs,
            max_abs_action=float(result[2]),
        )
