"""``cmpo/ManipulatorTracking-v0``: learned PID gain scheduling for an uncertain, saturated arm."""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cmpo.control.gains import log_scaled_gains
from cmpo.control.pid import saturate
from cmpo.envs.closed_loop import (
    SCALAR_OPS,
    LoopConstants,
    LoopState,
    StepOutput,
    desired_table,
    observation_bounds,
    observation_rows,
    pid_command,
    plant_step,
    tracking_error,
)
from cmpo.envs.config import TrackingConfig
from cmpo.envs.disturbance import joint_disturbance

OBS_LABELS = ("q1", "q2", "q_d1", "q_d2", "qdot1", "qdot2", "qdot_d1", "qdot_d2")
#: Slack for float32 rounding of actions at the box edge (e.g. a tanh output of 1.0000001).
ACTION_TOLERANCE = 1e-5
#: LoopState's fields from this index on (``step``, ``key``) are integers, the others floats.
_INT_FIELDS = LoopState._fields.index("step")


def _plain_loop(values: Any) -> list[float | int]:
    """A LoopState's values as plain numbers: floats, then the integer step and key."""
    return [int(v) if i >= _INT_FIELDS else float(v) for i, v in enumerate(values)]


def make_config(config: TrackingConfig | None, overrides: dict[str, Any]) -> TrackingConfig:
    """A config from an optional base and keyword overrides (``gymnasium.make`` kwargs)."""
    base = config if config is not None else TrackingConfig()
    if not isinstance(base, TrackingConfig):
        raise TypeError(f"config={config!r}: expected a TrackingConfig")
    unknown = sorted(set(overrides) - set(TrackingConfig.__dataclass_fields__))
    if unknown:
        raise TypeError(
            f"unknown env argument(s) {unknown}: expected fields of TrackingConfig "
            f"({', '.join(TrackingConfig.__dataclass_fields__)})"
        )
    return base.replace(**overrides) if overrides else base


def observation_space(config: TrackingConfig) -> spaces.Box:
    """Finite float32 box of ``s = (q, q_d, q̇, q̇_d)`` (Section 6.2), then ``I`` if observed."""
    p, v = config.position_bound, config.velocity_limit
    integral = [config.integral_bound] * 2 if config.observe_integral else []
    high = np.array([p, p, p, p, v, v, v, v, *integral], dtype=np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def gain_action_space() -> spaces.Box:
    """Box ``[−1, 1]⁶`` of the log-scaled gains ``(Kp1, Kp2, Ki1, Ki2, Kd1, Kd2)``."""
    return spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)


def check_actions(actions: np.ndarray) -> None:
    """Raise a clear error for a non-finite or out-of-box action (rows of a batch allowed)."""
    a = np.asarray(actions)
    if a.shape[-1:] != (6,):
        raise ValueError(f"action of shape {a.shape}: expected (..., 6) gains in [-1, 1]")
    bad = ~np.isfinite(a) | (np.abs(a) > 1.0 + ACTION_TOLERANCE)
    if np.any(bad):
        where = np.argwhere(bad)[0]
        index = tuple(int(i) for i in where)
        raise ValueError(
            f"action {a[index[:-1]].tolist()} has {float(a[index])!r} at index "
            f"{index if len(index) > 1 else index[0]}: expected finite values in [-1, 1] "
            "ordered (Kp1, Kp2, Ki1, Ki2, Kd1, Kd2)"
        )


def _as_floats(values: Any, what: str, expected: str, size: int = 6) -> list[float]:
    """``values`` as ``size`` Python floats (one env's action or torque), or a clear error.

    >>> _as_floats([0.5, 1], "torque command", "torques", size=2)
    [0.5, 1.0]
    >>> _as_floats(np.zeros((1, 6)), "action", "gains")
    Traceback (most recent call last):
    ...
    ValueError: action of shape (1, 6): expected shape (6,), gains
    """
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} {values!r}: expected {size} numbers, {expected}") from None
    if arr.shape != (size,):
        raise ValueError(f"{what} of shape {arr.shape}: expected shape ({size},), {expected}")
    return [float(v) for v in arr]


