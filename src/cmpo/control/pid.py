"""The PID law that turns the agent's gains into joint torques (paper Eq. 29, SPEC §2).

Pure functions on joint components: they run unchanged on Python floats and numpy arrays.
"""

from __future__ import annotations

from typing import Any


def trapezoid_integral(integral: Any, e_prev: Any, e: Any, dt: float, delta: float) -> Any:
    """Error integral ``I_t = I_{t-1} + dt·(δ e_{t-1} + (1 − δ) e_t)`` (Eq. 29, SPEC §2 reading).

    The printed Eq. 29 weights ``δ e(t−1) + (1−δ) e(t)`` without memory; SPEC §2 reads it as
    the trapezoidal integral with weight δ (0.5: the trapezoid rule).

    >>> trapezoid_integral(1.0, 2.0, 4.0, 0.1, 0.5)
    1.3
    """
    return integral + dt * (delta * e_prev + (1.0 - delta) * e)


def bumpless_integral(torque: Any, ki: Any, e_prev: Any, e: Any, dt: float, delta: float) -> Any:
    """Integral torque ``T_t = T_{t-1} + Ki_t·dt·(δ e_{t-1} + (1 − δ) e_t)`` (a reading of Eq. 29).

    The gain inside the integral: for constant ``Ki``, ``T_t = Ki·I_t`` of
    :func:`trapezoid_integral`, so a fixed-gain PID is unchanged; when ``Ki`` is scheduled, a
    new gain changes how fast ``T`` moves but never makes the torque jump, as ``Ki·I`` does
    (bumpless gain scheduling; docs/spec-notes.md §69).

    >>> bumpless_integral(1.0, 2.0, 2.0, 4.0, 0.1, 0.5)
    1.6
    """
    return torque + ki * dt * (delta * e_prev + (1.0 - delta) * e)


def literal_integral_term(e_prev: Any, e: Any, delta: float) -> Any:
    """The "integral" of Eq. 29 as printed: ``δ e(t−1) + (1 − δ) e(t)`` (no memory).

    >>> literal_integral_term(2.0, 4.0, 0.25)
    3.5
    """
    return delta * e_prev + (1.0 - delta) * e


def pid_torque(kp: Any, ki: Any, kd: Any, e: Any, integral: Any, e_dot: Any) -> Any:
    """PID torque ``τ = Kp∘e + Ki∘I + Kd∘ė`` of Eq. 29 with ``e = q_d − q`` (SPEC §2).

    >>> pid_torque(10.0, 2.0, 3.0, 0.5, 0.25, -1.0)
    2.5
    """
    return kp * e + ki * integral + kd * e_dot


def integration_frozen(tau_unclipped: Any, e: Any, tau_min: float, tau_max: float) -> Any:
    """Conditional-integration anti-windup test (SPEC §2).

    A joint's integral is frozen while its unclipped torque saturates in the direction of its
    error, i.e. while integrating would only push the torque further into the limit.

    >>> integration_frozen(70.0, 0.1, -60.0, 60.0), integration_frozen(70.0, -0.1, -60.0, 60.0)
    (True, False)
    """
    return ((tau_unclipped > tau_max) & (e > 0)) | ((tau_unclipped < tau_min) & (e < 0))


def saturate(
    tau: Any, tau_min: float, tau_max: float, minimum: Any = min, maximum: Any = max
) -> Any:
    """Torque saturation of Eq. 12: clip to ``[τ_min, τ_max]``.

    Pass ``np.minimum``/``np.maximum`` for arrays.

    >>> saturate(75.0, -60.0, 60.0), saturate(-75.0, -60.0, 60.0), saturate(3.0, -60.0, 60.0)
    (60.0, -60.0, 3.0)
    """
    return minimum(maximum(tau, tau_min), tau_max)
