"""Configuration of the tracking task (SPEC §1-3), a frozen dataclass validated on creation."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

from cmpo.control.gains import GainRanges
from cmpo.envs.dynamics import ArmParams
from cmpo.envs.presets import arm_params
from cmpo.envs.reward import SPEC_SIGMA, SPEC_VARSIGMA
from cmpo.envs.trajectory import SinusoidTrajectory

TRAINING_DURATION = 50.0
"""Seconds of one training episode (5000 steps, Section 7.1)."""
BUMPLESS_TORQUE_UNIT = 60.0
"""Unit [N·m] of the observed bumpless integral torque: SPEC §1's actuator limit."""
EVALUATION_DURATION = 30.0
"""Seconds of the evaluation "checkpoint simulation" (3000 steps, Section 7.1)."""

MAX_EPISODE_STEPS = 1_000_000
"""The longest episode accepted, in steps (2.8 h at dt = 10 ms; the paper's are 30-50 s)."""


@dataclass(frozen=True)
class TrackingConfig:
    """Everything that defines one tracking task; defaults are SPEC §1-3's.

    Attributes:
        variant: Arm variant (``basic``, ``small-change``, ``large-change``).
        params: Physical parameters overriding the variant's, e.g. your own arm.
        dt: Control and integration step [s].
        duration: Episode length [s]; the time limit truncates, never terminates.
        tau_min: Lower torque limit of Eq. 12 [N·m].
        tau_max: Upper torque limit of Eq. 12 [N·m].
        disturbance_prob: Probability ``p_d`` that a joint is disturbed at a step.
        disturbance_bound: Disturbance magnitude bound: ``d ~ U(−bound, bound)`` [N·m].
        q0: Initial joint angles [rad].
        qd0: Initial joint velocities [rad/s].
        trajectory: Desired trajectory.
        gains: Ranges of the log-scaled gain action.
        integral: ``trapezoid`` (SPEC §2's reading of Eq. 29), ``literal`` (as printed) or
            ``bumpless`` (the integral of ``Ki·e``: the same for constant gains, no torque jump
            when ``Ki`` changes; docs/spec-notes.md §69).
        delta: Weight δ of the previous error in Eq. 29.
        anti_windup: Conditional integration (freeze a saturating joint's integral).
        sigma: Reward threshold σ of Eq. 27 [rad].
        varsigma: Reward sensitivity ς of Eq. 27 [1/rad].
        reward_tail: Weight ``w`` in [0, 1] of a gentle second position term with SPEC's
            σ = 0.35, ς = 2 (:func:`cmpo.envs.reward.tracking_reward`'s ``tail``; 0, SPEC's
            reward, by default; docs/spec-notes.md §70).
        velocity_weight: Matrix ``A`` of Eq. 27's velocity term.
        velocity_limit: ``|q̇|`` above which the state counts as diverged [rad/s].
        position_bound: Bound of the angles in the observation box [rad].
        observe_integral: Append the PID's integral ``(I1, I2)`` [rad·s] to the observation
            (10 entries instead of SPEC §2's 8; off by default, docs/spec-notes.md §68); the
            bumpless integral torque is observed in units of 60 N·m.
    """

    variant: str = "basic"
    params: ArmParams | None = None
    dt: float = 0.01
    duration: float = TRAINING_DURATION
    tau_min: float = -60.0
    tau_max: float = 60.0
    disturbance_prob: float = 0.75
    disturbance_bound: float = 2.0
    q0: tuple[float, float] = (-0.5, -0.5)
    qd0: tuple[float, float] = (0.0, 0.0)
    trajectory: SinusoidTrajectory = field(default_factory=SinusoidTrajectory)
    gains: GainRanges = field(default_factory=GainRanges)
    integral: Literal["trapezoid", "literal", "bumpless"] = "trapezoid"
    delta: float = 0.5
    anti_windup: bool = True
    sigma: float = SPEC_SIGMA
    varsigma: float = SPEC_VARSIGMA
    reward_tail: float = 0.0
    velocity_weight: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    velocity_limit: float = 50.0
    position_bound: float = 32.0
    observe_integral: bool = False

    def __post_init__(self) -> None:
        if self.params is None:
            arm_params(self.variant)  # raises on an unknown variant
        elif not isinstance(self.params, ArmParams):
            raise ValueError(f"params={self.params!r}: expected an ArmParams")
        _positive(self, "dt", "duration", "disturbance_bound", "varsigma", "sigma")
        _positive(self, "velocity_limit", "position_bound")
        if self.duration < self.dt:
            raise ValueError(
                f"duration={self.duration!r}: expected at least one step of dt={self.dt!r} s"
            )
        if self.duration / self.dt > MAX_EPISODE_STEPS:
            raise ValueError(
                f"duration={self.duration!r} with dt={self.dt!r} is {self.duration / self.dt:.3g} "
                f"steps: accepted at most {MAX_EPISODE_STEPS:,} steps per episode (the desired "
                "trajectory and an evaluation's trajectory.csv hold one row per step)"
            )
        for name, kind in (("trajectory", SinusoidTrajectory), ("gains", GainRanges)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(
                    f"{name}={getattr(self, name)!r}: expected a {kind.__name__} "
                    f"(from {kind.__module__})"
                )
        if not isinstance(self.anti_windup, bool):
            raise ValueError(f"anti_windup={self.anti_windup!r}: expected True or False")
        if not (math.isfinite(self.tau_min) and math.isfinite(self.tau_max)):
            raise ValueError(f"torque limits ({self.tau_min!r}, {self.tau_max!r}): expected finite")
        if not self.tau_min < self.tau_max:
            raise ValueError(
                f"torque limits ({self.tau_min!r}, {self.tau_max!r}): expected tau_min < tau_max"
            )
        if not (isinstance(self.disturbance_prob, int | float) and 0 <= self.disturbance_prob <= 1):
            raise ValueError(f"disturbance_prob={self.disturbance_prob!r}: expected in [0, 1]")
        if not isinstance(self.observe_integral, bool):
            raise ValueError(f"observe_integral={self.observe_integral!r}: expected True or False")
        if self.observe_integral and self.integral == "literal":
            raise ValueError(
                "observe_integral=True with integral='literal': the printed formula keeps no "
                "integral to observe (expected 'trapezoid' or 'bumpless')"
            )
        if self.integral not in ("trapezoid", "literal", "bumpless"):
            raise ValueError(
                f"integral={self.integral!r}: expected 'trapezoid', 'literal' or 'bumpless'"
            )
        tail = self.reward_tail
        if isinstance(tail, bool) or not (isinstance(tail, int | float) and 0 <= tail <= 1):
            raise ValueError(f"reward_tail={tail!r}: expected a number in [0, 1]")
        if not 0 <= self.delta <= 1:
            raise ValueError(f"delta={self.delta!r}: expected in [0, 1]")
        for name in ("q0", "qd0"):
            value = getattr(self, name)
            if len(value) != 2 or not all(math.isfinite(v) for v in value):
                raise ValueError(f"{name}={value!r}: expected two finite numbers")
        a = self.velocity_weight
        flat = [v for row in a for v in row]
        if len(a) != 2 or len(flat) != 4 or not all(math.isfinite(v) for v in flat):
            raise ValueError(f"velocity_weight={a!r}: expected a finite 2x2 matrix")
        # Positive semi-definite (Eq. 27): symmetric part with non-negative eigenvalues.
        s11, s22, s12 = a[0][0], a[1][1], 0.5 * (a[0][1] + a[1][0])
        if s11 < 0 or s22 < 0 or s11 * s22 - s12 * s12 < -1e-12:
            raise ValueError(f"velocity_weight={a!r}: expected positive semi-definite")
        # The task inside the observation box and the divergence limits: a reference or start
        # state beyond them would be clipped in the observation, or end every episode at once.
        traj = self.trajectory
        reach = max(abs(o) + abs(r) for o, r in zip(traj.offset, traj.amplitude, strict=True))
        if not reach < self.position_bound:
            raise ValueError(
                f"trajectory reaches |q_d| = {reach:g} rad (offset + amplitude): expected below "
                f"position_bound={self.position_bound:g}, the observation's angle bound"
            )
        if not traj.max_speed() < self.velocity_limit:
            raise ValueError(
                f"trajectory reaches |q̇_d| = {traj.max_speed():g} rad/s (amplitude · frequency): "
                f"expected below velocity_limit={self.velocity_limit:g}, where an episode diverges"
            )
        if not max(abs(v) for v in self.q0) < self.position_bound:
            raise ValueError(
                f"q0={self.q0!r}: expected angles within ±position_bound={self.position_bound:g}"
            )
        if not max(abs(v) for v in self.qd0) < self.velocity_limit:
            raise ValueError(
                f"qd0={self.qd0!r}: expected speeds below velocity_limit={self.velocity_limit:g}"
            )

    @property
    def arm(self) -> ArmParams:
        """The physical parameters in force (``params`` or the variant's)."""
        return self.params if self.params is not None else arm_params(self.variant)

    @property
    def episode_steps(self) -> int:
        """Number of steps of one episode, ``round(duration / dt)``."""
        return max(1, round(self.duration / self.dt))

    @property
    def integral_scale(self) -> float:
        """Unit of the observed integral: 1 rad·s for ``I``, 60 N·m for the bumpless torque.

        The bumpless integral torque is observed as a share of SPEC's actuator limit, an input
        of order 1. The unit is a constant, not this plant's ``tau_max``: an agent's input
        must mean the same on any plant it is evaluated on.
        """
        return BUMPLESS_TORQUE_UNIT if self.integral == "bumpless" else 1.0

    @property
    def integral_bound(self) -> float:
        """Bound of the observed integral (in :attr:`integral_scale`): ``100 · position_bound``.

        The same for training and evaluation episodes (one observation box for both); an
        error at the angle bound for 100 s does not occur before the velocity limit ends the
        episode, and the observation clips to it all the same.
        """
        return 100.0 * self.position_bound

    @property
    def reward_lower_bound(self) -> float:
        """The reward's lower bound; a diverged step gets it (SPEC §1)."""
        a = self.velocity_weight
        # |ė| ≤ velocity_limit + max desired speed per joint while not diverged.
        speed = self.velocity_limit + self.trajectory.max_speed()
        weight = sum(abs(v) for row in a for v in row)
        # Without a velocity term the bound is -1 for any limit (inf · 0 would give NaN).
        return -1.0 if weight == 0 else -1.0 - speed * speed * weight

    def replace(self, **changes: object) -> TrackingConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def started_on_trajectory(self) -> TrackingConfig:
        """A copy whose episodes start on the desired trajectory (no start-up transient).

        ``q(0) = q_d(0)``, ``q̇(0) = q̇_d(0)``; docs/spec-notes.md §77.
        """
        (q1, q2), (v1, v2) = self.trajectory.position(0.0), self.trajectory.velocity(0.0)
        return self.replace(q0=(float(q1), float(q2)), qd0=(float(v1), float(v2)))


def _positive(config: TrackingConfig, *names: str) -> None:
    for name in names:
        value = getattr(config, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name}={value!r}: expected a finite number > 0")
