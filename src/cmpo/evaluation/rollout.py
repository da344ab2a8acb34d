"""Run a controller on the tracking env for one episode and record everything."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from cmpo.envs.config import TrackingConfig
from cmpo.envs.tracking_env import ManipulatorTrackingEnv


class Controller(Protocol):
    """What evaluation needs of a controller.

    ``mode == "gains"``: ``act`` returns an action in ``[−1, 1]⁶`` (PID gains, like the agent);
    ``mode == "torque"``: ``act`` returns a torque command (a model-based controller).
    A controller may carry ``loop_options``: the :class:`TrackingConfig` fields of the loop it
    was trained in that :func:`rollout` must keep (the PID's integral form, whether the
    integral is observed); any other gets SPEC's 8-entry observation.
    """

    name: str
    mode: Literal["gains", "torque"] | str

    def reset(self) -> None:
        """Forget any episode state."""

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[np.floating]:
        """The action or torque for observation ``obs`` at time ``t``."""
        ...


class ControllerWrapper:
    """A controller around another: its name, mode and run folder, and ``reset`` passed on.

    Subclasses change ``act`` (and extend ``reset`` when they keep state of their own).
    """

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.name = controller.name
        self.mode = controller.mode
        self.run = getattr(controller, "run", None)  # a trained agent's run folder, if any
        self.loop_options = loop_options(controller)
        # The reference the inner controller follows, if it has its own (rollout checks it).
        self.trajectory = getattr(controller, "trajectory", None)

    def reset(self) -> None:
        """Reset the inner controller."""
        self.controller.reset()

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[np.floating]:
        """The inner controller's action."""
        return self.controller.act(obs, t)


class LoopOptions(ControllerWrapper):
    """A controller trained in a loop other than SPEC's: it carries that loop's fields.

    ``options`` are :class:`TrackingConfig` fields that belong to the controller rather than to
    the plant (the PID's ``integral`` form, ``observe_integral``); :func:`rollout` runs the
    controller with them, on whatever plant it is given.
    """

    LOOP_FIELDS = ("integral", "observe_integral")

    def __init__(self, controller: Controller, **options: Any) -> None:
        super().__init__(controller)
        unknown = sorted(set(options) - set(self.LOOP_FIELDS))
        if unknown:
            raise ValueError(f"loop option(s) {unknown}: expected some of {self.LOOP_FIELDS}")
        self.loop_options = {**self.loop_options, **options}


def loop_options(controller: Controller) -> dict[str, Any]:
    """The loop fields ``controller`` needs (:class:`LoopOptions`); ``{}`` for most."""
    return dict(getattr(controller, "loop_options", {}))


@dataclass(frozen=True)
class EpisodeRecord:
    """One recorded episode.

    Row ``k`` holds the state at ``t_{k+1}`` and what was applied over ``[t_k, t_{k+1})``.

    Attributes:
        t: Times ``t_{k+1}`` [s], shape ``(T,)``.
        q: Joint angles, ``(T, 2)``.
        q_des: Desired angles, ``(T, 2)``.
        error: ``e = q_d − q``, ``(T, 2)``.
        torque: Applied (clipped) torque, ``(T, 2)``.
        torque_unclipped: Commanded torque, ``(T, 2)``.
        disturbance: External disturbance, ``(T, 2)``.
        gains: Gains in action order, ``(T, 6)``; NaN for a torque controller.
        saturated: Per joint, whether the command was clipped, ``(T, 2)``.
        reward: Extrinsic reward per step, ``(T,)``.
        diverged: Whether the episode ended by divergence.
    """

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    q_des: NDArray[np.float64]
    error: NDArray[np.float64]
    torque: NDArray[np.float64]
    torque_unclipped: NDArray[np.float64]
    disturbance: NDArray[np.float64]
    gains: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    reward: NDArray[np.float64]
    diverged: bool


def rollout(controller: Controller, config: TrackingConfig, seed: int) -> EpisodeRecord:
    """Run ``controller`` for one episode of ``config`` with disturbance seed ``seed``.

    The controller's :func:`loop_options` replace the config's (the env observes the PID's
    integral exactly when the controller asks for it); the plant is the config's.

    Raises:
        ValueError: If the controller follows a reference of its own (a ``trajectory``, as
            the sliding-mode controller's feed-forward acceleration) other than the config's.
    """
    own = getattr(controller, "trajectory", None)
    if own is not None and own != config.trajectory:
        raise ValueError(
            f"the controller follows the reference {own}, the env tracks {config.trajectory}: "
            "build it on the env's (e.g. SlidingModeController(trajectory=config.trajectory))"
        )
    wanted = {"observe_integral": False, **loop_options(controller)}
    if any(getattr(config, k) != v for k, v in wanted.items()):
        config = config.replace(**wanted)
    env = ManipulatorTrackingEnv(config)
    obs, _ = env.reset(seed=seed)
    controller.reset()
    step = env.step if controller.mode == "gains" else env.step_torque
    if controller.mode not in ("gains", "torque"):
        raise ValueError(f"controller mode {controller.mode!r}: expected 'gains' or 'torque'")
    keys = ("error", "torque", "torque_unclipped", "disturbance", "gains", "saturated")
    rows: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    times, rewards = [], []
    t, diverged = 0.0, False
    while True:
        obs, reward, terminated, truncated, info = step(controller.act(obs, t))
        t = info["t"]
        times.append(t)
        rewards.append(reward)
        for key in keys:
            rows[key].append(info[key])
        if terminated or truncated:
            diverged = bool(info["diverged"])
            break
    arrays = {k: np.array(v) for k, v in rows.items()}
    t_all = np.array(times)
    # The float32 observation loses ~1e-7 rad: rebuild q from the exact desired angle and error.
    q_des = np.stack(np.broadcast_arrays(*config.trajectory.position(t_all, np.sin)), axis=1)
    return EpisodeRecord(
        t=t_all,
        q=q_des - arrays["error"],
        q_des=q_des,
        reward=np.array(rewards, dtype=np.float64),
        diverged=diverged,
        **arrays,
    )
