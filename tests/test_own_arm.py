"""Your own arm through the command line: --task.arm.* / --arm.* and the torque limit."""

import dataclasses
import json

import numpy as np
import pytest

from cmpo.cli import main
from cmpo.control.gains import GainRanges
from cmpo.engine.config import ArmSettings, RunConfig, TaskSettings, to_dict
from cmpo.engine.run import arm_task, make_env, read_config
from cmpo.envs.presets import BASIC, arm_params
from cmpo.evaluation.evaluate import build_controller, evaluation_config, plant_label, smc_model
from cmpo.evaluation.rollout import rollout
from cmpo.experiments.spec import Budget, plant_args

TINY = ["--env", "basic", "--task.train-duration", "2", "--task.eval-duration", "5.5",
        "--train.eval-every", "300", "--train.learning-starts", "100", "--sac.hidden-sizes",
        "16", "16", "--sac.batch-size", "32", "--total-steps", "300",
        "--train.no-progress"]  # fmt: skip


def test_arm_settings_change_only_the_fields_set():
    assert ArmSettings().params("basic") is None
    params = ArmSettings(m2=3.0, payload=0.5).params("large-change")
    base = arm_params("large-change")
    assert (params.m2, params.payload) == (3.0, 0.5)
    assert (params.m1, params.l1, params.I2) == (base.m1, base.l1, base.I2)


def test_the_task_of_a_run_uses_its_own_arm_and_torque_limit():
    task = TaskSettings(arm=ArmSettings(payload=1.5, l2=0.8), torque_limit=25.0)
    config = RunConfig(env="small-change", task=task)
    for evaluation in (False, True):
        tracking = arm_task(config, evaluation)
        assert tracking.arm.payload == 1.5 and tracking.arm.l2 == 0.8
        assert tracking.arm.m1 == arm_params("small-change").m1
        assert (tracking.tau_min, tracking.tau_max) == (-25.0, 25.0)
    # The plant really is that arm: the env's torque stays within the limit.
    env = make_env(config)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(6, dtype=np.float32))
    assert np.all(np.abs(info["torque"]) <= 25.0) and np.any(np.abs(info["torque"]) == 25.0)


@pytest.mark.parametrize(
    ("task", "message"),
    [
        (TaskSettings(arm=ArmSettings(m2=-1.0)), "ArmParams.m2=-1.0: expected > 0"),
        (TaskSettings(arm=ArmSettings(I1=float("nan"))), r"ArmParams\.I1=nan"),
    ],
)
def test_bad_arm_values_fail_before_a_run_starts(task, message):
    with pytest.raises(ValueError, match=message):
        RunConfig(task=task)


def test_the_sliding_modes_model_follows_the_plant_not_the_options():
    # On a variant it is basic, however the variant is spelled; on your own arm it knows the
    # parameters you changed, and only those.
    plain = evaluation_config("large-change")
    restated = evaluation_config("large-change", params=ArmSettings(g=9.8).params("large-change"))
    assert smc_model(plain) == smc_model(restated) == BASIC
    mine = evaluation_config("large-change", params=ArmSettings(m2=2.5).params("large-change"))
    assert smc_model(mine) == dataclasses.replace(BASIC, m2=2.5)
    assert plant_label(mine) == "large-change (m2 2.5)"
    assert plant_label(evaluation_config(torque_limit=80.0)) == "basic (torque limit 80 N·m)"


def test_bad_torque_limit_and_arm_on_a_gymnasium_env():
    with pytest.raises(ValueError, match=r"torque_limit=0\.0"):
        TaskSettings(torque_limit=0.0)
    with pytest.raises(ValueError, match="torque_limit=inf"):
        TaskSettings(torque_limit=float("inf"))
    for task in (TaskSettings(arm=ArmSettings(m1=2.0)), TaskSettings(torque_limit=5.0)):
        with pytest.raises(ValueError, match="apply only to the arm variants"):
            RunConfig(env="Pendulum-v1", task=task)
    for bad in (-5.0, 0.0, float("nan")):
        with pytest.raises(ValueError, match=rf"torque_limit={bad!r}: expected a finite"):
            evaluation_config(torque_limit=bad)


