"""Tracking errors as extra agent inputs: ``(q, q_d, q̇, q̇_d, e/e₀, ė/ė₀)``.

SPEC §2's observation holds ``q`` and ``q_d`` but not their difference: the reward and the
gains' effect live at the mrad scale of ``e = q_d − q``, which an MLP fed ``q`` and ``q_d`` of
order 1 must resolve as a 10⁻³ difference of two inputs. ``TrackingErrors`` appends the errors,
scaled to order 1 (docs/spec-notes.md §58). They are a function of the observation, so the task
(and its Markov state) is unchanged; the env, its reward and its evaluation are SPEC's.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

#: Error scales e₀ [rad] and ė₀ [rad/s]: 1 mrad of error is 0.1 of an input unit.
ERROR_SCALE = 0.01
RATE_SCALE = 0.1


def with_errors(obs: NDArray[np.floating]) -> NDArray[np.float32]:
    """Append ``(e/e₀, ė/ė₀)`` to ``(q, q_d, q̇, q̇_d)`` observations (rows of a batch too)."""
    o = np.asarray(obs, dtype=np.float32)
    if o.shape[-1:] != (8,):
        raise ValueError(f"observation of shape {o.shape}: expected (..., 8) = (q, q_d, q̇, q̇_d)")
    e = (o[..., 2:4] - o[..., 0:2]) * np.float32(1.0 / ERROR_SCALE)
    ed = (o[..., 6:8] - o[..., 4:6]) * np.float32(1.0 / RATE_SCALE)
    return np.concatenate([o, e, ed], axis=-1)


class TrackingErrors(gym.ObservationWrapper[Any, Any, Any]):
    """The arm env with :func:`with_errors` applied to every observation (12 inputs)."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, spaces.Box) and space.shape == (8,)
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        e_high = (high[0:2] - low[0:2]) / ERROR_SCALE
        ed_high = (high[4:6] - low[4:6]) / RATE_SCALE
        bound = np.concatenate([high, e_high, ed_high]).astype(np.float32)
        self.observation_space = spaces.Box(-bound, bound, dtype=np.float32)

    def observation(self, observation: Any) -> NDArray[np.float32]:
        """The observation with the scaled errors appended."""
        return with_errors(observation)


class ErrorsController:
    """An evaluation controller whose inner controller sees :func:`with_errors` observations."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.name = controller.name
        self.mode = controller.mode

    def reset(self) -> None:
        """Reset the inner controller."""
        self.controller.reset()

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[Any]:
        """The inner controller's action for the augmented observation."""
        return self.controller.act(with_errors(obs), t)
