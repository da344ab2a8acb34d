"""The PID's integral as an agent input and its bumpless form (docs/spec-notes.md §68, §69)."""

import json

import gymnasium as gym
import numpy as np
import pytest
from test_engine import TINY_CMPO, train

from cmpo.cli import main
from cmpo.control.pid import bumpless_integral
from cmpo.engine.config import RunConfig, TaskSettings
from cmpo.engine.run import arm_controller, make_env, trained_agent_state
from cmpo.envs.config import TrackingConfig
from cmpo.envs.errors import TrackingErrors, with_errors
from cmpo.envs.tracking_env import ManipulatorTrackingEnv
from cmpo.envs.vector_env import ManipulatorTrackingVectorEnv
from cmpo.evaluation.rollout import LoopOptions, loop_options, rollout

# Mid-box gains: the torque saturates at the start (anti-windup freezes), then stays inside.
ACTION = np.array([0.2, 0.1, 0.3, -0.2, 0.0, 0.1], dtype=np.float32)


def test_observed_integral_is_the_hand_computed_trapezoid_and_the_plant_is_unchanged():
    config = TrackingConfig(duration=3.0)
    env = ManipulatorTrackingEnv(config.replace(observe_integral=True))
    plain = ManipulatorTrackingEnv(config)
    assert env.observation_space.shape == (10,) and plain.observation_space.shape == (8,)
    obs, _ = env.reset(seed=4)
    ref, _ = plain.reset(seed=4)
    assert obs.shape == (10,) and np.array_equal(obs[:8], ref) and np.all(obs[8:] == 0)
    # e_0 = q_d(0) − q0 = (0 + 0.5, 1 + 0.5); e_{−1} := e_0 (the first step integrates e_0).
    e_prev = e_now = np.array([0.5, 1.5])
    integral = np.zeros(2)
    frozen_seen = free_seen = 0
    for _ in range(300):
        obs, reward, _, _, info = env.step(ACTION)
        ref, ref_reward, _, _, _ = plain.step(ACTION)
        assert np.array_equal(obs[:8], ref) and reward == ref_reward
        # Step k's command uses I_k = I_{k−1} + dt·(e_{k−1} + e_k)/2, unless frozen.
        step = 0.01 * 0.5 * (e_prev + e_now)
        integral = np.where(info["integral_frozen"], integral, integral + step)
        np.testing.assert_allclose(obs[8:], integral, rtol=1e-6, atol=1e-9)
        assert env.observation_space.contains(obs)
        frozen_seen += int(info["integral_frozen"].any())
        free_seen += int(not info["integral_frozen"].all())
        e_prev, e_now = e_now, info["error"]
    assert frozen_seen > 0 and free_seen > 0  # both branches of the anti-windup ran
    with pytest.raises(ValueError, match="observe_integral="):
        TrackingConfig(observe_integral="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="observe_integral="):
        TaskSettings(observe_integral=1)  # type: ignore[arg-type]


def test_vector_env_observes_the_same_integral():
    config = TrackingConfig(duration=1.0, observe_integral=True)
    single = ManipulatorTrackingEnv(config)
    vec = ManipulatorTrackingVectorEnv(2, config)
    assert vec.single_observation_space.shape == (10,)
    obs, _ = single.reset(seed=7)
    vobs, _ = vec.reset(seed=[7, 8])
    np.testing.assert_array_equal(vobs[0], obs)
    for _ in range(60):
        obs = single.step(ACTION)[0]
        vobs = vec.step(np.stack([ACTION, -ACTION]))[0]
        assert vobs.shape == (2, 10)
        np.testing.assert_allclose(vobs[0], obs, rtol=1e-6, atol=1e-7)
    assert np.any(vobs[0, 8:] != 0)
    assert gym.make_vec(
        "cmpo/ManipulatorTracking-v0", num_envs=2, vectorization_mode="vector_entry_point",
        observe_integral=True,
    ).single_observation_space.shape == (10,)  # fmt: skip


def test_error_inputs_put_the_integral_on_its_symlog_scale():
    obs = np.array([0.1, 0.2, 0.1005, 0.19, 1.0, 2.0, 1.01, 1.9, 0.002, -0.009], np.float32)
    out = with_errors(obs)
    assert out.shape == (14,) and np.array_equal(out[:8], obs[:8])
    # I = (2, −9) mrad·s on a scale of 1 mrad·s; e, ė as for the 8 entries.
    expected = [np.log(3.0), -np.log(10.0), np.log(1.5), -np.log(11.0), np.log(2.0), -np.log(11.0)]
    np.testing.assert_allclose(out[8:], expected, rtol=1e-5)
    assert np.array_equal(with_errors(obs[:8]), np.delete(out, [8, 9]))
    with pytest.raises(ValueError, match=r"shape \(9,\)"):
        with_errors(obs[:9])
    env = TrackingErrors(ManipulatorTrackingEnv(observe_integral=True))
    assert env.observation_space.shape == (14,)
    first, _ = env.reset(seed=0)
    assert env.observation_space.contains(first)
    assert env.observation_space.contains(env.step(ACTION)[0])


class _Recorder:
    name, mode = "recorder", "gains"

    def __init__(self) -> None:
        self.shapes: set[tuple[int, ...]] = set()
        self.last = np.zeros(0)

    def reset(self) -> None:
        pass

    def act(self, obs, t):
        self.shapes.add(obs.shape)
        self.last = obs
        return ACTION


def test_rollout_observes_the_integral_only_for_a_controller_that_reads_it():
    config = TrackingConfig(duration=6.0)
    plain, reader = _Recorder(), _Recorder()
    wrapped = LoopOptions(reader, observe_integral=True)
    assert loop_options(wrapped) == {"observe_integral": True} and loop_options(plain) == {}
    a = rollout(plain, config, seed=3)
    b = rollout(wrapped, config.replace(observe_integral=False), seed=3)
    c = rollout(_Recorder(), config.replace(observe_integral=True), seed=3)
    assert plain.shapes == {(8,)} and reader.shapes == {(10,)}
    assert np.any(reader.last[8:] != 0)
    np.testing.assert_array_equal(a.error, b.error)  # the same plant either way
    np.testing.assert_array_equal(a.error, c.error)
    # The run's wrappers pass the reader's flag out through the error inputs and the hold.
    run_config = RunConfig(
        task=TaskSettings(observe_integral=True, agent_inputs="errors", action_hold=2)
    )
    assert loop_options(arm_controller(_Recorder(), run_config)) == {
        "integral": "trapezoid",
        "observe_integral": True,
    }
    assert loop_options(arm_controller(_Recorder(), RunConfig())) == {}
    with pytest.raises(ValueError, match="loop option"):
        LoopOptions(plain, duration=3.0)


@pytest.mark.parametrize("algo", ["sac", "cmpo"])
def test_run_with_the_integral_trains_and_evaluates(tmp_path, algo):
    config = RunConfig(task=TaskSettings(observe_integral=True, agent_inputs="errors"))
    assert make_env(config).observation_space.shape == (14,)
    raw = make_env(RunConfig(task=TaskSettings(observe_integral=True)))
    assert raw.observation_space.shape == (10,)
    run = tmp_path / "run"
    extra = TINY_CMPO if algo == "cmpo" else []
    args = ["--task.observe-integral", "--task.agent-inputs", "errors", "--task.action-hold", "2"]
    train(run, *extra, "--total-steps", "300", *args, "--train.no-progress")
    assert json.loads((run / "config.json").read_text())["task"]["observe_integral"] is True
    state = trained_agent_state(run)
    # 8 observations + 2 symlog integrals + 4 symlog errors.
    assert state["actor"]["trunk.0.weight"].shape[1] == 14
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
          "--out", str(tmp_path / "ev")])  # fmt: skip
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["controller"] == "agent" and np.isfinite(metrics["rmse"]).all()


