"""Training episodes that start on the desired trajectory (``task.train_start``, spec-notes §77)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cmpo.engine.config import RunConfig, TaskSettings
from cmpo.engine.run import arm_task, make_env
from cmpo.envs.config import TrackingConfig


def _config(start: str) -> RunConfig:
    return RunConfig(env="basic", seed=0, task=TaskSettings(train_start=start))


def test_trajectory_start_is_q_d_and_its_velocity_at_zero():
    # q_d(t) = (sin t, cos t), q̇_d(t) = (cos t, −sin t): at t = 0, (0, 1) and (1, 0).
    task = arm_task(_config("trajectory"))
    assert task.q0 == (0.0, 1.0)
    assert task.qd0[0] == 1.0 and abs(task.qd0[1]) < 1e-15
    # Everything else is the SPEC-start task's.
    spec = arm_task(_config("spec"))
    assert dataclasses.replace(task, q0=spec.q0, qd0=spec.qd0) == spec
    assert spec.q0 == (-0.5, -0.5) and spec.qd0 == (0.0, 0.0)


def test_evaluation_always_starts_at_spec_state():
    assert arm_task(_config("trajectory"), evaluation=True) == arm_task(
        _config("spec"), evaluation=True
    )


def test_training_env_starts_on_the_trajectory_with_zero_error():
    env = make_env(_config("trajectory"))
    obs, _ = env.reset(seed=3)
    q, q_d, qd, qd_d = obs[0:2], obs[2:4], obs[4:6], obs[6:8]
    np.testing.assert_allclose(q, q_d, atol=1e-7)
    np.testing.assert_allclose(qd, qd_d, atol=1e-7)
    # The first step's reward is near the top of SPEC's reward: tanh(σ·ς/2) = tanh(0.35).
    _, reward, *_ = env.step(np.ones(6, dtype=np.float32))
    assert reward > math.tanh(0.35) - 0.01
    spec_env = make_env(_config("spec"))
    spec_obs, _ = spec_env.reset(seed=3)
    np.testing.assert_allclose(spec_obs[0:2], (-0.5, -0.5))


@pytest.mark.parametrize("bad", ["random", "", 1])
def test_bad_train_start_is_refused_naming_the_value(bad):
    with pytest.raises(ValueError, match="train_start"):
        TaskSettings(train_start=bad)


def test_started_on_trajectory_puts_the_arm_on_q_d_at_t0():
    base = TrackingConfig(variant="basic")
    moved = base.started_on_trajectory()
    # q_d = (sin t, cos t), q̇_d = (cos t, −sin t) at t = 0 (SPEC §1)
    np.testing.assert_allclose(moved.q0, (0.0, 1.0), atol=1e-15)
    np.testing.assert_allclose(moved.qd0, (1.0, 0.0), atol=1e-15)
    assert moved.replace(q0=base.q0, qd0=base.qd0) == base  # nothing else changes