class ManipulatorTrackingEnv(gym.Env[np.ndarray, np.ndarray]):
    """Trajectory tracking of a 2-link arm whose PID gains are the action.

    ## Description
    A planar 2-link arm under gravity (paper Eq. 1, SPEC §1) must track ``q_d = (sin t, cos t)``
    from ``q(0) = (−0.5, −0.5)``. At every 10 ms control step the agent chooses the six gains of
    a PID controller (Eq. 29, with a trapezoidal integral and conditional-integration
    anti-windup, SPEC §2); the torque is clipped to ±60 N·m (Eq. 12) and a random external
    disturbance ``d ~ U(−2, 2)`` hits each joint with probability 0.75. The agent knows nothing
    of the dynamics; the physical parameters differ between the ``basic``, ``small-change`` and
    ``large-change`` variants.

    ## Action Space
    ``Box(-1, 1, (6,), float32)``: ``(Kp1, Kp2, Ki1, Ki2, Kd1, Kd2)`` mapped log-uniformly,
    ``K = lo·(hi/lo)^((a+1)/2)``, into Kp ∈ [10, 3000]×[5, 1500], Ki ∈ [1, 3000]×[1, 1500],
    Kd ∈ [20, 150]×[5, 35] (configurable). A non-finite or out-of-box action raises.

    ## Observation Space
    ``Box(float32, (8,))``: ``(q1, q2, q_d1, q_d2, q̇1, q̇2, q̇_d1, q̇_d2)`` with angles in
    ±``position_bound`` rad and velocities in ±``velocity_limit`` rad/s (clipped to the box).
    With ``observe_integral=True``, ``Box(float32, (10,))``: the PID's integral ``(I1, I2)``
    [rad·s] follows, or with ``integral="bumpless"`` the integral torque in units of 60 N·m
    (the plant's full state but for ``e_{k−1}``; not SPEC's observation).

    ## Rewards
    ``r = mean_j tanh(ς(σ − |e_j|)/2) − ėᵀAė`` with ``e = q_d − q`` after the step, σ = 0.35,
    ς = 2, A = 0 (SPEC §3): range (−1, 0.336], positive while both errors are below σ.

    ## Starting State
    ``q = q0 = (−0.5, −0.5)``, ``q̇ = qd0 = (0, 0)``, zero integral; ``reset(options=...)`` may
    set ``"q0"`` and ``"qd0"``. Each episode draws a new disturbance sequence from the seed.

    ## Episode End
    Truncation after ``duration`` seconds (50 s = 5000 steps for training; evaluation uses
    30 s). Termination only if the state diverges (non-finite or ``|q̇| > velocity_limit``):
    ``info["diverged"] = True`` and the reward's lower bound; the observation stays finite.

    ## Arguments
    ``gymnasium.make("cmpo/ManipulatorTracking-v0", variant="basic", disturbance_prob=0.75,
    duration=50.0, ...)`` takes any field of :class:`~cmpo.envs.config.TrackingConfig`, or
    ``config=TrackingConfig(...)`` plus overrides.

    ## Info
    ``t``, ``error`` (``e_{k+1}``), ``error_rate``, ``torque`` (applied, clipped),
    ``torque_unclipped``, ``disturbance``, ``gains`` (action order; NaN when a torque
    controller drove the step), ``saturated`` (per joint), ``integral_frozen`` (per joint),
    ``diverged``.

    ## Version History
    * v0: initial version (SPEC.md §1-3).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (Gymnasium's convention)

    def __init__(
        self, config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: this env renders nothing (None)")
        self.config = make_config(config, overrides)
        self._c = LoopConstants.from_config(self.config)
        self._desired: list[tuple[float, float, float, float]] = [
            (a, b, c, d) for a, b, c, d in desired_table(self.config).tolist()
        ]
        self._steps = self.config.episode_steps
        self.action_space = gain_action_space()
        self.observation_space = observation_space(self.config)
        ranges = self.config.gains
        # (lo, log(hi/lo)/2) per gain, as the vector env computes them.
        self._gain_range = (
            tuple(float(v) for v in ranges.low),
            tuple(float(v) for v in 0.5 * np.log(ranges.high / ranges.low)),
        )
        self._bounds = observation_bounds(self.config)
        self._state: LoopState | None = None
        self._done = True

    # ----------------------------------------------------------------- gym.Env API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``options`` may hold ``"q0"`` and ``"qd0"``."""
        super().reset(seed=seed)
        key = int(self.np_random.integers(0, 2**64, dtype=np.uint64))
        q0, qd0 = initial_state(self.config, options)
        qd_1, qd_2, vd_1, vd_2 = self._desired[0]
        e1, e2 = tracking_error(qd_1, q0[0]), tracking_error(qd_2, q0[1])
        # e_{−1} := e_0: the first trapezoid step integrates e_0 over dt.
        self._state = LoopState(
            q0[0],
            q0[1],
            qd0[0],
            qd0[1],
            0.0,
            0.0,
            e1,
            e2,
            e1,
            e2,
            tracking_error(vd_1, qd0[0]),
            tracking_error(vd_2, qd0[1]),
            0,
            key,
        )
        self._done = False
        return self._observation(self._state), {"t": 0.0}

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply the gains ``action`` for one control step."""
        s = self._require_state()
        if isinstance(action, np.ndarray) and action.shape == (6,):
            a = action.tolist()
        else:
            a = _as_floats(action, "action", "gains in [-1, 1] (a batch: the vector env)")
        if not all(math.isfinite(v) and abs(v) <= 1 + ACTION_TOLERANCE for v in a):
            check_actions(np.asarray(a, dtype=np.float64))
        low, half_log_ratio = self._gain_range
        gains = tuple(
            log_scaled_gains(a[i], low[i], half_log_ratio[i], SCALAR_OPS) for i in range(6)
        )
        return self._advance(s, pid_command(self._c, s, gains, SCALAR_OPS), gains)

    def step_torque(
        self, torque: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply a torque command directly (model-based controllers such as sliding mode).

        The command is clipped and disturbed exactly as the PID's torque; the PID's integral
        is left unchanged and ``info["gains"]`` is NaN.
        """
        s = self._require_state()
        t1, t2 = _as_floats(torque, "torque command", "torques [N·m], one per joint", size=2)
        if not (math.isfinite(t1) and math.isfinite(t2)):
            raise ValueError(f"torque command {[t1, t2]}: expected two finite numbers [N·m]")
        nan = (math.nan,) * 6
        return self._advance(s, (t1, t2, s.integral1, s.integral2, False, False), nan)

    # ----------------------------------------------------------------- mid-episode state
    def get_state(self) -> dict[str, Any]:
        """The episode's state as plain data (JSON): the closed loop and the env's generator.

        :meth:`set_state` on an env of the same config continues the episode exactly, step for
        step (a checkpoint inside an episode, ``train.checkpoint_every_steps``).

        >>> env = ManipulatorTrackingEnv()
        >>> _ = env.reset(seed=0)
        >>> twin = ManipulatorTrackingEnv()
        >>> twin.set_state(env.get_state())
        >>> a = np.zeros(6, dtype=np.float32)
        >>> bool(np.array_equal(env.step(a)[0], twin.step(a)[0]))
        True
        """
        if self._state is None:
            raise RuntimeError("no episode to save: call reset() first")
        return {
            "loop": _plain_loop(self._state),
            "done": self._done,
            "np_random": self.np_random.bit_generator.state,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue the episode saved by :meth:`get_state` (instead of :meth:`reset`)."""
        loop = list(state["loop"])
        if len(loop) != len(LoopState._fields):
            raise ValueError(
                f"an env state with {len(loop)} loop values; expected {len(LoopState._fields)}"
                f" ({', '.join(LoopState._fields)})"
            )
        restored = LoopState(*_plain_loop(loop))
        if not 0 <= restored.step <= self._steps:
            raise ValueError(
                f"an env state at step {restored.step}; this env's episodes have"
                f" {self._steps} steps (a state of an env with another config?)"
            )
        self._state = restored
        self._done = bool(state["done"])
        self.np_random.bit_generator.state = state["np_random"]

    # ----------------------------------------------------------------- internals
    def _require_state(self) -> LoopState:
        if self._state is None or self._done:
            raise RuntimeError("the episode has ended (or never began): call reset() first")
        return self._state

    def _advance(
        self, s: LoopState, command: tuple[Any, ...], gains: tuple[float, ...]
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        try:
            new, out = plant_step(self._c, s, command, self._desired[s.step + 1], SCALAR_OPS)
        except (ValueError, OverflowError):  # math.cos(inf) and friends: the state blew up
            new, out = _blown_up(self._c, s, command)
        terminated = bool(out.diverged)
        truncated = not terminated and new.step >= self._steps
        self._done = terminated or truncated
        if not all(math.isfinite(v) for v in (new.q1, new.q2, new.qd1, new.qd2)):
            # No NaN leaves the env: report the last finite state (the episode is over).
            new = s._replace(step=new.step)
        self._state = new
        obs = self._observation(new)
        c = self._c
        info = {
            "t": new.step * c.dt,
            "error": np.array([new.e1, new.e2]),
            "error_rate": np.array([new.ed1, new.ed2]),
            "torque": np.array([out.tau1, out.tau2]),
            "torque_unclipped": np.array([out.tau_unclipped1, out.tau_unclipped2]),
            "disturbance": np.array([out.d1, out.d2]),
            "gains": np.array(gains),
            "saturated": np.array([out.tau1 != out.tau_unclipped1, out.tau2 != out.tau_unclipped2]),
            "integral_frozen": np.array([bool(out.frozen1), bool(out.frozen2)]),
            "diverged": terminated,
        }
        return obs, float(out.reward), terminated, truncated, info

    def _observation(self, s: LoopState) -> np.ndarray:
        if self.config.observe_integral:
            rows = observation_rows(s, self._desired[s.step], self._bounds, SCALAR_OPS)
            return np.array(rows, dtype=np.float32)
        p, v = self.config.position_bound, self.config.velocity_limit
        qd_1, qd_2, vd_1, vd_2 = self._desired[s.step]
        return np.array(
            [
                min(max(s.q1, -p), p),
                min(max(s.q2, -p), p),
                qd_1,
                qd_2,
                min(max(s.qd1, -v), v),
                min(max(s.qd2, -v), v),
                vd_1,
                vd_2,
            ],
            dtype=np.float32,
        )


def initial_state(
    config: TrackingConfig, options: dict[str, Any] | None
) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(q0, qd0)`` from the config, overridden by ``reset(options={"q0": .., "qd0": ..})``."""
    options = dict(options or {})
    options.pop("reset_mask", None)  # the vector env's partial-reset option
    unknown = sorted(set(options) - {"q0", "qd0"})
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}: expected 'q0' and/or 'qd0'")
    out = []
    for name in ("q0", "qd0"):
        value = np.asarray(options.get(name, getattr(config, name)), dtype=np.float64)
        if value.shape != (2,) or not np.all(np.isfinite(value)):
            raise ValueError(f"reset option {name}={value.tolist()}: expected two finite numbers")
        bound, what = (
            (config.position_bound, "position_bound")
            if name == "q0"
            else (config.velocity_limit, "velocity_limit")
        )
        if not np.all(np.abs(value) < bound):
            raise ValueError(
                f"reset option {name}={value.tolist()}: expected values within ±{what}={bound:g}"
            )
        out.append((float(value[0]), float(value[1])))
    return out[0], out[1]


def _blown_up(c: LoopConstants, s: LoopState, command: tuple[Any, ...]) -> tuple[LoopState, Any]:
    """The step's result when the integration itself failed: a diverged, non-finite state."""
    nan = math.nan
    tau_u1, tau_u2, _, _, f1, f2 = command
    tau1 = saturate(tau_u1, c.tau_min, c.tau_max)
    tau2 = saturate(tau_u2, c.tau_min, c.tau_max)
    new = s._replace(
        q1=nan, q2=nan, qd1=nan, qd2=nan, e1=nan, e2=nan, ed1=nan, ed2=nan, step=s.step + 1
    )
    d1 = joint_disturbance(s.key, s.step, 0, c.prob, c.bound)
    d2 = joint_disturbance(s.key, s.step, 1, c.prob, c.bound)
    out = StepOutput(c.reward_lower_bound, True, tau_u1, tau_u2, tau1, tau2, d1, d2, f1, f2)
    return new, out