def test_bumpless_integral_hand_computed():
    # T = 0.5 + Ki·dt·(δ e_prev + (1 − δ) e) = 0.5 + 200·0.01·(0.25·0.1 + 0.75·0.3) = 1.0
    assert bumpless_integral(0.5, 200.0, 0.1, 0.3, 0.01, 0.25) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="integral='ki-inside'"):
        TrackingConfig(integral="ki-inside")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="pid_integral="):
        TaskSettings(pid_integral="literal")  # type: ignore[arg-type]


def test_bumpless_equals_spec_integral_for_constant_gains_and_never_jumps():
    config = TrackingConfig(duration=30.0, observe_integral=True)
    spec = ManipulatorTrackingEnv(config)
    bumpless = ManipulatorTrackingEnv(config.replace(integral="bumpless"))
    spec.reset(seed=2)
    bumpless.reset(seed=2)
    ki = spec._gain_range[0][2:4] * np.exp((ACTION[2:4] + 1.0) * spec._gain_range[1][2:4])
    for _ in range(2999):  # constant gains: the same loop; the state holds Ki·I
        a, ra, _, _, ia = spec.step(ACTION)
        b, rb, _, _, ib = bumpless.step(ACTION)
        np.testing.assert_allclose(b[:8], a[:8], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(60.0 * b[8:], ki * a[8:], rtol=1e-4, atol=1e-6)  # T/τ_max
        assert rb == pytest.approx(ra, abs=1e-6)
    assert np.all(np.abs(60.0 * b[8:]) > 1.0)  # a real integral torque [N·m] at the end
    # Raise Ki to the top of the box: SPEC's Ki·I jumps by (Ki_new − Ki)·I, the bumpless
    # torque moves by Ki_new·dt·e only.
    high = ACTION.copy()
    high[2:4] = 1.0
    tau_spec = spec.step(high)[4]["torque_unclipped"] - ia["torque_unclipped"]
    tau_bumpless = bumpless.step(high)[4]["torque_unclipped"] - ib["torque_unclipped"]
    assert np.all(np.abs(tau_spec) > 10 * np.abs(tau_bumpless))
    assert np.all(np.abs(tau_bumpless) < 5.0)


def test_bumpless_run_evaluates_with_its_own_integral(tmp_path):
    run = tmp_path / "run"
    train(run, "--total-steps", "150", "--task.pid-integral", "bumpless",
          "--task.observe-integral", "--train.no-progress")  # fmt: skip
    config = json.loads((run / "config.json").read_text())["task"]
    assert config["pid_integral"] == "bumpless"
    from cmpo.evaluation.agent import load_agent_controller

    controller = load_agent_controller(run)
    assert loop_options(controller) == {"integral": "bumpless", "observe_integral": True}
    # Driven from a user's loop, the arm's 8 values without I are named as the mistake.
    with pytest.raises(ValueError, match=r"reads 10 inputs, and this observation makes 8: pass "
                       r"the arm's observation \(q, q_d, q̇, q̇_d\) with the integral I appended, "
                       r"10 values$"):  # fmt: skip
        controller.act(np.zeros(8), 0.0)
    assert controller.act(np.zeros(10), 0.0).shape == (6,)
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
          "--out", str(tmp_path / "ev")])  # fmt: skip
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert np.isfinite(metrics["rmse"]).all()


