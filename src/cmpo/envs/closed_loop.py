"""One step of the closed loop, in the order of the paper's Fig. 3.

PID (Eq. 29) → saturation (Eq. 12) → disturbance → RK4 (Eq. 1) → reward (Eq. 27) →
divergence check.

Written once, on joint components, with the elementwise operations passed in as :class:`Ops`:
:data:`SCALAR_OPS` runs it on Python floats (the single env, where numpy's per-call overhead
would dominate a 2-joint step) and :data:`NUMPY_OPS` on arrays of N arms (the vector env). Both
envs therefore share one definition of the task's semantics.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from cmpo.control.pid import (
    bumpless_integral,
    integration_frozen,
    literal_integral_term,
    pid_torque,
    saturate,
    trapezoid_integral,
)
from cmpo.envs.config import TrackingConfig
from cmpo.envs.disturbance import joint_disturbance
from cmpo.envs.dynamics import (
    ArmCoefficients,
    arm_coefficients,
    cos_sin_array,
    cos_sin_scalar,
    rk4_step,
)
from cmpo.envs.reward import tracking_reward

F = Callable[..., Any]


@dataclass(frozen=True)
class Ops:
    """Elementwise operations for one backend (Python floats or numpy arrays)."""

    cos_sin: F
    tanh: F
    absolute: F
    minimum: F
    maximum: F
    where: F
    isfinite: F
    logical_not: F
    exp: F


def _scalar_where(cond: bool, x: Any, y: Any) -> Any:
    return x if cond else y


SCALAR_OPS = Ops(
    cos_sin_scalar,
    math.tanh,
    abs,
    min,
    max,
    _scalar_where,
    math.isfinite,
    operator.not_,
    math.exp,
)
NUMPY_OPS = Ops(
    cos_sin_array,
    np.tanh,
    np.abs,
    np.minimum,
    np.maximum,
    np.where,
    np.isfinite,
    np.logical_not,
    np.exp,
)


class LoopState(NamedTuple):
    """Closed-loop state at step ``k`` (components are floats or arrays of N arms)."""

    q1: Any
    q2: Any
    qd1: Any
    qd2: Any
    integral1: Any
    integral2: Any
    e_prev1: Any
    """Position error of the previous step, ``e_{k−1}`` (Eq. 29's memory)."""
    e_prev2: Any
    e1: Any
    """Position error ``e_k = q_d(t_k) − q_k``."""
    e2: Any
    ed1: Any
    """Velocity error ``ė_k = q̇_d(t_k) − q̇_k``."""
    ed2: Any
    step: Any
    """Step index ``k``; ``t_k = k·dt``."""
    key: Any
    """Disturbance key of the episode (drawn from the env's ``np_random`` at reset)."""


class StepOutput(NamedTuple):
    """What one step produces besides the next state."""

    reward: Any
    diverged: Any
    tau_unclipped1: Any
    tau_unclipped2: Any
    tau1: Any
    tau2: Any
    d1: Any
    d2: Any
    frozen1: Any
    frozen2: Any


@dataclass(frozen=True)
class LoopConstants:
    """Numbers of a :class:`TrackingConfig`, unpacked once for the hot loop."""

    arm: ArmCoefficients
    dt: float
    tau_min: float
    tau_max: float
    prob: float
    bound: float
    delta: float
    literal: bool
    bumpless: bool
    anti_windup: bool
    sigma: float
    varsigma: float
    reward_tail: float
    velocity_weight: tuple[tuple[float, float], tuple[float, float]]
    velocity_limit: float
    reward_lower_bound: float

    @classmethod
    def from_config(cls, config: TrackingConfig) -> LoopConstants:
        """Unpack a config, every number as a Python float.

        (A config may hold ints or numpy scalars; the torch kernel takes floats as constants.)
        """
        arm = config.arm
        (a11, a12), (a21, a22) = config.velocity_weight
        return cls(
            arm=ArmCoefficients(*(float(v) for v in arm_coefficients(arm.p(), arm.g))),
            dt=float(config.dt),
            tau_min=float(config.tau_min),
            tau_max=float(config.tau_max),
            prob=float(config.disturbance_prob),
            bound=float(config.disturbance_bound),
            delta=float(config.delta),
            literal=config.integral == "literal",
            bumpless=config.integral == "bumpless",
            anti_windup=bool(config.anti_windup),
            sigma=float(config.sigma),
            varsigma=float(config.varsigma),
            reward_tail=float(config.reward_tail),
            velocity_weight=((float(a11), float(a12)), (float(a21), float(a22))),
            velocity_limit=float(config.velocity_limit),
            reward_lower_bound=float(config.reward_lower_bound),
        )


def desired_table(config: TrackingConfig) -> np.ndarray:
    """``(steps + 1, 4)`` table of ``(q_d1, q_d2, q̇_d1, q̇_d2)`` at ``t_k = k·dt``.

    The desired trajectory depends only on ``k``; a table computed once serves every arm.
    """
    t = np.arange(config.episode_steps + 1) * config.dt
    qd = config.trajectory.position(t, np.sin)
    vd = config.trajectory.velocity(t, np.cos)
    return np.stack([*np.broadcast_arrays(*qd), *np.broadcast_arrays(*vd)], axis=1)


def tracking_error(desired: Any, actual: Any) -> Any:
    """A joint's tracking error ``e = q_d − q`` (or ``ė = q̇_d − q̇``): Eq. 4 with SPEC §2's sign.

    The paper's ``e₁ = x₁ − x_d`` would need negative gains in Eq. 29's ``Kp·e``. Floats or
    arrays (a pair of joints, rows of arms).

    >>> tracking_error(0.5, 0.2)
    0.3
    """
    return desired - actual


def observation_bounds(config: TrackingConfig) -> tuple[float, ...]:
    """Clip bounds of the observation: ``(position, velocity)``, then the integral's.

    With the integral observed, its bound and its unit (:attr:`TrackingConfig.integral_scale`)
    follow.
    """
    bounds = (config.position_bound, config.velocity_limit)
    if not config.observe_integral:
        return bounds
    return (*bounds, config.integral_bound, config.integral_scale)


def observation_rows(
    s: LoopState, desired: tuple[Any, Any, Any, Any], bounds: tuple[float, ...], ops: Ops
) -> tuple[Any, ...]:
    """The observation's entries (SPEC §1's order), each clipped to its ``bounds``.

    ``bounds`` is :func:`observation_bounds`: with a third and fourth entry, the PID's
    integral ``(I1, I2)`` in its unit follows the 8 entries of SPEC §2. ``desired`` is
    ``(q_d1, q_d2, q̇_d1, q̇_d2)`` at the state's step. (The single env builds the same
    vector from Python floats inline: it is its hot path.)
    """
    p, v = bounds[:2]
    qd_1, qd_2, vd_1, vd_2 = desired
    rows = (
        ops.minimum(ops.maximum(s.q1, -p), p),
        ops.minimum(ops.maximum(s.q2, -p), p),
        qd_1,
        qd_2,
        ops.minimum(ops.maximum(s.qd1, -v), v),
        ops.minimum(ops.maximum(s.qd2, -v), v),
        vd_1,
        vd_2,
    )
    if len(bounds) == 2:
        return rows
    i, unit = bounds[2], bounds[3]
    integral = (
        ops.minimum(ops.maximum(s.integral1 / unit, -i), i),
        ops.minimum(ops.maximum(s.integral2 / unit, -i), i),
    )
    return (*rows, *integral)


def pid_command(
    c: LoopConstants, s: LoopState, gains: tuple[Any, ...], ops: Ops
) -> tuple[Any, ...]:
    """Unclipped PID torque of Eq. 29 and the updated integral, with anti-windup (SPEC §2).

    The integral state is ``I`` (``Ki·I`` enters the torque), or the integral torque ``∫Ki·e``
    for the ``bumpless`` form (docs/spec-notes.md §69).

    Returns ``(tau_u1, tau_u2, integral1, integral2, frozen1, frozen2)``.
    """
    kp1, kp2, ki1, ki2, kd1, kd2 = gains
    if c.literal:
        i1 = literal_integral_term(s.e_prev1, s.e1, c.delta)
        i2 = literal_integral_term(s.e_prev2, s.e2, c.delta)
        tau1 = pid_torque(kp1, ki1, kd1, s.e1, i1, s.ed1)
        tau2 = pid_torque(kp2, ki2, kd2, s.e2, i2, s.ed2)
        # The printed formula has no integral state to wind up; keep the state unchanged.
        never = ops.absolute(s.e1) < 0  # all False, shaped like the errors
        return tau1, tau2, s.integral1, s.integral2, never, never
    if c.bumpless:
        # The state holds the integral torque ∫Ki·e: it enters with unit gain.
        i1 = bumpless_integral(s.integral1, ki1, s.e_prev1, s.e1, c.dt, c.delta)
        i2 = bumpless_integral(s.integral2, ki2, s.e_prev2, s.e2, c.dt, c.delta)
        ki1 = ki2 = 1.0
    else:
        i1 = trapezoid_integral(s.integral1, s.e_prev1, s.e1, c.dt, c.delta)
        i2 = trapezoid_integral(s.integral2, s.e_prev2, s.e2, c.dt, c.delta)
    tau1 = pid_torque(kp1, ki1, kd1, s.e1, i1, s.ed1)
    tau2 = pid_torque(kp2, ki2, kd2, s.e2, i2, s.ed2)
    if not c.anti_windup:
        never = ops.absolute(s.e1) < 0
        return tau1, tau2, i1, i2, never, never
    frozen1 = integration_frozen(tau1, s.e1, c.tau_min, c.tau_max)
    frozen2 = integration_frozen(tau2, s.e2, c.tau_min, c.tau_max)
    # A frozen joint keeps I_{t−1}; its torque is recomputed with it.
    i1 = ops.where(frozen1, s.integral1, i1)
    i2 = ops.where(frozen2, s.integral2, i2)
    tau1 = ops.where(frozen1, pid_torque(kp1, ki1, kd1, s.e1, i1, s.ed1), tau1)
    tau2 = ops.where(frozen2, pid_torque(kp2, ki2, kd2, s.e2, i2, s.ed2), tau2)
    return tau1, tau2, i1, i2, frozen1, frozen2


def plant_step(
    c: LoopConstants,
    s: LoopState,
    command: tuple[Any, ...],
    desired_next: tuple[Any, Any, Any, Any],
    ops: Ops,
    disturbance: tuple[Any, Any] | None = None,
) -> tuple[LoopState, StepOutput]:
    """Apply an unclipped torque command for one step and score the result.

    ``command`` is ``(tau_u1, tau_u2, integral1, integral2, frozen1, frozen2)`` as returned by
    :func:`pid_command` (a torque controller passes its own torque and the unchanged integral).
    ``desired_next`` is ``(q_d1, q_d2, q̇_d1, q̇_d2)`` at ``t_{k+1}``. The reward scores the
    state the action led to: ``r_k = r^e(e_{k+1}, ė_{k+1})``. ``disturbance`` is ``(d1, d2)``
    drawn beforehand by :func:`~cmpo.envs.disturbance.joint_disturbance` for ``(s.key,
    s.step)``, for a backend without 64-bit unsigned arithmetic (``None``: drawn here).
    """
    tau_u1, tau_u2, i1, i2, frozen1, frozen2 = command
    tau1 = saturate(tau_u1, c.tau_min, c.tau_max, ops.minimum, ops.maximum)
    tau2 = saturate(tau_u2, c.tau_min, c.tau_max, ops.minimum, ops.maximum)
    # The disturbance is external: added after the clip (SPEC §1).
    if disturbance is None:
        d1 = joint_disturbance(s.key, s.step, 0, c.prob, c.bound)
        d2 = joint_disturbance(s.key, s.step, 1, c.prob, c.bound)
    else:
        d1, d2 = disturbance
    q1, q2, qd1, qd2 = rk4_step(
        c.arm, s.q1, s.q2, s.qd1, s.qd2, tau1 + d1, tau2 + d2, c.dt, ops.cos_sin
    )
    qd_1, qd_2, vd_1, vd_2 = desired_next
    e1, e2 = tracking_error(qd_1, q1), tracking_error(qd_2, q2)
    ed1, ed2 = tracking_error(vd_1, qd1), tracking_error(vd_2, qd2)
    finite = ops.isfinite(q1) & ops.isfinite(q2) & ops.isfinite(qd1) & ops.isfinite(qd2)
    fast = (ops.absolute(qd1) > c.velocity_limit) | (ops.absolute(qd2) > c.velocity_limit)
    diverged = ops.logical_not(finite) | fast
    reward = tracking_reward(
        e1, e2, ed1, ed2, c.sigma, c.varsigma, c.velocity_weight, ops.tanh, ops.absolute,
        c.reward_tail,
    )  # fmt: skip
    reward = ops.where(diverged, c.reward_lower_bound, ops.maximum(reward, c.reward_lower_bound))
    state = LoopState(q1, q2, qd1, qd2, i1, i2, s.e1, s.e2, e1, e2, ed1, ed2, s.step + 1, s.key)
    out = StepOutput(reward, diverged, tau_u1, tau_u2, tau1, tau2, d1, d2, frozen1, frozen2)
    return state, out
