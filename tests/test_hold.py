"""Holding one gain set for several plant steps (``task.action_hold``) and the reward options."""

import csv
import json

import numpy as np
import pytest
from test_engine import train

from cmpo.cli import main
from cmpo.engine.config import RunConfig, TaskSettings
from cmpo.engine.run import make_env, trained_agent_state
from cmpo.envs.config import TrackingConfig
from cmpo.envs.hold import ActionHold, HeldController
from cmpo.envs.tracking_env import ManipulatorTrackingEnv


def test_one_held_step_is_k_plant_steps_with_the_mean_reward():
    config = TrackingConfig(duration=0.05)  # 5 plant steps
    action = np.array([0.3, -0.2, 0.1, 0.5, -0.4, 0.2], dtype=np.float32)
    plain, held = ManipulatorTrackingEnv(config), ActionHold(ManipulatorTrackingEnv(config), 3)
    plain.reset(seed=4)
    held.reset(seed=4)
    steps = [plain.step(action) for _ in range(3)]
    rewards = [float(s[1]) for s in steps]
    obs, reward, terminated, truncated, info = held.step(action)
    assert info["plant_steps"] == 3 and not (terminated or truncated)
    assert np.array_equal(obs, steps[-1][0])
    assert reward == pytest.approx(np.mean(rewards), rel=1e-12)
    # The episode's last agent step is cut short by the time limit: 5 = 3 + 2.
    _, _, terminated, truncated, info = held.step(action)
    assert truncated and info["plant_steps"] == 2
    assert info["t"] == pytest.approx(0.05)


def test_held_controller_recomputes_every_k_calls_and_forgets_on_reset():
    class Counting:
        name, mode = "count", "gains"

        def __init__(self):
            self.calls = 0

        def reset(self):
            pass

        def act(self, obs, t):
            self.calls += 1
            return np.full(6, float(self.calls), dtype=np.float32)

    inner = Counting()
    held = HeldController(inner, 3)
    actions = [held.act(np.zeros(8), 0.0)[0] for _ in range(7)]
    assert actions == [1, 1, 1, 2, 2, 2, 3]
    held.reset()
    assert held.act(np.zeros(8), 0.0)[0] == 4


def test_each_rollout_starts_a_held_controller_afresh():
    # rollout resets the controller: a second evaluation run (task.arm_eval_runs) does not
    # begin with the gains the first one held last
    from cmpo.evaluation.rollout import rollout

    class Ramp:
        name, mode = "ramp", "gains"

        def __init__(self):
            self.calls = 0

        def reset(self):
            self.calls = 0

        def act(self, obs, t):
            self.calls += 1
            return np.full(6, np.tanh(self.calls / 50.0) - 0.5, dtype=np.float32)

    config = TrackingConfig(duration=1.37)  # 137 steps: the last hold of 3 is cut short
    held = HeldController(Ramp(), 3)
    rollout(held, config, seed=4)
    again = rollout(held, config, seed=5)
    fresh = rollout(HeldController(Ramp(), 3), config, seed=5)
    assert np.array_equal(again.gains, fresh.gains) and np.array_equal(again.q, fresh.q)


@pytest.mark.parametrize("hold", [0, -2, 1.5, True])
def test_bad_hold_is_named(hold):
    with pytest.raises(ValueError, match="action_hold="):
        ActionHold(ManipulatorTrackingEnv(), hold)


def test_task_reward_options_reach_the_env():
    config = RunConfig(task=TaskSettings(reward_sigma=0.05, reward_varsigma=40.0, action_hold=4))
    env = make_env(config)
    assert isinstance(env, ActionHold) and env.hold == 4
    assert env.unwrapped.config.sigma == 0.05 and env.unwrapped.config.varsigma == 40.0
    evaluation = make_env(config, evaluation=True)
    assert isinstance(evaluation, ManipulatorTrackingEnv)  # evaluation holds the policy instead
    assert evaluation.config.sigma == 0.05
    assert isinstance(make_env(RunConfig()), ManipulatorTrackingEnv)
    for field, value in [("reward_sigma", 0.0), ("reward_varsigma", -1.0), ("action_hold", 0)]:
        with pytest.raises(ValueError, match=f"{field}="):
            TaskSettings(**{field: value})


def test_held_run_trains_counts_agent_steps_and_evaluates_with_held_gains(tmp_path):
    run = tmp_path / "run"
    train(run, "--total-steps", "150", "--task.action-hold", "3", "--train.no-progress")
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    # A 2 s training episode is 200 plant steps: 67 agent steps of 3 (the last one of 2).
    assert [int(r["length"]) for r in rows] == [67, 67]
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
          "--out", str(tmp_path / "ev")])  # fmt: skip
    with open(tmp_path / "ev" / "trajectory.csv") as f:
        gains = np.array([[float(r["Kp1"]), float(r["Kd2"])] for r in csv.DictReader(f)])
    blocks = gains[: len(gains) // 3 * 3].reshape(-1, 3, 2)
    assert np.all(blocks == blocks[:, :1])  # constant within every block of 3
    assert len(np.unique(blocks[:, 0, 0])) > 1  # and rescheduled between blocks


def test_error_inputs_hand_computed_and_bad_shape():
    from cmpo.envs.errors import with_errors

    obs = np.array([0.1, 0.2, 0.1005, 0.19, 1.0, 2.0, 1.01, 1.9], dtype=np.float32)
    out = with_errors(obs)
    assert out.shape == (12,) and np.array_equal(out[:8], obs)
    # e = (0.5, -10) mrad, ė = (10, -100) mrad/s on symlog scales of 1 mrad and 10 mrad/s.
    expected = [np.log(1.5), -np.log(11.0), np.log(2.0), -np.log(11.0)]
    np.testing.assert_allclose(out[8:], expected, rtol=1e-5)  # float32: measured 1.7e-6
    assert with_errors(np.stack([obs, obs])).shape == (2, 12)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        with_errors(np.zeros(6))


def test_error_inputs_wrap_training_only_and_reach_the_agent(tmp_path):
    from cmpo.envs.errors import TrackingErrors

    config = RunConfig(task=TaskSettings(agent_inputs="errors"))
    env = make_env(config)
    assert isinstance(env, TrackingErrors) and env.observation_space.shape == (12,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs = env.step(env.action_space.sample())[0]
    assert env.observation_space.contains(obs) and obs.dtype == np.float32
    assert make_env(config, evaluation=True).observation_space.shape == (8,)
    with pytest.raises(ValueError, match="agent_inputs="):
        TaskSettings(agent_inputs="pixels")
    run = tmp_path / "run"
    train(run, "--total-steps", "150", "--task.agent-inputs", "errors", "--task.action-hold", "2",
          "--train.no-progress")  # fmt: skip
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
          "--out", str(tmp_path / "ev")])  # fmt: skip
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["controller"] == "agent" and metrics["run"] == str(run)
    # The trained actor reads the 12 inputs (8 observations + 4 symlog errors).
    state = trained_agent_state(run)
    assert state["actor"]["trunk.0.weight"].shape[1] == 12
    assert state["critic"]["weights.0"].shape[1] == 12 + 6