class _KiScheduler(_Recorder):
    """Raises Ki after 2 s: the two integral forms then give different loops."""

    def act(self, obs, t):
        a = ACTION.copy()
        a[2:4] = 0.8 if t >= 2.0 else -0.5
        return a


def test_rollout_runs_a_controller_in_its_own_integral_form():
    config = TrackingConfig(duration=6.0)
    spec = rollout(_KiScheduler(), config, seed=5)
    own = rollout(LoopOptions(_KiScheduler(), integral="bumpless"), config, seed=5)
    env = ManipulatorTrackingEnv(config.replace(integral="bumpless"))
    obs, _ = env.reset(seed=5)
    controller, errors, t = _KiScheduler(), [], 0.0
    while True:
        obs, _, terminated, truncated, info = env.step(controller.act(obs, t))
        t = info["t"]
        errors.append(info["error"])
        if terminated or truncated:
            break
    np.testing.assert_array_equal(own.error, np.array(errors))
    assert np.abs(own.error - spec.error).max() > 1e-3  # the forms differ once Ki moves


def test_bumpless_observation_unit_is_the_same_on_any_plant_and_literal_is_refused():
    for tau_max in (60.0, 80.0):
        config = TrackingConfig(integral="bumpless", observe_integral=True, tau_max=tau_max)
        assert config.integral_scale == 60.0
    assert TrackingConfig(observe_integral=True).integral_scale == 1.0
    with pytest.raises(ValueError, match="integral='literal'"):
        TrackingConfig(integral="literal", observe_integral=True)


def test_init_from_refuses_another_integral_form_or_observation(tmp_path, capsys):
    source = tmp_path / "source"
    train(source, "--total-steps", "60", "--train.no-progress")
    for option, name in [
        (["--task.pid-integral", "bumpless"], "task.pid_integral='trapezoid'"),
        (["--task.observe-integral"], "task.observe_integral=False"),
    ]:
        with pytest.raises(SystemExit) as err:
            train(tmp_path / "target", "--init-from", str(source), *option)
        assert err.value.code == 2 and name in capsys.readouterr().err
        assert not (tmp_path / "target").exists()
