"""Holding one gain set for several plant steps: the agent's decision interval.

The paper's agent sets the gains at every 10 ms control step. One chosen gain set then moves
the arm for 10 ms only, so the value of an action differs from its neighbours' by very little
against the disturbance's noise (docs/spec-notes.md §57). :class:`ActionHold` makes one agent
step ``k`` plant steps with the same gains; :class:`HeldController` does the same for an
evaluation controller, so that training and evaluation see one policy.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from cmpo.evaluation.rollout import ControllerWrapper


def check_hold(hold: int) -> int:
    """``hold`` if it is an integer ≥ 1, else a clear error."""
    if isinstance(hold, bool) or not isinstance(hold, (int, np.integer)) or hold < 1:
        raise ValueError(f"action_hold={hold!r}: expected an integer >= 1 (plant steps)")
    return int(hold)


class ActionHold(gym.Wrapper[Any, Any, Any, Any]):
    """One step applies the action for ``hold`` steps of ``env`` and returns the mean reward.

    The episode ends early when the inner env terminates or truncates; the returned ``info``
    is the last inner step's, with ``plant_steps`` (how many inner steps ran) added. The mean,
    not the sum, keeps the reward's range — and so the divergence's lower bound — unchanged.
    """

    def __init__(self, env: gym.Env[Any, Any], hold: int) -> None:
        super().__init__(env)
        self.hold = check_hold(hold)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """``hold`` inner steps with ``action``."""
        total, n = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            n += 1
            if terminated or truncated or n == self.hold:
                break
        info = dict(info)
        info["plant_steps"] = n
        return obs, total / n, terminated, truncated, info


class HeldController(ControllerWrapper):
    """An evaluation controller whose action is recomputed every ``hold`` calls only."""

    def __init__(self, controller: Any, hold: int) -> None:
        super().__init__(controller)
        self.hold = check_hold(hold)
        self._action: NDArray[Any] | None = None
        self._age = 0

    def reset(self) -> None:
        """Forget the held action (and the inner controller's state)."""
        super().reset()
        self._action, self._age = None, 0

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[Any]:
        """The inner controller's action at the first call of every ``hold``, else the held one."""
        if self._action is None or self._age == self.hold:
            self._action, self._age = self.controller.act(obs, t), 0
        self._age += 1
        return self._action
