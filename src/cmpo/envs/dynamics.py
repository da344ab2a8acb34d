"""Rigid-body dynamics of the planar 2-link arm (paper Eqs. 1-3, SPEC §1).

``M(q) q̈ + C(q, q̇) q̇ + G(q) = τ + d`` with angles measured from the horizontal and the
lumped parameters ``p = (p1, ..., p5)`` of SPEC §1. Everything here is batched over leading
axes of numpy arrays: ``q`` and ``qd`` have shape ``(..., 2)``.

The hot kernels (:func:`arm_acceleration`, :func:`rk4_step`) are written once on the joint
components so that the same source runs on Python floats (the single env, where numpy's
per-call overhead would dominate) and on numpy arrays of any shape (the vector env and the
public :class:`TwoLinkArm` API). They take a ``cos_sin`` function as argument:
:func:`cos_sin_scalar` (``math``) or :func:`cos_sin_array` (numpy).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
CosSin = Callable[[Any], tuple[Any, Any]]

#: Parameters a model error may perturb (SPEC §1: masses, inertias, payload; never p).
PERTURBABLE_FIELDS = ("m1", "m2", "I1", "I2", "payload")


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the 2-link arm (SPEC §1).

    Attributes:
        m1: Mass of link 1 [kg].
        m2: Mass of link 2 [kg].
        l1: Length of link 1 [m].
        l2: Length of link 2 [m].
        lc1: Distance from joint 1 to the centre of mass of link 1 [m].
        lc2: Distance from joint 2 to the centre of mass of link 2 [m].
        I1: Inertia of link 1 about its centre of mass [kg m²].
        I2: Inertia of link 2 about its centre of mass [kg m²].
        g: Gravitational acceleration [m/s²].
        payload: Point mass at the tip of link 2 [kg].

    >>> [round(v, 6) for v in ArmParams(2.6, 1.74, 1.0, 1.0, 0.5, 0.5, 0.51, 0.325).p()]
    [2.9, 0.76, 0.87, 3.04, 0.87]
    """

    m1: float
    m2: float
    l1: float
    l2: float
    lc1: float
    lc2: float
    I1: float
    I2: float
    g: float = 9.8
    payload: float = 0.0

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
            ):
                raise ValueError(f"ArmParams.{field.name}={value!r}: expected a finite number")
        for name in ("m1", "m2", "l1", "l2"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ArmParams.{name}={getattr(self, name)!r}: expected > 0")
        for name in ("lc1", "lc2", "I1", "I2", "g", "payload"):
            if getattr(self, name) < 0:
                raise ValueError(f"ArmParams.{name}={getattr(self, name)!r}: expected >= 0")

    def p(self) -> tuple[float, float, float, float, float]:
        """Lumped parameters ``(p1, ..., p5)`` of SPEC §1, payload included."""
        m1, m2, l1, l2, lc1, lc2 = self.m1, self.m2, self.l1, self.l2, self.lc1, self.lc2
        mp = self.payload
        return (
            m1 * lc1**2 + m2 * l1**2 + self.I1 + mp * l1**2,
            m2 * lc2**2 + self.I2 + mp * l2**2,
            m2 * l1 * lc2 + mp * l1 * l2,
            m1 * lc1 + m2 * l1 + mp * l1,
            m2 * lc2 + mp * l2,
        )


def model_error(params: ArmParams, error: float, signs: ArrayLike | None = None) -> ArmParams:
    """Perturb the physical parameters that a model can get wrong (SPEC §1, Eq. 2).

    Each of ``m1, m2, I1, I2, payload`` is scaled by ``1 + error * sign``. With ``signs=None``
    every sign is ``+1``: the model overestimates all masses and inertias by ``error``, which
    is reproducible and keeps ``M`` positive definite for any ``error > -1``.

    Args:
        params: The true (nominal) parameters.
        error: Relative model error ε, e.g. ``0.2`` for 20 %.
        signs: Optional ``±1`` per field of :data:`PERTURBABLE_FIELDS`.

    Returns:
        The perturbed parameters.

    >>> model_error(ArmParams(2.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.1, 0.1), 0.5).m1
    3.0
    """
    if not math.isfinite(error) or error <= -1.0:
        raise ValueError(f"model error {error!r}: expected a finite number > -1")
    s = np.ones(len(PERTURBABLE_FIELDS)) if signs is None else np.asarray(signs, dtype=float)
    if s.shape != (len(PERTURBABLE_FIELDS),) or not np.all(np.isin(s, (-1.0, 1.0))):
        raise ValueError(f"signs={signs!r}: expected {len(PERTURBABLE_FIELDS)} values of ±1")
    changes = {
        name: getattr(params, name) * (1.0 + error * float(sign))
        for name, sign in zip(PERTURBABLE_FIELDS, s, strict=True)
    }
    return dataclasses.replace(params, **changes)


class ArmCoefficients(NamedTuple):
    """Constants of the equations of motion, computed once from ``p`` and ``g``."""

    p1: float
    p2: float
    p3: float
    gp4: float
    """``g·p4``."""
    gp5: float
    """``g·p5``."""
    p1p2: float
    """``p1·p2``: with ``p3²`` it gives ``det M = p1 p2 − (p3 cos q2)²``."""


def arm_coefficients(p: tuple[float, ...], g: float) -> ArmCoefficients:
    """Coefficients of :func:`arm_acceleration` for lumped parameters ``p`` and gravity ``g``."""
    p1, p2, p3, p4, p5 = p
    return ArmCoefficients(p1, p2, p3, g * p4, g * p5, p1 * p2)


def cos_sin_scalar(x: float) -> tuple[float, float]:
    """``(cos x, sin x)`` of a Python float."""
    return math.cos(x), math.sin(x)


def cos_sin_array(x: Any) -> tuple[Any, Any]:
    """``(cos x, sin x)`` of an array from one ``tan(x/2)``.

    numpy's float64 ``tan`` is vectorised and its ``cos``/``sin`` are not: on this project's
    machine one ``tan`` and eight arithmetic passes cost less than half of ``cos`` plus ``sin``
    (BENCHMARKS.md), with errors of an ulp or two (``|x/2|`` never reaches π/2 exactly in floating
    point, so ``t`` stays finite).

    >>> c, s = cos_sin_array(np.array([0.0, 1.0, -3.0]))
    >>> bool(np.allclose(c, np.cos([0.0, 1.0, -3.0])) and np.allclose(s, np.sin([0.0, 1.0, -3.0])))
    True
    """
    t = np.tan(0.5 * x)
    t2 = t * t
    inv = 1.0 / (1.0 + t2)
    return (1.0 - t2) * inv, (t + t) * inv


def arm_acceleration(
    k: ArmCoefficients,
    q1: Any,
    q2: Any,
    qd1: Any,
    qd2: Any,
    u1: Any,
    u2: Any,
    cos_sin: CosSin = cos_sin_scalar,
) -> tuple[Any, Any]:
    """Joint accelerations ``q̈ = M⁻¹(u − C q̇ − G)`` of Eq. 1 on joint components.

    Works on Python floats (:func:`cos_sin_scalar`) and arrays (:func:`cos_sin_array`);
    ``u = τ + d`` is the total generalised force. ``M`` is inverted in closed form; the
    expressions are arranged for few array operations (this is the simulator's hot loop).
    """
    c1, s1 = cos_sin(q1)
    c2, s2 = cos_sin(q2)
    p3c2 = k.p3 * c2
    m12 = p3c2 + k.p2
    m11 = m12 + (p3c2 + k.p1)
    h = k.p3 * s2
    g2 = k.gp5 * (c1 * c2 - s1 * s2)  # g·p5·cos(q1 + q2)
    # r = u − C q̇ − G, with C and G of SPEC §1 multiplied out.
    r1 = u1 + (h * qd2) * (qd1 + qd1 + qd2) - (k.gp4 * c1 + g2)
    r2 = u2 - (h * qd1) * qd1 - g2
    inv_det = 1.0 / (k.p1p2 - p3c2 * p3c2)
    return (k.p2 * r1 - m12 * r2) * inv_det, (m11 * r2 - m12 * r1) * inv_det


def rk4_step(
    k: ArmCoefficients,
    q1: Any,
    q2: Any,
    qd1: Any,
    qd2: Any,
    u1: Any,
    u2: Any,
    dt: float,
    cos_sin: CosSin = cos_sin_scalar,
) -> tuple[Any, Any, Any, Any]:
    """One classic RK4 step of Eq. 1 with the generalised force ``u`` held over the step."""
    h = 0.5 * dt
    a1, b1 = arm_acceleration(k, q1, q2, qd1, qd2, u1, u2, cos_sin)
    v1, w1 = qd1 + h * a1, qd2 + h * b1
    a2, b2 = arm_acceleration(k, q1 + h * qd1, q2 + h * qd2, v1, w1, u1, u2, cos_sin)
    v2, w2 = qd1 + h * a2, qd2 + h * b2
    a3, b3 = arm_acceleration(k, q1 + h * v1, q2 + h * w1, v2, w2, u1, u2, cos_sin)
    v3, w3 = qd1 + dt * a3, qd2 + dt * b3
    a4, b4 = arm_acceleration(k, q1 + dt * v2, q2 + dt * w2, v3, w3, u1, u2, cos_sin)
    sixth = dt / 6.0
    return (
        q1 + sixth * (qd1 + v3 + 2.0 * (v1 + v2)),
        q2 + sixth * (qd2 + w3 + 2.0 * (w1 + w2)),
        qd1 + sixth * (a1 + a4 + 2.0 * (a2 + a3)),
        qd2 + sixth * (b1 + b4 + 2.0 * (b2 + b3)),
    )


def _pair(x: ArrayLike, name: str) -> Array:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 2:
        raise ValueError(f"{name} has shape {a.shape}: expected (..., 2)")
    return a


class TwoLinkArm:
    """The arm's dynamics, batched over leading axes (SPEC §1, §9).

    >>> from cmpo.envs.presets import arm_params
    >>> arm = TwoLinkArm(arm_params("basic"))
    >>> arm.mass_matrix(np.zeros(2)).round(3).tolist()
    [[5.4, 1.63], [1.63, 0.76]]
    """

    def __init__(self, params: ArmParams) -> None:
        self.params = params
        self.p = params.p()
        self.g = params.g
        self.coefficients = arm_coefficients(self.p, self.g)

    def mass_matrix(self, q: ArrayLike) -> Array:
        """Inertia matrix ``M(q)`` of Eq. 1 (SPEC §1), shape ``(..., 2, 2)``."""
        q = _pair(q, "q")
        p1, p2, p3, _, _ = self.p
        c2 = np.cos(q[..., 1])
        m12 = p2 + p3 * c2
        row1 = np.stack([p1 + p2 + 2.0 * p3 * c2, m12], axis=-1)
        row2 = np.stack([m12, np.full_like(c2, p2)], axis=-1)
        return np.stack([row1, row2], axis=-2)

    def coriolis(self, q: ArrayLike, qd: ArrayLike) -> Array:
        """Centrifugal-Coriolis matrix ``C(q, q̇)`` of Eq. 1 (SPEC §1), shape ``(..., 2, 2)``."""
        q, qd = _pair(q, "q"), _pair(qd, "qd")
        h = self.p[2] * np.sin(q[..., 1])
        row1 = np.stack([-h * qd[..., 1], -h * (qd[..., 0] + qd[..., 1])], axis=-1)
        row2 = np.stack([h * qd[..., 0], np.zeros_like(h)], axis=-1)
        return np.stack([row1, row2], axis=-2)

    def gravity(self, q: ArrayLike) -> Array:
        """Gravity torque ``G(q) = ∇V(q)`` of Eq. 1 (SPEC §1), shape ``(..., 2)``."""
        q = _pair(q, "q")
        _, _, _, p4, p5 = self.p
        c12 = np.cos(q[..., 0] + q[..., 1])
        return self.g * np.stack([p4 * np.cos(q[..., 0]) + p5 * c12, p5 * c12], axis=-1)

    def potential(self, q: ArrayLike) -> Array:
        """Potential energy ``V = g (p4 sin q1 + p5 sin(q1 + q2))``."""
        q = _pair(q, "q")
        _, _, _, p4, p5 = self.p
        return self.g * (p4 * np.sin(q[..., 0]) + p5 * np.sin(q[..., 0] + q[..., 1]))

    def energy(self, q: ArrayLike, qd: ArrayLike) -> Array:
        """Total energy ``½ q̇ᵀ M q̇ + V``."""
        qd = _pair(qd, "qd")
        kinetic = 0.5 * np.einsum("...i,...ij,...j->...", qd, self.mass_matrix(q), qd)
        return kinetic + self.potential(q)

    def forward_dynamics(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike) -> Array:
        """Accelerations ``q̈ = M⁻¹(τ − C q̇ − G)``; pass ``τ + d`` to include a disturbance."""
        q, qd, tau = _pair(q, "q"), _pair(qd, "qd"), _pair(tau, "tau")
        a, b = arm_acceleration(
            self.coefficients,
            q[..., 0],
            q[..., 1],
            qd[..., 0],
            qd[..., 1],
            tau[..., 0],
            tau[..., 1],
            cos_sin_array,
        )
        return np.stack(np.broadcast_arrays(a, b), axis=-1)

    def step(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike, dt: float) -> tuple[Array, Array]:
        """Advance ``(q, q̇)`` by ``dt`` with classic RK4, ``τ`` held over the step."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r}: expected a finite step > 0 seconds")
        q, qd, tau = _pair(q, "q"), _pair(qd, "qd"), _pair(tau, "tau")
        q1, q2, v1, v2 = rk4_step(
            self.coefficients,
            q[..., 0],
            q[..., 1],
            qd[..., 0],
            qd[..., 1],
            tau[..., 0],
            tau[..., 1],
            dt,
            cos_sin_array,
        )
        q_next = np.stack(np.broadcast_arrays(q1, q2), axis=-1)
        return q_next, np.stack(np.broadcast_arrays(v1, v2), axis=-1)
