"""Run a controller on the tracking env for one episode and record everything."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from cmpo.envs.config import TrackingConfig
from cmpo.envs.tracking_env import ManipulatorTrackingEnv


class Controller(Protocol):
    """What evaluation needs of a controller.

    ``mode == "gains"``: ``act`` returns an action in ``[−1, 1]⁶`` (PID gains, like the agent);
    ``mode == "torque"``: ``act`` returns a torque command (a model-based controller).
    A controller with ``observes_integral = True`` gets the env's 10-entry observation with the
    PID's integral (``TrackingConfig.observe_integral``); any other gets SPEC's 8 entries.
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
        self.observes_integral = observes_integral(controller)

    def reset(self) -> None:
        """Reset the inner controller."""
        self.controller.reset()

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[np.floating]:
        """The inner controller's action."""
        return self.controller.act(obs, t)


class ObservesIntegral(ControllerWrapper):
    """A controller that reads the PID's integral in its observation.

    A policy trained with ``task.observe_integral``: :func:`rollout` runs it on an env that
    observes the integral.
    """

    def __init__(self, controller: Controller) -> None:
        super().__init__(controller)
        self.observes_integral = True


def observes_integral(controller: Controller) -> bool:
    """Whether ``controller`` reads the 10-entry observation with the PID's integral."""
    return bool(getattr(controller, "observes_integral", False))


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

    The env observes the PID's integral exactly when the controller reads it
    (:func:`observes_integral`); the plant, and so the record, is the same either way.
    """
    wanted = observes_integral(controller)
    if config.observe_integral != wanted:
        config = config.replace(observe_integral=wanted)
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
