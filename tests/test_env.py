"""The tracking env's contract and semantics (SPEC §1-3)."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import cmpo  # noqa: F401  (registers the env)
from cmpo.control.gains import (
    GainRanges,
    action_to_gains,
    gains_to_action,
    load_gains,
    log_scaled_gains,
)
from cmpo.control.pid import integration_frozen, pid_torque, trapezoid_integral
from cmpo.envs import ENV_ID
from cmpo.envs.closed_loop import (
    SCALAR_OPS,
    LoopConstants,
    LoopState,
    pid_command,
    tracking_error,
)
from cmpo.envs.config import TrackingConfig
from cmpo.envs.reward import tracking_reward
from cmpo.envs.tracking_env import ManipulatorTrackingEnv
from cmpo.envs.trajectory import SinusoidTrajectory
from cmpo.envs.vector_env import ManipulatorTrackingVectorEnv
from cmpo.models.termination import arm_termination


def run(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(np.concatenate([obs, [r], info["disturbance"], info["torque"]]))
        if term or trunc:
            break
    return np.array(out[1:])


def test_check_env_passes():
    env = gym.make(ENV_ID, duration=1.0)
    check_env(env.unwrapped, skip_render_check=True)


def test_spaces_and_registration_kwargs():
    env = gym.make(ENV_ID, variant="large-change", disturbance_prob=0.3)
    base = env.unwrapped
    assert base.config.variant == "large-change" and base.config.disturbance_prob == 0.3
    assert env.action_space.shape == (6,) and env.action_space.dtype == np.float32
    assert env.observation_space.shape == (8,) and env.observation_space.dtype == np.float32
    assert np.all(np.isfinite(env.observation_space.low))
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [-0.5, -0.5, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0], atol=1e-7)


def test_reward_hand_computed():
    zero = ((0.0, 0.0), (0.0, 0.0))
    # mean(tanh(2(0.35 − 0.1)/2), tanh(2(0.35 − 0.2)/2)) = mean(tanh 0.25, tanh 0.15)
    expected = 0.5 * (math.tanh(0.25) + math.tanh(0.15))
    assert tracking_reward(0.1, -0.2, 5.0, 5.0, 0.35, 2.0, zero) == pytest.approx(expected)
    # The sign changes at |e| = σ; the upper bound is tanh(ςσ/2).
    assert tracking_reward(0.35, -0.35, 0, 0, 0.35, 2.0, zero) == pytest.approx(0.0, abs=1e-15)
    assert tracking_reward(0, 0, 0, 0, 0.35, 2.0, zero) == pytest.approx(math.tanh(0.35))
    assert -1.0 < tracking_reward(2.0, 2.0, 0, 0, 0.35, 2.0, zero) < -0.9
    assert tracking_reward(50.0, 50.0, 0, 0, 0.35, 2.0, zero) == pytest.approx(-1.0, abs=1e-12)
    # Velocity term ėᵀAė with A = [[1, 0.5], [0.5, 2]], ė = (0.1, 0.2): 0.01 + 0.02 + 0.08.
    a = ((1.0, 0.5), (0.5, 2.0))
    assert tracking_reward(0.1, -0.2, 0.1, 0.2, 0.35, 2.0, a) == pytest.approx(expected - 0.11)
    # An asymmetric A (the config accepts one): a12 and a21 each weigh ė1·ė2 once,
    # 0.01 + (0.3 + 0.7)·0.02 + 0.08; a12 used twice would give 0.102.
    a = ((1.0, 0.3), (0.7, 2.0))
    assert tracking_reward(0.1, -0.2, 0.1, 0.2, 0.35, 2.0, a) == pytest.approx(expected - 0.11)


def test_pid_and_antiwindup_hand_computed():
    assert trapezoid_integral(0.2, 0.1, 0.3, 0.01, 0.5) == pytest.approx(0.202)
    # δ weighs e_{t−1}: 0.2 + 0.01·(0.25·0.1 + 0.75·0.3); swapped weights would give 0.2015.
    assert trapezoid_integral(0.2, 0.1, 0.3, 0.01, 0.25) == pytest.approx(0.2025)
    # Kp·e + Ki·I + Kd·ė = 10 + 2 + 2: no two terms cancel, so each one is checked.
    assert pid_torque(100.0, 10.0, 5.0, 0.1, 0.2, 0.4) == pytest.approx(14.0)
    assert pid_torque(100.0, 10.0, 5.0, 0.1, 0.2, -0.4) == pytest.approx(10.0)
    assert integration_frozen(61.0, 0.1, -60, 60) and integration_frozen(-61.0, -0.1, -60, 60)
    assert not integration_frozen(61.0, -0.1, -60, 60) and not integration_frozen(59, 1, -60, 60)


def test_tracking_error_sign_and_gain_map_hand_computed():
    # Eq. 4 with SPEC §2's sign: e = q_d − q (the arm behind its target: a positive error).
    assert tracking_error(0.5, 0.2) == pytest.approx(0.3)
    np.testing.assert_allclose(tracking_error(np.array([1.0, -1.0]), np.array([0.5, 0.5])),
                               [0.5, -1.5])  # fmt: skip
    # K = lo·(hi/lo)^((a + 1)/2): a = 0 is the geometric mean, 10·√10 for (10, 100);
    # actions outside [−1, 1] are clipped to the box's ends.
    half = 0.5 * math.log(10.0)
    assert float(log_scaled_gains(0.0, 10.0, half, np)) == pytest.approx(10.0 * math.sqrt(10.0))
    assert float(log_scaled_gains(1.5, 10.0, half, np)) == pytest.approx(100.0)
    assert float(log_scaled_gains(-3.0, 10.0, half, SCALAR_OPS)) == pytest.approx(10.0)
    np.testing.assert_allclose(action_to_gains(np.full(6, 2.0), GainRanges()), GainRanges().high)


def test_frozen_joint_torque_uses_the_previous_integral_hand_computed():
    # SPEC §2's anti-windup: a joint whose candidate torque saturates with its error pushing
    # further keeps I_{t−1}, and its torque is recomputed with it (docs/spec-notes.md §3).
    c = LoopConstants.from_config(TrackingConfig(disturbance_prob=0.0))
    assert c.tau_max == 60.0 and not c.literal and not c.bumpless and c.anti_windup
    # Joint 1: e = e_prev = 1, ė = 0.2, I = 0.5; candidate I = 0.5 + 0.01·1 = 0.51 gives
    # 100·1 + 10·0.51 + 5·0.2 = 106.1 > 60 with e > 0: frozen, so 100 + 10·0.5 + 1 = 106.0.
    # Joint 2: e = e_prev = 0.1, ė = 0, I = 0.2 → 0.201; 10·0.1 + 2·0.201 = 1.402, not frozen.
    s = LoopState(0.0, 0.0, 0.0, 0.0, 0.5, 0.2, 1.0, 0.1, 1.0, 0.1, 0.2, 0.0, 0, 0)
    tau1, tau2, i1, i2, frozen1, frozen2 = pid_command(
        c, s, (100.0, 10.0, 10.0, 2.0, 5.0, 1.0), SCALAR_OPS
    )
    assert (frozen1, frozen2) == (True, False)
    assert (i1, i2) == (pytest.approx(0.5), pytest.approx(0.201))
    assert (tau1, tau2) == (pytest.approx(106.0), pytest.approx(1.402))


def test_first_step_torque_hand_computed(basic_env_factory):
    # e0 = q_d(0) − q0 = (0.5, 1.5), ė0 = (1, 0); I_1 = dt·e0 (trapezoid with e_{−1} = e0).
    env = basic_env_factory(disturbance_prob=0.0)
    gains = np.array([20.0, 10.0, 50.0, 4.0, 30.0, 8.0])
    env.reset(seed=0)
    _, _, _, _, info = env.step(gains_to_action(gains, env.config.gains).astype(np.float32))
    k = info["gains"]
    np.testing.assert_allclose(k, gains, rtol=1e-6)
    tau1 = k[0] * 0.5 + k[2] * 0.005 + k[4] * 1.0
    tau2 = k[1] * 1.5 + k[3] * 0.015 + k[5] * 0.0
    np.testing.assert_allclose(info["torque"], [tau1, tau2], atol=1e-9)
    assert not info["integral_frozen"].any() and not info["saturated"].any()
    # Literal Eq. 29: Ki multiplies δe_{t−1} + (1−δ)e_t (= e0 at the first step).
    lit = basic_env_factory(disturbance_prob=0.0, integral="literal")
    lit.reset(seed=0)
    _, _, _, _, info = lit.step(gains_to_action(gains, lit.config.gains).astype(np.float32))
    expected = [k[0] * 0.5 + k[2] * 0.5 + k[4], k[1] * 1.5 + k[3] * 1.5]
    np.testing.assert_allclose(info["torque_unclipped"], expected, atol=1e-9)
    np.testing.assert_allclose(info["torque"], np.clip(expected, -60, 60), atol=1e-9)


@pytest.mark.parametrize("integral", ["trapezoid", "literal"])
def test_delta_weighs_the_previous_error_over_several_steps(basic_env_factory, integral):
    # Eq. 29 with δ = 0.25, rebuilt from the errors the env reports: the previous error gets
    # weight δ and the current one 1 − δ (swapped weights, or δ = 0.5, give other torques).
    delta, dt = 0.25, 0.01
    env = basic_env_factory(disturbance_prob=0.0, delta=delta, integral=integral)
    gains = np.array([20.0, 10.0, 20.0, 4.0, 30.0, 8.0])  # no torque saturates
    action = gains_to_action(gains, env.config.gains).astype(np.float32)
    env.reset(seed=0)
    e, e_rate = np.array([0.5, 1.5]), np.array([1.0, 0.0])  # e_0, ė_0 (see above)
    e_prev, state = e.copy(), np.zeros(2)  # e_{-1} = e_0; the integral starts at 0
    for _ in range(5):
        _, _, _, _, info = env.step(action)
        k = info["gains"]
        weighted = delta * e_prev + (1 - delta) * e
        if integral == "trapezoid":
            state = state + dt * weighted
            term = state
        else:
            term = weighted
        expected = k[:2] * e + k[2:4] * term + k[4:] * e_rate
        np.testing.assert_allclose(info["torque_unclipped"], expected, rtol=1e-9, atol=1e-12)
        assert not info["saturated"].any() and not info["integral_frozen"].any()
        e_prev, e, e_rate = e, info["error"], info["error_rate"]
    assert not np.allclose(e_prev, e)  # the errors changed, so the weighting mattered


@pytest.mark.parametrize("integral", ["trapezoid", "bumpless"])
def test_saved_state_continues_the_episode_and_the_next_one(basic_env_factory, integral):
    # get_state -> JSON -> set_state on a fresh env: the same steps (disturbed), the same
    # end, and the same next episode (whose disturbance key comes from the saved generator).
    make = lambda: basic_env_factory(duration=2.0, integral=integral, observe_integral=True)  # noqa: E731
    env, twin = make(), make()
    rng = np.random.default_rng(0)
    env.reset(seed=3)
    for _ in range(137):
        env.step(rng.uniform(-1, 1, 6).astype(np.float32))
    twin.set_state(json.loads(json.dumps(env.get_state())))
    ends = 0
    for _ in range(362):  # past the ends at steps 200 and 400, into a third episode
        action = rng.uniform(-1, 1, 6).astype(np.float32)
        a, b = env.step(action), twin.step(action)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4] and np.array_equal(a[4]["disturbance"], b[4]["disturbance"])
        if a[2] or a[3]:
            ends += 1
            np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])
    assert ends == 2 and env.get_state() == twin.get_state()
    with pytest.raises(ValueError, match="with 3 loop values; expected 14"):
        twin.set_state({**env.get_state(), "loop": [0.0] * 3})
    with pytest.raises(ValueError, match="at step 900; this env's episodes have 200 steps"):
        twin.set_state({**env.get_state(), "loop": [*env.get_state()["loop"][:12], 900, 1]})


def test_saturation_freezes_integral_and_is_never_exceeded(basic_env_factory):
    env = basic_env_factory(duration=5.0)
    env.reset(seed=1)
    first = True
    saturated_steps = 0
    while True:
        _, _, term, trunc, info = env.step(np.ones(6, dtype=np.float32))
        assert np.all(np.abs(info["torque"]) <= 60.0)
        if first:  # e0 = (0.5, 1.5) > 0 with high gains: both joints saturate upward
            assert info["saturated"].all() and info["integral_frozen"].all()
            np.testing.assert_array_equal(info["torque"], [60.0, 60.0])
            assert np.all(info["torque_unclipped"] > 60.0)
            first = False
        saturated_steps += info["saturated"].any()
        if term or trunc:
            break
    assert saturated_steps > 0


def test_disturbance_frequency_bounds_and_seeding(basic_env_factory):
    p = 0.75
    env = basic_env_factory(duration=20.0, disturbance_prob=p)
    actions = np.zeros((2000, 6), dtype=np.float32)
    a = run(env, actions, seed=5)
    d = a[:, -4:-2]
    n = d.size
    freq = np.mean(d != 0)
    assert abs(freq - p) < 3 * math.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(d) <= 2.0) and np.abs(d).max() > 1.9
    assert abs(np.mean(d[d != 0])) < 0.1  # centred uniform
    np.testing.assert_array_equal(a, run(env, actions, seed=5))  # same seed, same trajectory
    b = run(env, actions, seed=6)
    assert np.mean(b[:, -4:-2] != d) > 0.5  # another seed: another disturbance
    none = run(basic_env_factory(duration=2.0, disturbance_prob=0.0), actions[:200], seed=5)
    assert np.all(none[:, -4:-2] == 0)
    # Two episodes of one seeded env draw different disturbances.
    env.reset(seed=9)
    first = run_on(env, actions[:100])
    env.reset()
    assert not np.array_equal(first, run_on(env, actions[:100]))


def run_on(env, actions):
    return np.array([env.step(a)[4]["disturbance"] for a in actions])


def test_truncation_not_termination(basic_env_factory):
    env = basic_env_factory(duration=0.5)
    env.reset(seed=0)
    for k in range(50):
        _, _, term, trunc, info = env.step(np.zeros(6, dtype=np.float32))
        assert not term
        assert trunc == (k == 49)
    assert info["t"] == pytest.approx(0.5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6, dtype=np.float32))
    assert TrackingConfig().episode_steps == 5000
    assert TrackingConfig(duration=30.0).episode_steps == 3000


def test_divergence_terminates_with_finite_observation():
    # Derivative gains far past the sampled loop's stability limit, no saturation to save it.
    ranges = GainRanges(kd=((2000.0, 4000.0), (2000.0, 4000.0)))
    env = ManipulatorTrackingEnv(gains=ranges, tau_min=-1e9, tau_max=1e9, duration=5.0)
    obs, _ = env.reset(seed=0)
    for _ in range(500):
        obs, r, term, trunc, info = env.step(np.ones(6, dtype=np.float32))
        assert np.all(np.isfinite(obs))
        assert all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in info.values())
        if term or trunc:
            break
    assert term and not trunc and info["diverged"]
    assert r == env.config.reward_lower_bound == -1.0
    assert env.observation_space.contains(obs)
    # The world model's termination function flags the observed divergence too.
    assert arm_termination(torch.as_tensor(obs)[None], env.config.velocity_limit).item()


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([1.5, 0, 0, 0, 0, 0], dtype=np.float32), "1.5 at index"),
        (np.array([0, np.nan, 0, 0, 0, 0], dtype=np.float32), "nan at index"),
        (np.zeros(5, dtype=np.float32), "shape"),
    ],
)
def test_bad_actions_are_named(basic_env_factory, action, match):
    env = basic_env_factory()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match) as err:
        env.step(action)
    assert "expected" in str(err.value)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"variant": "medium"}, "unknown variant 'medium'.*basic"),
        ({"dt": -0.01}, "dt=-0.01.*> 0"),
        ({"duration": 0.0}, "duration=0.0"),
        ({"duration": 0.001}, "duration=0.001.*at least one step"),
        ({"disturbance_prob": 1.5}, r"disturbance_prob=1.5.*\[0, 1\]"),
        ({"integral": "euler"}, "integral='euler'"),
        ({"tau_min": 10.0, "tau_max": 5.0}, "tau_min < tau_max"),
        ({"velocity_weight": ((-1.0, 0.0), (0.0, 0.0))}, "semi-definite"),
        ({"colour": "red"}, "unknown env argument"),
    ],
)
def test_bad_config_is_named(overrides, match):
    with pytest.raises((ValueError, TypeError), match=match):
        gym.make(ENV_ID, **overrides)


def test_gain_mapping_round_trip_and_bad_gains_file(tmp_path):
    ranges = GainRanges()
    np.testing.assert_allclose(
        action_to_gains(np.zeros(6), ranges), np.sqrt(ranges.low * ranges.high)
    )
    a = np.random.default_rng(0).uniform(-1, 1, 6)
    np.testing.assert_allclose(gains_to_action(action_to_gains(a, ranges), ranges), a)
    with pytest.raises(ValueError, match="Kp1=5000 not in"):
        gains_to_action([5000.0, 10, 10, 10, 30, 10], ranges)
    for action in ([0.0] * 5, [math.nan] * 6):
        with pytest.raises(ValueError, match="expected 6 finite values"):
            action_to_gains(action, ranges)
    bad = tmp_path / "gains.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_gains(bad)
    bad.write_text(json.dumps({"Kp": [1.0, 2.0], "Ki": [1.0]}))
    with pytest.raises(ValueError, match="expected"):
        load_gains(bad)
    bad.write_text(json.dumps({"Kp": [1.0, 2.0], "Ki": [1.0, "x"], "Kd": [1.0, 2.0]}))
    with pytest.raises(ValueError, match=r"Ki=\[1.0, 'x'\]"):
        load_gains(bad)
    with pytest.raises(ValueError, match="does not exist"):
        load_gains(tmp_path / "missing.json")


def test_a_step_whose_integration_blows_up_ends_as_a_saturated_divergence():
    # 1e305 N·m on a 1e300 actuator: RK4 overflows (math.cos(inf)); the step reports the
    # torque as saturated by Eq. 12, the reward's lower bound and a divergence, no NaN.
    env = ManipulatorTrackingEnv(TrackingConfig(tau_min=-1e300, tau_max=1e300, duration=1.0))
    env.reset(seed=0)
    obs, reward, terminated, _, info = env.step_torque(np.array([1e305, -1e305]))
    assert terminated and info["diverged"] and reward == env.config.reward_lower_bound
    np.testing.assert_array_equal(info["torque"], [1e300, -1e300])
    assert info["saturated"].all() and np.all(np.isfinite(obs))


def test_reset_options_set_initial_state(basic_env_factory):
    env = basic_env_factory()
    obs, _ = env.reset(seed=0, options={"q0": [0.1, 0.2], "qd0": [0.0, 0.5]})
    np.testing.assert_allclose(obs[[0, 1, 4, 5]], [0.1, 0.2, 0.0, 0.5], atol=1e-7)
    with pytest.raises(ValueError, match="q0"):
        env.reset(options={"q0": [np.inf, 0.0]})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"speed": 1})
    # Beyond the observation box (clipped there) or the divergence limit: named.
    with pytest.raises(ValueError, match=r"q0=\[100\.0, 0\.0\]: expected .* ±position_bound=32"):
        env.reset(options={"q0": [100.0, 0.0]})
    with pytest.raises(ValueError, match=r"qd0=\[0\.0, -60\.0\]: .* ±velocity_limit=50"):
        env.reset(options={"qd0": [0.0, -60.0]})


def test_a_reference_whose_acceleration_overflows_is_refused():
    # amplitude · frequency = 0 passes the speed bound; q̈_d = −a·ω²·sin(·) would be 0·inf.
    with pytest.raises(ValueError, match=r"amplitude·frequency² overflows"):
        SinusoidTrajectory(frequency=(1e308, 1.0), amplitude=(1e-300, 1.0))
    assert SinusoidTrajectory(amplitude=[1, 1]).amplitude == (1.0, 1.0)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"trajectory": SinusoidTrajectory(offset=(40.0, 0.0))},
            r"\|q_d\| = 41 rad .* below position_bound=32",
        ),
        (
            {"trajectory": SinusoidTrajectory(frequency=(100.0, 1.0))},
            r"\|q̇_d\| = 100 rad/s .* velocity_limit=50",
        ),
        ({"trajectory": SinusoidTrajectory(offset=(31.0, 0.0))}, r"\|q_d\| = 32 rad"),  # on it
        ({"q0": (0.0, -33.0)}, r"q0=\(0\.0, -33\.0\): expected angles within ±position_bound=32"),
        ({"qd0": (51.0, 0.0)}, r"qd0=\(51\.0, 0\.0\): expected speeds below velocity_limit=50"),
    ],
)
def test_a_task_outside_the_observation_box_or_the_divergence_limit_is_refused(changes, message):
    # Accepted before, such a task was clipped silently in the observation (offset 40, q0 100)
    # or ended every episode at its first step (a 100 rad/s reference).
    with pytest.raises(ValueError, match=message):
        TrackingConfig(**changes)


def single_envs_like_vector(num, seed, actions, **overrides):
    """Step N single envs as a NEXT_STEP vector env would."""
    envs = [ManipulatorTrackingEnv(**overrides) for _ in range(num)]
    obs = [e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]
    done = [False] * num
    rows = []
    for a in actions:
        step = []
        for i, e in enumerate(envs):
            if done[i]:
                o, _ = e.reset()
                r, term, trunc = 0.0, False, False
            else:
                o, r, term, trunc, _ = e.step(a[i])
            done[i] = term or trunc
            step.append((o, r, term, trunc))
        rows.append(step)
    return np.array(obs), rows


def test_vector_env_equals_single_envs_with_autoreset():
    num, seed = 6, 11
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (160, num, 6)).astype(np.float32)
    actions[:, :3] = rng.uniform(-1, -0.8, (160, 3, 6))  # gentle gains: these arms truncate
    # Short episodes and a low velocity limit: truncations and divergences both happen.
    overrides = {"duration": 0.5, "velocity_limit": 3.0}
    obs0, rows = single_envs_like_vector(num, seed, actions, **overrides)
    venv = gym.make_vec(ENV_ID, num_envs=num, vectorization_mode="vector_entry_point", **overrides)
    assert isinstance(venv.unwrapped, ManipulatorTrackingVectorEnv)
    vobs, _ = venv.reset(seed=seed)
    np.testing.assert_array_equal(vobs, obs0)
    n_term = n_trunc = 0
    # numpy's SIMD trig and libm's may differ in the last bit: equal up to rounding.
    for a, step in zip(actions, rows, strict=True):
        o, r, term, trunc, _ = venv.step(a)
        np.testing.assert_allclose(o, np.array([s[0] for s in step]), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(r, np.array([s[1] for s in step]), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(term, np.array([s[2] for s in step]))
        np.testing.assert_array_equal(trunc, np.array([s[3] for s in step]))
        n_term += term.sum()
        n_trunc += trunc.sum()
    assert n_term > 0 and n_trunc > 0


def test_vector_env_infos_and_errors():
    venv = ManipulatorTrackingVectorEnv(3, duration=0.02)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((3, 6)))
    venv.reset(seed=0)
    for envs in (venv, ManipulatorTrackingVectorEnv(1)):  # the caller's array is never modified
        envs.reset(seed=0)
        actions = np.full((envs.num_envs, 6), 0.25)
        envs.step(actions)
        assert np.all(actions == 0.25)
    venv.reset(seed=0)
    _, _, _, trunc, info = venv.step(np.zeros((3, 6)))
    assert info["torque"].shape == (3, 2) and info["_torque"].all()
    _, _, _, trunc, info = venv.step(np.zeros((3, 6)))
    assert trunc.all()
    _, r, _, _, info = venv.step(np.full((3, 6), 7.0))  # autoreset step: actions ignored
    assert not info["_torque"].any() and np.all(r == 0)
    with pytest.raises(ValueError, match=r"7\.0 at index"):
        venv.step(np.full((3, 6), 7.0))
    with pytest.raises(ValueError, match=r"expected \(3, 6\)"):
        venv.step(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="num_envs"):
        ManipulatorTrackingVectorEnv(0)
