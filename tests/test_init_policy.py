"""Starting the actor at a given action: ``sac.init_action`` and ``train.init_policy = "pid"``."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from cmpo.agents.sac import SAC, SACConfig
from cmpo.control.fixed_pid import default_gains
from cmpo.control.gains import GainRanges, action_to_gains
from cmpo.engine.config import RunConfig, TrainSettings, preset_config
from cmpo.engine.run import build_agent, make_env, pid_start_action

BOX = gym.spaces.Box(
    low=np.array([-2.0, 0.0], np.float32), high=np.array([2.0, 10.0], np.float32), dtype=np.float32
)
OBS = gym.spaces.Box(low=-np.inf, high=np.inf, shape=(3,), dtype=np.float32)


def test_the_untrained_actor_outputs_the_start_action_in_every_state():
    agent = SAC(OBS, BOX, SACConfig(hidden_sizes=(16,), init_action=(1.5, 2.0)), seed=0)
    obs = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32) * 5
    actions = np.stack([agent.act(o, deterministic=True) for o in obs])
    np.testing.assert_allclose(actions, np.tile([1.5, 2.0], (20, 1)), atol=1e-5)
    # only the mean head moved: the same seed without a start action has the same trunk,
    # log-std head and critics (start_at draws no random numbers)
    plain = SAC(OBS, BOX, SACConfig(hidden_sizes=(16,)), seed=0)
    ours, theirs = agent.actor.state_dict(), plain.actor.state_dict()
    for name in (n for n in ours if n.startswith("trunk")):
        assert np.array_equal(ours[name].numpy(), theirs[name].numpy()), name
    dim = 2
    assert np.array_equal(ours["head.weight"][dim:].numpy(), theirs["head.weight"][dim:].numpy())
    assert np.array_equal(ours["head.bias"][dim:].numpy(), theirs["head.bias"][dim:].numpy())
    assert not ours["head.weight"][:dim].any()
    for a, b in zip(agent.critic.parameters(), plain.critic.parameters(), strict=True):
        assert np.array_equal(a.detach().numpy(), b.detach().numpy())


@pytest.mark.parametrize(
    ("start", "message"),
    [((1.0,), "has 1 values"), ((2.0, 5.0), "not strictly inside"), ((0.0, -1.0), "inside")],
)
def test_a_start_action_outside_the_box_or_of_the_wrong_size_is_refused(start, message):
    with pytest.raises(ValueError, match=message):
        SAC(OBS, BOX, SACConfig(hidden_sizes=(16,), init_action=start), seed=0)


def test_init_action_must_be_finite_numbers():
    with pytest.raises(ValueError, match="init_action"):
        SACConfig(init_action=(float("nan"),))


def test_the_pid_start_is_the_tuned_gains_within_the_bound():
    config = preset_config("quick")
    start = np.array(pid_start_action(config))
    assert np.all(np.abs(start) <= 0.95)
    gains = action_to_gains(start, GainRanges())
    tuned = default_gains()
    # Kd (inside the box) exactly; Kp and Ki (at the box's top) at 0.95 of the axis
    np.testing.assert_allclose(gains[4:], tuned[4:], rtol=1e-9)
    np.testing.assert_allclose(start[:4], 0.95)
    pid = dataclasses.replace(config, train=TrainSettings(init_policy="pid"))
    agent = build_agent(pid, make_env(pid))
    obs = make_env(pid).reset(seed=0)[0]
    np.testing.assert_allclose(agent.act(obs, deterministic=True), start, atol=1e-5)


def test_the_pid_start_bound_moves_the_start_towards_the_corner():
    config = preset_config("quick")
    near = dataclasses.replace(
        config, train=TrainSettings(init_policy="pid", init_policy_bound=0.999)
    )
    start = np.array(pid_start_action(near))
    np.testing.assert_allclose(start[:4], 0.999)
    # Kd is inside both bounds, so it does not move.
    np.testing.assert_allclose(start[4:], pid_start_action(config)[4:])
    agent = build_agent(near, make_env(near))
    obs = make_env(near).reset(seed=0)[0]
    np.testing.assert_allclose(agent.act(obs, deterministic=True), start, atol=1e-5)


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.5, float("nan"), True])
def test_a_bad_pid_start_bound_is_refused_naming_the_value(bad):
    with pytest.raises(ValueError, match="init_policy_bound"):
        TrainSettings(init_policy_bound=bad)


@pytest.mark.parametrize(
    "changes",
    [{"env": "Pendulum-v1"}, {"init_from": "runs/x"}, {"sac": SACConfig(init_action=(0.0,) * 6)}],
)
def test_the_pid_start_is_refused_where_it_cannot_apply(changes):
    with pytest.raises(ValueError, match="init_policy='pid'"):
        RunConfig(train=TrainSettings(init_policy="pid"), **changes)


def _warmup_actions(folder, *options):
    from cmpo.cli import main
    from cmpo.engine.checkpoint import latest_checkpoint

    main(
        [
            "train", "--env", "basic", "--task.train-duration", "2", "--task.eval-duration",
            "5.5", "--sac.hidden-sizes", "16", "16", "--total-steps", "200",
            "--train.learning-starts", "1000", "--train.no-progress", "--out", str(folder),
            *options,
        ]
    )  # fmt: skip
    with np.load(latest_checkpoint(folder / "checkpoint") / "real.npz") as data:
        return data["action"]


def test_a_policy_warmup_samples_the_untrained_actor_around_its_start(tmp_path):
    pid = ("--train.init-policy", "pid")
    uniform = _warmup_actions(tmp_path / "u", *pid)
    policy = _warmup_actions(tmp_path / "p", *pid, "--train.warmup", "policy")
    assert uniform.shape == policy.shape == (200, 6)
    # uniform draws ignore the start: centred in the box
    assert abs(float(np.median(uniform))) < 0.2
    # the actor's samples spread around tanh(atanh(0.95) + noise) on the Kp and Ki axes
    start = np.array(pid_start_action(preset_config("quick")))
    assert np.all(np.median(policy[:, :4], axis=0) > 0.8)
    np.testing.assert_allclose(np.median(policy, axis=0), start, atol=0.15)
    assert np.all(policy.std(axis=0) > 0.01)  # samples, not the deterministic action
    assert np.all(np.abs(policy) < 1)


def test_the_warmup_must_be_uniform_or_policy():
    with pytest.raises(ValueError, match="warmup"):
        TrainSettings(warmup="pid")  # type: ignore[arg-type]
