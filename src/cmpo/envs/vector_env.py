"""N arms at once: the numpy-batched vector version of ``cmpo/ManipulatorTracking-v0``.

The step is :mod:`cmpo.envs.closed_loop`'s, run on arrays, so the vector env has the single
env's semantics exactly: with ``reset(seed=s)`` sub-env ``i`` is seeded ``s + i`` (as
Gymnasium's ``SyncVectorEnv`` does) and reproduces ``ManipulatorTrackingEnv`` seeded ``s + i``,
autoresets included (``NEXT_STEP``: the step after an episode ends resets that arm, ignores
its action and returns reward 0).

``kernel="compiled"`` runs the same step through :mod:`cmpo.envs.compiled_step`: the
closed loop's functions on torch tensors, fused by torch's compiler (Inductor) into one loop
over the arms (faster at every N; needs a C++ compiler and ~20 s to compile at
construction, ~4 s from Inductor's disk cache).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cmpo.control.gains import log_scaled_gains
from cmpo.envs.closed_loop import (
    NUMPY_OPS,
    LoopConstants,
    LoopState,
    desired_table,
    observation_bounds,
    observation_rows,
    pid_command,
    plant_step,
    tracking_error,
)
from cmpo.envs.config import TrackingConfig
from cmpo.envs.tracking_env import (
    ACTION_TOLERANCE,
    check_actions,
    gain_action_space,
    initial_state,
    make_config,
    observation_space,
)

if TYPE_CHECKING:
    from cmpo.envs.compiled_step import CompiledStep

KERNELS = ("numpy", "compiled")
"""How the vector env runs a step: numpy passes, or one kernel compiled by Inductor."""


class ManipulatorTrackingVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` independent arms stepped as numpy arrays (see the single env's docstring).

    Infos follow Gymnasium's vector convention: ``info[key]`` is an array over arms and
    ``info["_key"]`` masks the arms that carry it (arms that were autoreset carry only ``t``).
    ``kernel`` is ``"numpy"`` (default) or ``"compiled"`` (see the module docstring); both
    give the same results up to the last bits of the trigonometry.

    >>> import gymnasium as gym, cmpo
    >>> envs = gym.make_vec("cmpo/ManipulatorTracking-v0", num_envs=4,
    ...                     vectorization_mode="vector_entry_point")
    >>> obs, info = envs.reset(seed=0)
    >>> obs.shape
    (4, 8)
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        config: TrackingConfig | None = None,
        render_mode: str | None = None,
        kernel: str = "numpy",
        **overrides: Any,
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r}: expected an integer >= 1")
        if kernel not in KERNELS:
            raise ValueError(f"kernel={kernel!r}: expected one of {KERNELS}")
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: this env renders nothing (None)")
        overrides.pop("max_episode_steps", None)  # the env truncates itself after `duration`
        self.config = make_config(config, overrides)
        self.num_envs = num_envs
        self._c = LoopConstants.from_config(self.config)
        self._table = np.ascontiguousarray(desired_table(self.config).T)
        self._steps = self.config.episode_steps
        self.single_action_space = gain_action_space()
        self.single_observation_space = observation_space(self.config)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        ranges = self.config.gains
        self._gain_lo = ranges.low[:, None]
        self._half_log_ratio = 0.5 * np.log(ranges.high / ranges.low)[:, None]
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self._state: LoopState | None = None
        self._autoreset = np.zeros(num_envs, dtype=bool)
        self.kernel = kernel
        self._compiled: CompiledStep | None = None
        if kernel == "compiled":
            from cmpo.envs.compiled_step import CompiledStep  # imports torch

            bounds = observation_bounds(self.config)
            self._compiled = CompiledStep(
                num_envs, self._c, self._table, self._gain_lo, self._half_log_ratio, bounds
            )
        self._block: np.ndarray | None = None  # the state's float fields as rows of one array

    # ----------------------------------------------------------------- VectorEnv API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all arms (or those in ``options["reset_mask"]``)."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"{len(seeds)} seeds for {n} envs: expected one seed per env")
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (n,):
                raise ValueError(f"reset_mask of shape {mask.shape}: expected ({n},) booleans")
        q0, qd0 = initial_state(self.config, options)
        self._reset_arms(mask, seeds, q0, qd0)
        self._autoreset[mask] = False
        return self._observations(), {"t": np.zeros(n), "_t": mask.copy()}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every arm with its gains; arms whose episode ended last step are reset."""
        s = self._state
        if s is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, 6):
            raise ValueError(
                f"actions of shape {actions.shape}: expected ({self.num_envs}, 6) gains in [-1, 1]"
            )
        live = ~self._autoreset
        with np.errstate(all="ignore"):  # a diverging arm may overflow; it is flagged below
            if self._compiled is None:
                new, arrays, obs = self._numpy_step(s, actions, live)
            else:
                new, arrays, obs = self._compiled_step(s, actions, live)
        terminated = arrays.pop("diverged")
        rewards = arrays.pop("reward")
        truncated = ~terminated & (new.step >= self._steps)
        if terminated.any():
            finite = np.isfinite(new.q1) & np.isfinite(new.q2)
            finite &= np.isfinite(new.qd1) & np.isfinite(new.qd2)
            if not np.all(finite):
                # No NaN leaves the env: a blown-up arm reports its last finite state.
                new = LoopState._make(np.where(finite, x, y) for x, y in zip(new, s, strict=True))
                new = new._replace(step=s.step + 1)
                arrays["error"] = np.stack([new.e1, new.e2], axis=1)
                arrays["error_rate"] = np.stack([new.ed1, new.ed2], axis=1)
                self._block = obs = None
        self._state = new
        info: dict[str, Any] = {
            "t": new.step * self._c.dt,
            **arrays,
            "saturated": arrays["torque"] != arrays["torque_unclipped"],
            "diverged": terminated.copy(),
        }
        for key in list(info):
            info[f"_{key}"] = live.copy()
        if not np.all(live):
            self._reset_arms(~live, [None] * self.num_envs, self.config.q0, self.config.qd0)
            rewards[~live] = 0.0
            terminated[~live] = False
            truncated[~live] = False
            info["t"][~live] = 0.0
            info["_t"][:] = True
            obs = None
        self._autoreset = terminated | truncated
        return (self._observations() if obs is None else obs), rewards, terminated, truncated, info

    # ----------------------------------------------------------------- internals
    def _numpy_step(
        self, s: LoopState, actions: np.ndarray, live: np.ndarray
    ) -> tuple[LoopState, dict[str, np.ndarray], np.ndarray | None]:
        """The closed loop on numpy arrays: next state, per-arm results, no observation."""
        a = np.ascontiguousarray(actions.T)  # (6, N): one contiguous row per gain
        bad = ~(np.abs(a) <= 1.0 + ACTION_TOLERANCE)  # NaN counts as bad
        bad &= live
        if bad.any():
            check_actions(np.where(live[:, None], actions, 0.0))
        gains = log_scaled_gains(a, self._gain_lo, self._half_log_ratio, NUMPY_OPS)
        command = pid_command(self._c, s, tuple(gains), NUMPY_OPS)
        # Arms about to be autoreset are stepped too (and discarded): keep their index valid.
        desired = self._table[:, np.minimum(s.step + 1, self._steps)]
        new, out = plant_step(self._c, s, command, tuple(desired), NUMPY_OPS)
        arrays = {
            "reward": np.asarray(out.reward, dtype=np.float64),
            "diverged": np.asarray(out.diverged, dtype=bool),
            "error": np.stack([new.e1, new.e2], axis=1),
            "error_rate": np.stack([new.ed1, new.ed2], axis=1),
            "torque": np.stack([out.tau1, out.tau2], axis=1),
            "torque_unclipped": np.stack([out.tau_unclipped1, out.tau_unclipped2], axis=1),
            "disturbance": np.stack([out.d1, out.d2], axis=1),
            "integral_frozen": np.stack([out.frozen1, out.frozen2], axis=1),
            "gains": gains.T,
        }
        return new, arrays, None

    def _compiled_step(
        self, s: LoopState, actions: np.ndarray, live: np.ndarray
    ) -> tuple[LoopState, dict[str, np.ndarray], np.ndarray | None]:
        """The same step through the compiled kernel, which also returns the observation."""
        assert self._compiled is not None
        x = self._block if self._block is not None else np.stack(s[:12])
        k = self._compiled(x, actions, s.key, s.step)
        if not k.max_abs_action <= 1.0 + ACTION_TOLERANCE:  # NaN counts as bad
            check_actions(np.where(live[:, None], actions, 0.0))  # only live arms' count
        self._block = k.state
        new = LoopState._make([*k.state, s.step + 1, s.key])
        arrays = {
            "reward": k.reward,
            "diverged": k.diverged,
            "error": k.error,
            "error_rate": k.error_rate,
            "torque": k.torque,
            "torque_unclipped": k.torque_unclipped,
            "disturbance": k.disturbance,
            "integral_frozen": k.frozen,
            "gains": k.gains,
        }
        return new, arrays, k.observation

    def _reset_arms(
        self,
        mask: np.ndarray,
        seeds: list[int | None],
        q0: tuple[float, float],
        qd0: tuple[float, float],
    ) -> None:
        n = self.num_envs
        keys = np.zeros(n, dtype=np.uint64) if self._state is None else self._state.key.copy()
        for i in np.flatnonzero(mask):
            rng = self._rngs[i]
            if seeds[i] is not None or rng is None:
                rng, _ = seeding.np_random(seeds[i])
                self._rngs[i] = rng
            keys[i] = rng.integers(0, 2**64, dtype=np.uint64)
        qd_1, qd_2, vd_1, vd_2 = self._table[:, 0]
        e1, e2 = tracking_error(qd_1, q0[0]), tracking_error(qd_2, q0[1])
        ed1, ed2 = tracking_error(vd_1, qd0[0]), tracking_error(vd_2, qd0[1])
        fresh = [q0[0], q0[1], qd0[0], qd0[1], 0.0, 0.0, e1, e2, e1, e2, ed1, ed2]
        if self._state is None:
            arrays = [np.full(n, v, dtype=np.float64) for v in fresh]
            self._state = LoopState._make([*arrays, np.zeros(n, dtype=np.uint64), keys])
            self._block = None
            return
        old = self._state
        arrays = [np.where(mask, v, x) for v, x in zip(fresh, old[:12], strict=True)]
        step = np.where(mask, np.uint64(0), old.step).astype(np.uint64)
        self._state = LoopState._make([*arrays, step, keys])
        self._block = None

    def _observations(self) -> np.ndarray:
        s = self._state
        assert s is not None
        bounds = observation_bounds(self.config)
        rows = observation_rows(s, tuple(self._table[:, s.step]), bounds, NUMPY_OPS)
        # Rows first: contiguous writes.
        obs = np.empty((len(rows), self.num_envs), dtype=np.float32)
        for row, x in enumerate(rows):
            obs[row] = x
        return np.ascontiguousarray(obs.T)

    @property
    def arm_rngs(self) -> list[np.random.Generator | None]:
        """Each arm's generator (drawn from only at its resets)."""
        return self._rngs