def test_train_evaluate_and_tune_on_your_own_arm(tmp_path, capsys):
    run = tmp_path / "run"
    main(["train", *TINY, "--task.arm.payload", "0.5", "--task.torque-limit", "40",
          "--task.reward-sigma", "0.05", "--out", str(run)])  # fmt: skip
    config = read_config(run)
    assert config.task.arm.payload == 0.5 and config.task.torque_limit == 40.0
    saved = json.loads((run / "config.json").read_text())["task"]
    assert saved["arm"]["payload"] == 0.5 and saved["torque_limit"] == 40.0
    assert "sac on basic (payload 0.5, torque limit 40 N·m): " in capsys.readouterr().out

    # Evaluated on basic, the agent's run is named as trained on another arm...
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
          "--out", str(tmp_path / "ev-basic")])  # fmt: skip
    err = capsys.readouterr().err
    assert "another arm" in err and "payload 0.5 -> 0" in err and "torque limit 40 -> 60" in err
    # (its return sums SPEC's reward, not the run's: said too, as metrics.json's return and
    # eval.csv's would not compare)
    assert "sums another reward than" in err and "--reward-sigma 0.05 -> 0.35" in err
    # ... and on its own arm and reward it is not; metrics.json records the plant.
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
          "--arm.payload", "0.5", "--torque-limit", "40", "--reward-sigma", "0.05",
          "--out", str(tmp_path / "ev")])  # fmt: skip
    captured = capsys.readouterr()
    assert "another arm" not in captured.err and "another reward" not in captured.err
    assert "agent on basic (payload 0.5, torque limit 40 N·m)" in captured.out
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["arm"]["payload"] == 0.5 and metrics["torque_limit"] == 40.0
    assert metrics["arm"]["m1"] == BASIC.m1

    main(["tune-pid", "--arm.payload", "0.5", "--torque-limit", "40", "--population", "4",
          "--iterations", "1", "--starts", "1", "--duration", "6",
          "--out", str(tmp_path / "tune")])  # fmt: skip
    gains = json.loads((tmp_path / "tune" / "gains.json").read_text())
    assert gains["arm"]["payload"] == 0.5 and gains["torque_limit"] == 40.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--arm.m2", "-1"], "ArmParams.m2=-1.0: expected > 0"),
        (["--torque-limit", "-5"], "torque_limit=-5.0: expected a finite number > 0"),
    ],
)
def test_evaluate_rejects_a_bad_plant(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        main(["evaluate", *argv, "--out", str(tmp_path / "ev")])
    assert err.value.code == 2
    assert message in capsys.readouterr().err


def test_evaluate_records_the_sliding_modes_model(tmp_path):
    main(["evaluate", "--controller", "smc", "--arm.payload", "0.5", "--duration", "6",
          "--out", str(tmp_path / "smc")])  # fmt: skip
    metrics = json.loads((tmp_path / "smc" / "metrics.json").read_text())
    assert metrics["model"] == dataclasses.asdict(dataclasses.replace(BASIC, payload=0.5))


def test_sliding_mode_models_your_own_arm():
    # A 0.5 kg payload: the controller whose model knows it tracks far better than the one
    # that assumes the nominal basic arm (no disturbance, the same plant; rmse after its
    # reaching phase, which takes up to ~6 s from q(0)).
    heavy = dataclasses.replace(BASIC, payload=0.5)
    own = evaluation_config(duration=14.0, disturbance_prob=0.0, params=heavy)
    knows = build_controller("smc", own)
    assumes_basic = build_controller("smc", evaluation_config(duration=14.0))
    rmse = {}
    for name, controller in (("knows", knows), ("basic", assumes_basic)):
        record = rollout(controller, own, seed=0)
        rmse[name] = float(np.sqrt((record.error[record.t > 10.0] ** 2).mean()))
    assert rmse["knows"] < 0.2 * rmse["basic"]


def test_your_own_gain_box_from_training_to_evaluation(tmp_path, capsys):
    box = ["--task.gain-ranges.kp", "10", "6000", "5", "3000"]
    run = tmp_path / "run"
    main(["train", *TINY, *box, "--out", str(run)])
    config = read_config(run)
    wide = GainRanges(kp=((10.0, 6000.0), (5.0, 3000.0)))
    assert config.task.gain_ranges == wide and arm_task(config).gains == wide
    # An agent acts in its run's box, given or not; another box is refused.
    for extra in ([], ["--gain-ranges.kp", "10", "6000", "5", "3000"]):
        out = tmp_path / f"ev{len(extra)}"
        main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
              *extra, "--out", str(out)])  # fmt: skip
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["gain_ranges"]["kp"] == [[10.0, 6000.0], [5.0, 3000.0]]
    assert "own gain box" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["evaluate", "--controller", "agent", "--run", str(run), "--gain-ranges.kp",
              "10", "4000", "5", "2000", "--out", str(tmp_path / "bad")])  # fmt: skip
    assert "differs from the box" in capsys.readouterr().err
    # The PID is tuned inside the box it is given (the default box's tuned Kp are 3000 and
    # 1500), and gains.json says which.
    main(["tune-pid", "--gain-ranges.kp", "10", "100", "5", "50", "--population", "4",
          "--iterations", "1", "--starts", "1", "--duration", "6",
          "--out", str(tmp_path / "tune")])  # fmt: skip
    gains = json.loads((tmp_path / "tune" / "gains.json").read_text())
    assert gains["gain_ranges"]["kp"] == [[10.0, 100.0], [5.0, 50.0]]
    assert gains["Kp"][0] <= 100.0 and gains["Kp"][1] <= 50.0
    # Evaluating those gains takes the box they were tuned in from gains.json.
    main(["evaluate", "--controller", "pid", "--gains", str(tmp_path / "tune" / "gains.json"),
          "--duration", "6", "--out", str(tmp_path / "pid")])  # fmt: skip
    metrics = json.loads((tmp_path / "pid" / "metrics.json").read_text())
    assert metrics["gain_ranges"]["kp"] == [[10.0, 100.0], [5.0, 50.0]]
    assert metrics["gains"]["Kp"] == gains["Kp"]


