"""Classical controllers, PID tuning and evaluation metrics."""

import dataclasses
import math
import re

import numpy as np
import pytest

from cmpo.control.fixed_pid import FixedGainPID, default_gains
from cmpo.control.gains import GainRanges, gains_to_action
from cmpo.control.sliding_mode import SlidingModeConfig, SlidingModeController, sliding_mode_torque
from cmpo.control.tuning import TuneConfig, objective, score_actions, tune_pid
from cmpo.envs.config import TrackingConfig
from cmpo.envs.dynamics import TwoLinkArm
from cmpo.envs.presets import arm_params
from cmpo.envs.trajectory import SinusoidTrajectory
from cmpo.evaluation.evaluate import evaluate
from cmpo.evaluation.metrics import METRIC_KEYS, record_metrics, steady_start, tracking_metrics
from cmpo.evaluation.rollout import rollout


def metrics_of(controller, **overrides):
    config = TrackingConfig(duration=overrides.pop("duration", 30.0), **overrides)
    r = rollout(controller, config, seed=0)
    return r, tracking_metrics(r.t, r.error, r.torque, r.saturated, r.reward, config.dt)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"phi": math.nan}, "phi=nan: expected a finite number > 0"),
        ({"lam": (-10.0, 10.0)}, "lam=(-10.0, 10.0): expected two finite numbers > 0"),
        ({"lam": (10.0,)}, "lam=(10.0,): expected two"),
        ({"k": (math.inf, 5.0)}, "k=(inf, 5.0): expected two"),
        ({"model_error": -1.0}, "model_error=-1.0: expected a finite number > -1"),
    ],
)
def test_sliding_mode_config_refuses_gains_without_a_sliding_mode(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        SlidingModeConfig(**kwargs)


def test_sliding_mode_config_takes_numpy_numbers():
    config = SlidingModeConfig(
        lam=np.array([10.0, 10.0]), k=(np.int64(5), 5), phi=np.float32(0.1),
        model_error=np.float32(0.2),
    )  # fmt: skip
    assert float(config.phi) == pytest.approx(0.1)


def test_controllers_name_a_wrong_argument():
    with pytest.raises(ValueError, match=r"gains='abc': expected 6 numbers"):
        FixedGainPID("abc")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"ranges='x': expected a GainRanges"):
        FixedGainPID(ranges="x")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"nominal='basic': expected an ArmParams"):
        SlidingModeController(nominal="basic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"trajectory phase=\('a', 0\): expected two finite"):
        SinusoidTrajectory(phase=("a", 0))  # type: ignore[arg-type]


def test_sliding_mode_torque_hand_computed():
    arm = TwoLinkArm(arm_params("basic"))
    q, qd = np.array([0.2, -0.095]), np.array([0.5, 0.3])
    q_des, qd_des, qdd_des = np.array([0.25, -0.1]), np.array([0.4, 0.3]), np.array([1.0, -2.0])
    lam, k, phi = np.array([10.0, 10.0]), np.array([20.0, 5.0]), 0.1
    # e = q − q_d = (−0.05, 0.005), ė = (0.1, 0), s = ė + Λe = (−0.4, 0.05): joint 1 saturates
    # the boundary layer (sat = −1), joint 2 is inside it (sat = s/φ = 0.5).
    qd_r = np.array([0.9, 0.25])  # q̇_d − Λe
    qdd_r = np.array([0.0, -2.0])  # q̈_d − Λė
    expected = (
        arm.mass_matrix(q) @ qdd_r
        + arm.coriolis(q, qd) @ qd_r
        + arm.gravity(q)
        - k * np.array([-1.0, 0.5])
    )
    got = sliding_mode_torque(arm, q, qd, q_des, qd_des, qdd_des, lam, k, phi)
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_sliding_mode_tracks_and_degrades_with_model_error():
    rmse = []
    for eps in (0.0, 0.2, 0.4):
        r, m = metrics_of(SlidingModeController(SlidingModeConfig(model_error=eps)))
        assert not r.diverged
        rmse.append(m["rmse"].mean())
    assert rmse[0] < 2e-3  # exact model: about a millirad
    assert rmse[0] < rmse[1] < rmse[2]


def test_a_sliding_mode_controller_on_another_reference_is_refused():
    # Its feed-forward q̈_d comes from its own trajectory: on an env tracking another one it
    # would silently track worse (a first user's 3.9 against 0.21 mrad).
    other = SinusoidTrajectory(
        amplitude=(0.5, 0.8), frequency=(2, 0.5), phase=(0, 0), offset=(0.3, -0.2)
    )
    config = TrackingConfig(duration=6.0, trajectory=other)
    with pytest.raises(ValueError, match=r"the controller follows the reference .* the env tracks"):
        rollout(SlidingModeController(), config, 0)
    assert not rollout(SlidingModeController(trajectory=other), config, 0).diverged
    # Wrapped (held, with loop options), it is checked all the same; SPEC's reference given
    # as lists of ints is SPEC's reference.
    from cmpo.envs.hold import HeldController

    with pytest.raises(ValueError, match="the controller follows the reference"):
        rollout(HeldController(SlidingModeController(), 2), config, 0)
    spec_as_lists = SinusoidTrajectory(amplitude=[1, 1], phase=[0, math.pi / 2])
    assert spec_as_lists == SinusoidTrajectory() and spec_as_lists.amplitude == (1.0, 1.0)
    rollout(SlidingModeController(trajectory=spec_as_lists), TrackingConfig(duration=0.5), 0)


def test_metrics_json_records_every_task_change(tmp_path):
    # Two evaluations on different references, start states or actuators never read the
    # same: what metrics.json has no key of its own for goes under "task", and an asymmetric
    # actuator records both limits (torque_limit alone is tau_max).
    other = SinusoidTrajectory(offset=(0.3, -0.2))
    config = TrackingConfig(
        duration=6.0, tau_min=-20.0, trajectory=other, q0=(0.0, 0.0), anti_windup=False
    )
    metrics = evaluate(FixedGainPID(), config, 0, tmp_path / "own")
    assert metrics["torque_limits"] == [-20.0, 60.0] and metrics["torque_limit"] == 60.0
    from cmpo.evaluation.evaluate import plant_label

    assert plant_label(config) == "basic (torque limits [-20, 60] N·m, own reference)"
    assert metrics["task"] == {
        "q0": [0.0, 0.0],
        "trajectory": {
            "amplitude": [1.0, 1.0],
            "frequency": [1.0, 1.0],
            "phase": [0.0, math.pi / 2],
            "offset": [0.3, -0.2],
        },
        "anti_windup": False,
    }
    spec = evaluate(FixedGainPID(), TrackingConfig(duration=6.0), 0, tmp_path / "spec")
    assert "task" not in spec and "torque_limits" not in spec


def test_evaluate_names_a_controller_without_name_or_mode_before_it_runs(tmp_path):
    class Nameless:
        mode = "gains"

        def reset(self):
            pass

        def act(self, obs, t):
            return np.zeros(6)

    with pytest.raises(ValueError, match=r"Nameless\.name=None: a controller needs name = a str"):
        evaluate(Nameless(), TrackingConfig(duration=6.0), 0, tmp_path / "x")
    assert not (tmp_path / "x").exists()  # refused before the episode and the folder
    named = Nameless()
    named.name, named.mode = "mine", "force"
    with pytest.raises(ValueError, match=r"Nameless\.mode='force': .* 'gains' or 'torque'"):
        evaluate(named, TrackingConfig(duration=6.0), 0, tmp_path / "x")


def test_shipped_pid_gains_track_and_need_antiwindup():
    gains = default_gains()
    ranges = GainRanges()
    assert np.all(gains >= ranges.low * (1 - 1e-9)) and np.all(gains <= ranges.high * (1 + 1e-9))
    r, m = metrics_of(FixedGainPID())
    assert not r.diverged and m["rmse"].max() < 5e-3
    r_off, m_off = metrics_of(FixedGainPID(), anti_windup=False)
    # Without conditional integration the integral winds up: divergence or a far worse error.
    assert r_off.diverged or m_off["rmse"].max() > 20 * m["rmse"].max()


def test_metrics_hand_computed():
    t = np.array([4.0, 5.0, 6.0, 7.0])
    e = np.array([[10.0, 1.0], [1.0, -2.0], [-3.0, 2.0], [0.0, 0.0]])
    tau = np.array([[1.0, 0.0], [3.0, 0.0], [-1.0, 2.0], [-1.0, 2.0]])
    sat = np.array([[True, False], [False, False], [False, True], [False, False]])
    reward = np.array([0.1, 0.2, 0.3, -0.1])
    m = tracking_metrics(t, e, tau, sat, reward, dt=0.5)
    np.testing.assert_allclose(m["rmse"], [np.sqrt(10 / 3), np.sqrt(8 / 3)])
    np.testing.assert_allclose(m["max_abs_error"], [3.0, 2.0])
    np.testing.assert_allclose(m["iae"], [7.0, 2.5])
    np.testing.assert_allclose(m["input_cost"], [3.0, 2.0])
    np.testing.assert_allclose(m["input_fluctuation"], [2.0, 2.0 / 3])
    assert m["saturation_fraction"] == 0.5
    assert m["return"] == pytest.approx(0.5)
    assert set(m) == set(METRIC_KEYS)
    with pytest.raises(ValueError, match="transient"):
        tracking_metrics(t[:1], e[:1], tau[:1], sat[:1], reward[:1], dt=0.5)


def test_a_run_diverging_inside_the_transient_is_scored_from_its_start(tmp_path):
    # Derivative gains far past the sampled loop's stability limit, no saturation to save it.
    ranges = GainRanges(kd=((2000.0, 4000.0), (2000.0, 4000.0)))
    config = TrackingConfig(gains=ranges, tau_min=-1e9, tau_max=1e9, duration=30.0)

    class MaxGains:
        name, mode = "max", "gains"

        def reset(self):
            pass

        def act(self, obs, t):
            return np.ones(6, dtype=np.float32)

    record = rollout(MaxGains(), config, seed=0)
    assert record.diverged and record.t[-1] < 5.0
    assert steady_start(record.t, record.diverged) == 0.0
    m = record_metrics(record, config.dt)
    np.testing.assert_allclose(m["rmse"], np.sqrt(np.mean(record.error**2, axis=0)))
    assert all(np.all(np.isfinite(v)) for v in m.values())
    metrics = evaluate(MaxGains(), config, 0, tmp_path / "ev")
    assert metrics["diverged"] and np.all(np.isfinite(metrics["rmse"]))
    # A run that did not diverge but is too short is still the caller's error.
    with pytest.raises(ValueError, match="transient"):
        tracking_metrics(record.t, record.error, record.torque, record.saturated, record.reward,
                         config.dt, transient=steady_start(record.t, diverged=False))  # fmt: skip


def test_batched_scoring_matches_single_rollouts():
    config = TrackingConfig(duration=8.0)
    actions = np.array([[0.5, 0.5, 0.0, 0.0, 0.0, 0.0], [-0.5, -0.5, -0.5, -0.5, 0.2, 0.2]])
    scores = score_actions(actions, config, seeds=(3, 4))
    for b, a in enumerate(actions):
        pid = FixedGainPID(
            config.gains.low
            * (config.gains.high / config.gains.low)
            ** ((a.astype(np.float32).astype(float) + 1) / 2)
        )
        for s_i, seed in enumerate((3, 4)):
            r = rollout(pid, config, seed)
            m = tracking_metrics(r.t, r.error, r.torque, r.saturated, r.reward, config.dt)
            np.testing.assert_allclose(scores["rmse"][b, s_i], m["rmse"], rtol=1e-5)
    values = objective(scores, max_saturation=1.0)
    np.testing.assert_allclose(values, scores["rmse"].mean(axis=(1, 2)))
    infeasible = objective(scores, max_saturation=-1.0)
    assert np.all(infeasible > 1.0)


def test_tuning_improves_on_its_start():
    config = TrackingConfig(duration=6.0)
    tune = TuneConfig(seeds=(0,), population=8, elites=2, iterations=2, starts=1)
    result = tune_pid(config, tune)
    start = objective(score_actions(np.zeros((1, 6)), config, (0,)), tune.max_saturation)[0]
    # The start is always scored and the best is kept, so `<=` would hold by construction:
    # the search must find a clearly better point (measured: 0.018 against 0.035).
    assert result["objective"] < 0.75 * start
    assert set(result) >= {"Kp", "Ki", "Kd", "objective", "tuning"}
    with pytest.raises(ValueError, match="elites=9 > population=8"):
        TuneConfig(population=8, elites=9)


def test_a_candidate_that_diverges_early_does_not_zero_the_others_scores():
    # The vector env restarts a diverged arm, so its clock restarts: scoring every arm by
    # the first arm's time gave all the others rmse 0 ("feasible", objective 0) whenever the
    # first (the search's current mean) diverged inside the transient.
    light = dataclasses.replace(arm_params("basic"), m2=0.3, l2=0.3, lc2=0.15, I2=0.005)
    config = TrackingConfig(params=light, duration=6.0)
    unstable = gains_to_action(default_gains(), GainRanges())  # basic's gains: too high here
    actions = np.array([unstable, -np.ones(6)])
    batch = score_actions(actions, config, (100,))
    alone = score_actions(actions[1:], config, (100,))
    assert batch["diverged"][:, 0].tolist() == [True, False]
    assert alone["rmse"][0, 0, 0] > 0.1  # the weakest gains track this arm badly
    np.testing.assert_allclose(batch["rmse"][1], alone["rmse"][0])
    np.testing.assert_allclose(batch["saturation_after"][1], alone["saturation_after"][0])


def test_tuning_with_no_stable_candidate_says_so():
    light = dataclasses.replace(arm_params("basic"), m2=0.3, l2=0.3, lc2=0.15, I2=0.005)
    high = GainRanges(
        kp=((2900.0, 3000.0), (1400.0, 1500.0)),
        ki=((2900.0, 3000.0), (1400.0, 1500.0)),
        kd=((140.0, 150.0), (30.0, 35.0)),
    )
    config = TrackingConfig(params=light, duration=6.0, gains=high)
    tune = TuneConfig(seeds=(0,), population=4, elites=2, iterations=1, starts=1)
    with pytest.raises(
        ValueError, match=r"every candidate PID diverged .*lower the box with --gain-ranges"
    ):
        tune_pid(config, tune)


def test_tuning_refuses_an_episode_that_ends_inside_the_transient():
    from cmpo.control.tuning import check_tuning_duration

    check_tuning_duration(TrackingConfig(duration=5.0))  # its last step ends at t = 5 s
    with pytest.raises(ValueError, match=r"duration=4\.99: a run of 4\.99 s has no samples"):
        tune_pid(TrackingConfig(duration=4.99), TuneConfig(population=2, elites=1, iterations=1))
