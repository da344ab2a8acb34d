"""Tracking errors as extra agent inputs: ``(q, q_d, q̇, q̇_d, symlog(e/e₀), symlog(ė/ė₀))``.

SPEC §2's observation holds ``q`` and ``q_d`` but not their difference: the reward and the
gains' effect live at the mrad scale of ``e = q_d − q``, which an MLP fed ``q`` and ``q_d`` of
order 1 must resolve as a 10⁻³ difference of two inputs. ``TrackingErrors`` appends the errors
on a symmetric log scale, ``sign(x)·log(1 + |x|/x₀)``: 1 mrad → 0.69, 10 mrad → 2.4, 1 rad →
6.9, so that both the mrad regime and a start-up error of a radian stay of order 1
(docs/spec-notes.md §58). They are a function of the observation, so they add no
information and leave the task unchanged; the env, its reward and its evaluation are SPEC's.
The PID's integral, part of the plant's state, stays hidden unless the env observes it
(``observe_integral``, 10 entries): it is then passed on as ``symlog(I/I₀)`` in place of its raw
value (docs/spec-notes.md §68).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from cmpo.envs.closed_loop import tracking_error
from cmpo.evaluation.rollout import ControllerWrapper

#: Scales x₀ of the symmetric log: e₀ [rad] and ė₀ [rad/s].
ERROR_SCALE = 1e-3
RATE_SCALE = 1e-2
#: Scale I₀ of the observed integral [rad·s]: the PID's I at its tuned Ki (~3000) is ~1e-2.
#: (The bumpless integral torque is observed in units of 60 N·m: there I₀ is 0.06 N·m.)
INTEGRAL_SCALE = 1e-3


def symlog(x: NDArray[np.floating], scale: float) -> NDArray[np.floating]:
    """``sign(x)·log(1 + |x|/scale)``: linear below ``scale``, logarithmic above.

    >>> symlog(np.array([-1e-3, 0.0, 1e-2]), 1e-3).round(3).tolist()
    [-0.693, 0.0, 2.398]
    """
    return np.sign(x) * np.log1p(np.abs(x) / scale)


def with_errors(obs: NDArray[np.floating]) -> NDArray[np.float32]:
    """Append ``symlog(e/e₀), symlog(ė/ė₀)`` to ``(q, q_d, q̇, q̇_d)`` (rows of a batch too).

    A 10-entry observation (with the integral ``I``) becomes ``(q, q_d, q̇, q̇_d,
    symlog(I/I₀), symlog(e/e₀), symlog(ė/ė₀))``.
    """
    o = np.asarray(obs, dtype=np.float32)
    if o.shape[-1:] not in ((8,), (10,)):
        raise ValueError(
            f"observation of shape {o.shape}: expected (..., 8) = (q, q_d, q̇, q̇_d) or "
            "(..., 10) with the integral I appended"
        )
    e = symlog(tracking_error(o[..., 2:4].astype(np.float64), o[..., 0:2]), ERROR_SCALE)
    ed = symlog(tracking_error(o[..., 6:8].astype(np.float64), o[..., 4:6]), RATE_SCALE)
    parts = [o[..., :8]]
    if o.shape[-1] == 10:
        parts.append(symlog(o[..., 8:10].astype(np.float64), INTEGRAL_SCALE).astype(np.float32))
    return np.concatenate([*parts, e.astype(np.float32), ed.astype(np.float32)], axis=-1)


class TrackingErrors(gym.ObservationWrapper[Any, Any, Any]):
    """The arm env with :func:`with_errors` applied to every observation (12 or 14 inputs)."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        space = env.observation_space
        assert isinstance(space, spaces.Box) and space.shape in ((8,), (10,))
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        e_high = symlog(high[2:4] - low[0:2], ERROR_SCALE)
        ed_high = symlog(high[6:8] - low[4:6], RATE_SCALE)
        i_high = symlog(high[8:10], INTEGRAL_SCALE)  # empty without the integral
        bound = np.concatenate([high[:8], i_high, e_high, ed_high]).astype(np.float32)
        self.observation_space = spaces.Box(-bound, bound, dtype=np.float32)

    def observation(self, observation: Any) -> NDArray[np.float32]:
        """The observation with the scaled errors appended."""
        return with_errors(observation)


class ErrorsController(ControllerWrapper):
    """An evaluation controller whose inner controller sees :func:`with_errors` observations."""

    def act(self, obs: NDArray[np.floating], t: float) -> NDArray[Any]:
        """The inner controller's action for the augmented observation."""
        return self.controller.act(with_errors(obs), t)