def test_a_gain_box_override_in_the_flat_command_line_form():
    (pair,) = Budget("quick", (("task.gain_ranges.kp", (10, 6000, 5, 3000)),)).overrides
    assert pair == ("task.gain_ranges.kp", ((10.0, 6000.0), (5.0, 3000.0)))
    assert plant_args([pair]) == ["--gain-ranges.kp", "10.0", "6000.0", "5.0", "3000.0"]
    with pytest.raises(ValueError, match=r"kp=\(10, 6000, 5\): expected 2 groups"):
        Budget("quick", (("task.gain_ranges.kp", (10, 6000, 5)),))
    with pytest.raises(ValueError, match="apply only to the arm variants"):
        RunConfig(env="Pendulum-v1", task=TaskSettings(gain_ranges=GainRanges(kp=((1, 2), (1, 2)))))


def test_an_agent_acts_only_in_its_own_gain_box(tmp_path, capsys):
    run = tmp_path / "run"
    main(["train", *TINY, "--out", str(run)])  # SPEC's box
    other = GainRanges(kp=((10.0, 6000.0), (5.0, 3000.0)))
    # Through Python too, not only through the CLI.
    with pytest.raises(ValueError, match="differs from the box"):
        build_controller("agent", evaluation_config(gain_ranges=other), run)
    assert build_controller("agent", evaluation_config(), run).name == "agent"
    # Fine-tuning in another box is refused before any folder is made.
    with pytest.raises(SystemExit):
        main(["train", *TINY, "--init-from", str(run), "--task.gain-ranges.kp", "10", "6000",
              "5", "3000", "--out", str(tmp_path / "ft")])  # fmt: skip
    assert "its agent acts in the gain box" in capsys.readouterr().err
    assert not (tmp_path / "ft").exists()


