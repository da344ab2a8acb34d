"""The reward's gentle tail (``task.reward_tail``, docs/spec-notes.md §70).

The compiled kernel's tailed reward is checked in test_compiled_step.py.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from cmpo.engine.config import RunConfig, TaskSettings
from cmpo.engine.run import arm_task
from cmpo.envs import ENV_ID
from cmpo.envs.config import TrackingConfig
from cmpo.envs.reward import tracking_reward

ZERO = ((0.0, 0.0), (0.0, 0.0))


def test_tail_mixes_spec_position_term_hand_computed():
    # e = (0.5, −0.1), steep (σ, ς) = (0.02, 100), w = 0.25:
    # steep = mean(tanh(50(0.02 − 0.5)), tanh(50(0.02 − 0.1))) = mean(tanh −24, tanh −4)
    # gentle = mean(tanh(0.35 − 0.5), tanh(0.35 − 0.1)) = mean(tanh −0.15, tanh 0.25)
    steep = 0.5 * (math.tanh(-24.0) + math.tanh(-4.0))
    gentle = 0.5 * (math.tanh(-0.15) + math.tanh(0.25))
    got = tracking_reward(0.5, -0.1, 0.0, 0.0, 0.02, 100.0, ZERO, tail=0.25)
    assert got == pytest.approx(0.75 * steep + 0.25 * gentle, rel=1e-12)
    # The velocity term is subtracted once, after the mix: ėᵀAė = 0.1² with A = I.
    eye = ((1.0, 0.0), (0.0, 1.0))
    with_velocity = tracking_reward(0.5, -0.1, 0.1, 0.0, 0.02, 100.0, eye, tail=0.25)
    assert with_velocity == pytest.approx(got - 0.01, rel=1e-12)
    # w = 0 is SPEC's reward exactly; w = 1 is SPEC's shape whatever (σ, ς).
    assert tracking_reward(0.5, -0.1, 0, 0, 0.02, 100.0, ZERO, tail=0.0) == steep
    spec = tracking_reward(0.5, -0.1, 0, 0, 0.35, 2.0, ZERO)
    assert tracking_reward(0.5, -0.1, 0, 0, 0.02, 100.0, ZERO, tail=1.0) == pytest.approx(spec)


def test_tail_keeps_a_slope_where_the_steep_reward_is_flat():
    def r(e, tail):
        return tracking_reward(e, e, 0.0, 0.0, 0.02, 100.0, ZERO, tail=tail)

    # Without the tail, 0.2 rad and 2 rad earn the same to 1e-7; with it, 2 rad earns less.
    assert r(0.2, 0.0) - r(2.0, 0.0) < 1e-7
    assert r(0.2, 0.1) - r(2.0, 0.1) > 0.1 * (math.tanh(0.15) - math.tanh(-1.65)) - 1e-9
    # Near zero error the steep term still ranks millirads: 2 mrad beats 3 mrad by > 0.02.
    assert r(0.002, 0.1) - r(0.003, 0.1) > 0.02
    # The range is unchanged: the infimum is −1 (a sum instead of a mix would reach −1.5).
    assert r(1e3, 0.5) == pytest.approx(-1.0, abs=1e-12)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), True])
def test_bad_tail_is_refused_naming_the_value(bad):
    with pytest.raises(ValueError, match="reward_tail"):
        TrackingConfig(reward_tail=bad)


def test_task_setting_reaches_the_env_and_changes_only_the_reward():
    task = TaskSettings(reward_sigma=0.02, reward_varsigma=100.0, reward_tail=0.1)
    config = arm_task(RunConfig(task=task))
    assert config.reward_tail == 0.1
    with pytest.raises(ValueError, match="reward_tail"):
        TaskSettings(reward_tail=2.0)
    actions = np.random.default_rng(0).uniform(-1, 1, (60, 6)).astype(np.float32)
    out = {}
    for tail in (0.0, 0.1):
        env = gym.make(ENV_ID, duration=0.6, sigma=0.02, varsigma=100.0, reward_tail=tail)
        env.reset(seed=3)
        steps = [env.step(a) for a in actions]
        out[tail] = (
            np.array([s[0] for s in steps]),
            np.array([s[1] for s in steps]),
            np.array([s[4]["error"] for s in steps]),
        )
    np.testing.assert_array_equal(out[0.0][0], out[0.1][0])  # the same trajectory
    e = out[0.0][2]
    expected = 0.9 * out[0.0][1] + 0.1 * 0.5 * np.tanh(0.35 - np.abs(e)).sum(axis=1)
    np.testing.assert_allclose(out[0.1][1], expected, rtol=1e-10, atol=1e-12)