@pytest.mark.parametrize(
    "kp", [[[1, 2], [3, 4], [5, 6]], [[1, 2]], [1, 2], "abc", [[1, 2, 3], [4, 5, 6]]]
)
def test_a_malformed_gain_box_in_config_json_is_named(tmp_path, kp):
    folder = tmp_path / "run"
    folder.mkdir()
    data = to_dict(RunConfig())
    data["task"]["gain_ranges"]["kp"] = kp
    (folder / "config.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"kp"):
        read_config(folder)


def test_gain_box_overrides_name_what_was_given():
    with pytest.raises(ValueError, match=r"kp=\(10, 6000\): expected 2 groups of values, or 4"):
        Budget("quick", (("task.gain_ranges.kp", (10, 6000)),))
    with pytest.raises(ValueError, match="sets a whole section"):
        Budget("quick", (("task.gain_ranges", "abc"),))
    with pytest.raises(ValueError, match="sets a whole section"):
        Budget("quick", (("task.arm", "abc"),))


OWN_REFERENCE = ["--task.trajectory.amplitude", "0.5", "0.8", "--task.trajectory.offset", "0.3",
                 "-0.2"]  # fmt: skip


def test_train_evaluate_and_tune_on_your_own_reference(tmp_path, capsys):
    from test_engine import read_csv

    from cmpo.envs.trajectory import SinusoidTrajectory

    own = SinusoidTrajectory(amplitude=(0.5, 0.8), offset=(0.3, -0.2))
    run = tmp_path / "run"
    main(["train", *TINY, *OWN_REFERENCE, "--out", str(run)])
    assert "sac on basic (own reference): " in capsys.readouterr().out
    config = read_config(run)
    assert config.task.trajectory == own
    for evaluation in (False, True):  # trained and evaluated on it
        assert arm_task(config, evaluation).trajectory == own
    assert make_env(config).unwrapped.config.trajectory == own
    # Evaluated on SPEC's reference: noted. On its own, with the run's evaluation seed and
    # duration, it reproduces eval.csv's last return: the run's evaluations tracked it too.
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "5.5",
          "--out", str(tmp_path / "spec")])  # fmt: skip
    assert "on another reference than it was trained on" in capsys.readouterr().err
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "5.5",
          "--seed", "10000", "--trajectory.amplitude", "0.5", "0.8", "--trajectory.offset",
          "0.3", "-0.2", "--out", str(tmp_path / "own")])  # fmt: skip
    captured = capsys.readouterr()
    assert "another reference" not in captured.err and "(own reference)" in captured.out
    metrics = json.loads((tmp_path / "own" / "metrics.json").read_text())
    assert metrics["task"]["trajectory"]["offset"] == [0.3, -0.2]
    last = read_csv(run / "eval.csv")[-1]
    assert metrics["return"] == pytest.approx(float(last["return"]), rel=1e-9)
    # The PID tuned on it records it; a Gymnasium env refuses it as an arm-task option.
    main(["tune-pid", "--population", "4", "--iterations", "1", "--starts", "1",
          "--duration", "6", "--trajectory.offset", "0.3", "-0.2",
          "--out", str(tmp_path / "tune")])  # fmt: skip
    gains = json.loads((tmp_path / "tune" / "gains.json").read_text())
    assert gains["trajectory"]["offset"] == [0.3, -0.2]
    pid = ["evaluate", "--controller", "pid", "--gains", str(tmp_path / "tune" / "gains.json"),
           "--duration", "6"]  # fmt: skip
    main([*pid, "--out", str(tmp_path / "pid-spec")])
    assert "was tuned on another reference than this evaluation's" in capsys.readouterr().err
    main([*pid, "--trajectory.offset", "0.3", "-0.2", "--out", str(tmp_path / "pid-own")])
    assert "another reference" not in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"task\.trajectory=.*options of the arm task"):
        RunConfig(env="Pendulum-v1", task=TaskSettings(trajectory=own))
