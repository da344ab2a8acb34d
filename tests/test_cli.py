"""The command line end to end on short durations."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from cmpo.cli import main
from cmpo.evaluation.metrics import METRIC_KEYS


def test_evaluate_pid_writes_the_three_files(tmp_path, capsys):
    main(
        [
            "evaluate",
            "--controller",
            "pid",
            "--env",
            "basic",
            "--duration",
            "6",
            "--seed",
            "1",
            "--out",
            str(tmp_path / "pid"),
        ]
    )
    out = tmp_path / "pid"
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(METRIC_KEYS) <= set(metrics)
    assert metrics["controller"] == "pid" and metrics["env"] == "basic" and metrics["seed"] == 1
    assert set(metrics["gains"]) == {"Kp", "Ki", "Kd"} and len(metrics["rmse"]) == 2
    rows = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert len(rows) == 600
    for col in ("t", "q_1", "q_2", "q_d_1", "q_d_2", "e_1", "e_2", "tau_1", "tau_2"):
        assert col in rows.dtype.names
    np.testing.assert_allclose(rows["e_1"], rows["q_d_1"] - rows["q_1"], atol=1e-8)
    # the applied torque is the commanded one saturated (Eq. 12), and the metrics are the
    # trajectory's (rmse after the 5 s transient, the input cost over the whole run)
    for j in (1, 2):
        tau, cmd = rows[f"tau_{j}"], rows[f"tau_cmd_{j}"]
        np.testing.assert_allclose(tau, np.clip(cmd, -60.0, 60.0), rtol=1e-8)
        steady = rows["e_" + str(j)][rows["t"] >= 5.0]
        np.testing.assert_allclose(np.sqrt(np.mean(steady**2)), metrics["rmse"][j - 1], rtol=1e-6)
        np.testing.assert_allclose(np.mean(tau**2), metrics["input_cost"][j - 1], rtol=1e-6)
    assert np.any(np.abs(rows["tau_cmd_1"]) > 60.0)  # the clip was exercised
    assert (out / "tracking.png").stat().st_size > 10_000
    assert "rmse" in capsys.readouterr().out


def test_evaluate_smc_with_model_error(tmp_path):
    rmse = {}
    for env, error in (("basic", "0"), ("basic", "0.2"), ("small-change", "0.2")):
        out = tmp_path / f"{env}-{error}"
        main(["evaluate", "--controller", "smc", "--model-error", error, "--duration", "6",
              "--disturbance-prob", "0.5", "--env", env, "--out", str(out)])  # fmt: skip
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["model_error"] == float(error) and metrics["disturbance_prob"] == 0.5
        assert metrics["env"] == env and "gains" not in metrics
        rmse[env, error] = float(np.mean(metrics["rmse"]))
    # The model error reaches the controller: on basic, whose parameters are the controller's
    # nominal model, 20 % error tracks clearly worse than the exact model (same seed). (On
    # small-change the heavier plant is closer to the overestimated model, so no order there.)
    assert rmse["basic", "0.2"] > 1.5 * rmse["basic", "0"]


def test_tune_pid_writes_gains_json(tmp_path):
    main(
        [
            "tune-pid",
            "--env",
            "basic",
            "--duration",
            "6",
            "--population",
            "4",
            "--iterations",
            "1",
            "--starts",
            "1",
            "--seed",
            "3",
            "--out",
            str(tmp_path),
        ]
    )
    gains = json.loads((tmp_path / "gains.json").read_text())
    assert all(len(gains[k]) == 2 for k in ("Kp", "Ki", "Kd"))
    tuning = gains["tuning"]
    assert {k: tuning[k] for k in ("population", "elites", "iterations", "starts", "seed")} == {
        "population": 4, "elites": 2, "iterations": 1, "starts": 1, "seed": 3
    }  # fmt: skip
    main(
        [
            "evaluate",
            "--gains",
            str(tmp_path / "gains.json"),
            "--duration",
            "6",
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    written = json.loads((tmp_path / "ev" / "metrics.json").read_text())["gains"]
    for key in ("Kp", "Ki", "Kd"):
        np.testing.assert_allclose(written[key], gains[key], err_msg=key)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--controller", "agent"], "needs --run"),
        (["evaluate", "--controller", "smc", "--run", "/some/run"], "--run applies only"),
        (["evaluate", "--model-error", "0.1"], "only to the model-based controller"),
        (["evaluate", "--duration", "2"], "transient"),
        (["evaluate", "--controller", "smc", "--model-error", "inf"], "model_error"),
        (["evaluate", "--duration", "-1"], "duration=-1.0"),
        (["evaluate", "--disturbance-prob", "2"], "disturbance_prob=2.0"),
        (["evaluate", "--duration", "1e7"], "accepted at most 1,000,000 steps per episode"),
        (["evaluate", "--reward-sigma", "0"], "--reward-sigma 0.0: expected a finite number > 0"),
        (["tune-pid", "--population", "1"], "--population 1: expected an integer >= 2"),
        (["experiment", "ablation", "--seeds", "100000000"], "expected an integer in [1, 1,000]"),
        (["evaluate", "--reward-tail", "2"], "--reward-tail 2.0: expected a finite number in"),
    ],
)
def test_bad_input_exits_with_a_clear_message(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        main([*argv, "--out", str(tmp_path / "x")])
    assert err.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--sac.gamma", "2"], "--sac.gamma: SACConfig.gamma=2.0; accepted: a float in [0, 1]"),
        (["--algo", "cmpo", "--cmpo.xi-max", "3"], "--cmpo.xi-max: CMPOSettings.xi_max=3.0;"),
        (["--total-steps", "-5"], "--total-steps: RunConfig.total_steps=-5: expected"),
        (
            ["--total-steps", "1000000000"],
            "total_steps=1000000000: expected an integer from 1 "
            "to 999_999_999 (checkpoint folders are named by the env step in nine digits)",
        ),
        (["--model-trainer.patience", "0"], "--model-trainer.patience: TrainerConfig.patience=0"),
        (["--task.arm.m1", "-3"], "--task.arm.m1: ArmParams.m1=-3.0: expected > 0"),
    ],
)
def test_a_config_sections_own_error_is_reported_as_cmpos(tmp_path, capsys, argv, message):
    # the section's __post_init__ message, on one line, led by the option, without tyro's
    # internal field names
    with pytest.raises(SystemExit) as err:
        main(["train", "--env", "basic", *argv, "--out", str(tmp_path / "x")])
    assert err.value.code == 2
    stderr = capsys.readouterr().err
    assert stderr.startswith("cmpo: error: ")
    assert message in stderr and "tyro" not in stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    ("command", "hint"),
    [
        ("run_train", "`cmpo train --resume {out}` continues the run from its latest checkpoint"),
        ("run_experiment_command", "the same command continues the experiment"),
    ],
)
def test_an_interrupt_exits_130_with_how_to_continue(tmp_path, capsys, monkeypatch, command, hint):
    def interrupted(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(f"cmpo.cli.{command}", interrupted)
    out = tmp_path / "a run"  # quoted in the hint
    argv = ["train"] if command == "run_train" else ["experiment", "ablation"]
    if command == "run_train":  # before its folder exists nothing can resume: no hint
        with pytest.raises(SystemExit) as err:
            main([*argv, "--out", str(out)])
        assert err.value.code == 130 and capsys.readouterr().err == "cmpo: interrupted\n"
        _run_folder(out)  # a started run: it resumes
    with pytest.raises(SystemExit) as err:
        main([*argv, "--out", str(out)])
    assert err.value.code == 130
    stderr = capsys.readouterr().err
    assert stderr.startswith("cmpo: interrupted; ") and hint.format(out=f"'{out}'") in stderr
    assert "Traceback" not in stderr


def test_bad_gains_file_and_unknown_variant(tmp_path, capsys):
    bad = tmp_path / "gains.json"
    bad.write_text('{"Kp": [1, 2]}')
    with pytest.raises(SystemExit):
        main(["evaluate", "--gains", str(bad), "--out", str(tmp_path / "x")])
    assert "has no Ki, Kd: expected" in capsys.readouterr().err  # names what is missing
    with pytest.raises(SystemExit):
        main(["evaluate", "--env", "medium", "--out", str(tmp_path / "x")])
    assert "medium" in capsys.readouterr().err


def test_installed_entry_point_runs():
    done = subprocess.run(
        [sys.executable, "-m", "cmpo.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "evaluate" in done.stdout and "tune-pid" in done.stdout


def _config_field_names() -> set[str]:
    import dataclasses

    from cmpo.engine.config import RunConfig

    names, todo = set(), [RunConfig()]
    while todo:
        config = todo.pop()
        for f in dataclasses.fields(config):
            names.add(f.name)
            value = getattr(config, f.name)
            if dataclasses.is_dataclass(value):  # a section, however its default is built
                todo.append(value)
    return names


@pytest.mark.parametrize("command", ["train", "evaluate", "tune-pid", "experiment"])
def test_help_names_options_not_config_fields_or_sphinx_markup(command, capsys, monkeypatch):
    # The options' texts are the config fields' docstrings; a user types flags, so a text
    # that points at another setting names its flag (`--task.pid-integral bumpless`), not
    # the Python field (`pid_integral="bumpless"`), and no ``…`` or :func: reaches the screen.
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = capsys.readouterr().out
    assert "--help" in text and "``" not in text and not re.search(r":(func|class|meth):", text)
    fields = {n for n in _config_field_names() if "_" in n}
    assert {
        "pid_integral",
        "arm_eval_runs",
        "ensemble_size",
        "max_epochs",
        "holdout_ratio",
    } <= fields
    named = [
        quoted
        for quoted in re.findall(r"`([^`]+)`", text)
        if re.fullmatch(r"(\w+\.)?(\w+)(=.*)?", quoted)
        and re.fullmatch(r"(\w+\.)?(\w+)(=.*)?", quoted).group(2) in fields
    ]
    assert named == []


def test_help_texts_are_reflowed_into_paragraphs(capsys, monkeypatch):
    # Docstring lines stayed separate lines in tyro's own reflow where the next one starts
    # with a backtick or a parenthesis: "a subclass" / "of" / "CuriosityLearner (…" at 80
    # columns. Reflowed, the wrap runs on through the paragraph.
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    lines = [line.strip("│ ") for line in capsys.readouterr().out.splitlines()]
    assert any(line.startswith("of CuriosityLearner (e.g. with its own") for line in lines)
    assert "of" not in lines


def test_configure_torch_uses_one_thread_and_flushes_subnormals():
    import torch

    from cmpo.cli import configure_torch

    if not torch.set_flush_denormal(True):
        pytest.skip("this CPU cannot flush subnormals (set_flush_denormal returns False)")
    threads = torch.get_num_threads()
    tiny = torch.tensor([1e-20], dtype=torch.float32)
    try:
        torch.set_flush_denormal(False)
        assert (tiny * tiny).item() > 0  # 1e-40 is a float32 subnormal without the flush
        torch.set_num_threads(2)
        configure_torch()
        assert torch.get_num_threads() == 1
        assert (tiny * tiny).item() == 0.0  # flushed to zero
    finally:
        torch.set_flush_denormal(True)  # conftest's setting, the same as every command's
        torch.set_num_threads(threads)


def test_options_an_algorithm_never_reads_are_noted(tmp_path, capsys):
    from cmpo.cli import unread_option_notes
    from cmpo.engine.config import RunConfig

    argv = ["--cmpo.kappa", "2", "--curiosity.beta=0.2", "--mbpo.real-ratio", "0.1",
            "--model.lr", "1e-3", "--cmpo.no-expansion", "--cmpo.kappa", "3",
            "--sac.gamma", "0.9", "--train.updates-per-step", "2"]  # fmt: skip
    unread = ("--cmpo.kappa", "--curiosity.beta", "--mbpo.real-ratio", "--model.lr")
    assert unread_option_notes(RunConfig(algo="sac"), argv) == [
        f"{option} is not read by --algo sac" for option in (*unread, "--cmpo.no-expansion")
    ]
    cmpo_notes = unread_option_notes(RunConfig(algo="cmpo"), argv)
    assert len(cmpo_notes) == 2
    assert cmpo_notes[0].startswith("--mbpo.real-ratio is not read by --algo cmpo")
    assert cmpo_notes[1].startswith("--train.updates-per-step is not read by --algo cmpo")
    assert "--mbpo.updates-per-step" in cmpo_notes[1]
    assert unread_option_notes(RunConfig(algo="mbpo"), ["--mbpo.real-ratio", "0.1"]) == []
    # A budget that ends before learning starts takes no gradient step (at learning_starts
    # itself the last env step still updates).
    short = RunConfig(total_steps=999)
    assert unread_option_notes(short, []) == [
        "--total-steps 999 is below --train.learning-starts 1000: no gradient step will be taken"
    ]
    assert unread_option_notes(RunConfig(total_steps=1000), []) == []
    # printed, one line each, and the run goes on
    main(["train", "--task.train-duration", "2", "--task.eval-duration", "5.5",
          "--sac.hidden-sizes", "16", "16", "--total-steps", "20", "--no-expansion",
          "--out", str(tmp_path / "run")])  # fmt: skip
    err = capsys.readouterr().err.splitlines()
    assert "cmpo: note: --cmpo.no-expansion is not read by --algo sac" in err
    assert sum("no gradient step" in line for line in err) == 1
    assert (tmp_path / "run" / "summary.json").is_file()


def test_a_folder_it_may_not_write_is_one_line_naming_it(tmp_path, capsys, monkeypatch):
    # A permission denied (or a full, read-only disk) is the machine's, not a bug: no traceback.
    def denied(*args):
        raise PermissionError(13, "Permission denied", "/data/run/tb")

    monkeypatch.setattr("cmpo.cli.run_evaluate", denied)
    with pytest.raises(SystemExit) as err:
        main(["evaluate", "--controller", "pid", "--env", "basic", "--out", str(tmp_path / "e")])
    assert err.value.code == 1
    assert capsys.readouterr().err == "cmpo: error: Permission denied: '/data/run/tb'\n"

    def broken(*args):
        raise OSError(5, "Input/output error")  # not about writing: a real failure, raised

    monkeypatch.setattr("cmpo.cli.run_evaluate", broken)
    with pytest.raises(OSError, match="Input/output error"):
        main(["evaluate", "--controller", "pid", "--env", "basic", "--out", str(tmp_path / "e")])


def test_degenerate_but_runnable_settings_are_notes_not_errors():
    import dataclasses

    from cmpo.cli import unread_option_notes
    from cmpo.engine.config import preset_config

    quick = dataclasses.replace(preset_config("quick"), algo="cmpo")

    def notes(total_steps=quick.total_steps, **sections):
        config = dataclasses.replace(quick, total_steps=total_steps)
        for name, changes in sections.items():
            config = dataclasses.replace(
                config, **{name: dataclasses.replace(getattr(config, name), **changes)}
            )
        return " | ".join(unread_option_notes(config, []))

    assert notes() == ""
    # The first retrain: the first multiple of the frequency once learning starts, 1 200 here.
    late = {"train": {"learning_starts": 1000}, "mbpo": {"model_train_freq": 300}}
    assert notes(1200, **late) == ""
    assert "ends before the world model's first retrain (at 1200 env steps" in notes(1100, **late)
    assert "every agent step is a whole episode" in notes(task={"action_hold": 100000})
    assert "it holds until the first retrain" in notes(cmpo={"xi_init": 0.9})
    assert notes(cmpo={"xi_init": 0.9, "scheduler": False}) == ""  # the bounds are not read
    assert "--mbpo.updates-per-step 0: no gradient step" in notes(mbpo={"updates_per_step": 0})


def test_out_of_memory_is_one_line(tmp_path, capsys, monkeypatch):
    def huge(*args):
        raise MemoryError("Unable to allocate 298. GiB for an array with shape (100000000, 400)")

    monkeypatch.setattr("cmpo.cli.run_evaluate", huge)
    with pytest.raises(SystemExit) as err:
        main(["evaluate", "--controller", "pid", "--env", "basic", "--out", str(tmp_path / "e")])
    assert err.value.code == 1
    message = capsys.readouterr().err
    assert message.startswith("cmpo: error: out of memory: Unable to allocate 298. GiB")
    assert "lower the sizes or durations" in message and "Traceback" not in message


def test_experiment_refuses_an_out_that_is_a_file_and_a_field_given_twice(tmp_path, capsys):
    (tmp_path / "tiny.txt").write_text("")
    with pytest.raises(SystemExit):  # before --dry-run lists paths under the file
        main(["experiment", "ablation", "--seeds", "1", "--dry-run",
              "--out", str(tmp_path / "tiny.txt")])  # fmt: skip
    assert "is a file: expected a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the last would have won silently
        main(["experiment", "ablation", "--seeds", "1", "--dry-run", "--out", str(tmp_path),
              "--override", "total_steps=100", "total_steps=200"])  # fmt: skip
    assert "override total_steps is given 2 times: give each field once" in (
        capsys.readouterr().err
    )


def test_overrides_of_one_section_are_validated_together(tmp_path, capsys):
    # eta_init <= eta_max and num_elites <= ensemble_size hold only for the pair, in any order.
    out = tmp_path / "out"
    for pair in (["model.num-elites=2", "model.ensemble-size=3"],
                 ["cmpo.eta-init=2", "cmpo.eta-max=3"]):  # fmt: skip
        main(["experiment", "ablation", "--seeds", "1", "--out", str(out), "--dry-run",
              "--override", *pair, "total_steps=50"])  # fmt: skip
        assert "error" not in capsys.readouterr().err
    with pytest.raises(SystemExit):  # alone, the smaller ensemble still needs fewer elites
        main(["experiment", "ablation", "--seeds", "1", "--out", str(out), "--dry-run",
              "--override", "model.ensemble-size=3"])  # fmt: skip
    assert "num_elites=5; accepted: an int in [1, ensemble_size=3]" in capsys.readouterr().err


def test_a_bad_experiment_override_fails_before_any_run_starts(tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as err:
        main(["experiment", "ablation", "--seeds", "1", "--out", str(out),
              "--override", "sac.init_action=0,0", "total_steps=50"])  # fmt: skip
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert "cannot start" in message and "sac.init_action=0.0,0.0" in message
    assert "has 2 values" in message and "nothing was started" in message
    assert not (out / "runs").exists()
    # --report-only and --dry-run start nothing, so they build no run to check
    main(["experiment", "ablation", "--seeds", "1", "--out", str(out), "--dry-run",
          "--override", "sac.init_action=0,0", "total_steps=50"])  # fmt: skip
    assert "cannot start" not in capsys.readouterr().err
    # with nothing finished under --out, --report-only refuses instead of writing empty reports
    with pytest.raises(SystemExit) as err:
        main(["experiment", "ablation", "--seeds", "1", "--out", str(out), "--report-only",
              "--override", "sac.init_action=0,0", "total_steps=50"])  # fmt: skip
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert "--report-only: none of experiment ablation's" in message
    assert "the reports there are left as they are" in message
    assert not (out / "REPORT.md").exists() and not (out / "ablation").exists()
    with pytest.raises(SystemExit):  # given twice, the parser would keep only the last one
        main(["experiment", "ablation", "--out", str(out), "--override", "total_steps=50",
              "--override=sac.batch_size=8"])  # fmt: skip
    assert "--override is given 2 times: give it once" in capsys.readouterr().err


TUNE_QUICK = ["tune-pid", "--population", "4", "--iterations", "1", "--starts", "1"]


def test_gains_tuned_on_another_arm_are_noted(tmp_path, capsys):
    arm = ["--arm.m2", "2.5", "--torque-limit", "80"]
    main([*TUNE_QUICK, "--duration", "6", *arm, "--out", str(tmp_path / "tuned")])
    capsys.readouterr()
    gains = str(tmp_path / "tuned" / "gains.json")
    ev = ["evaluate", "--controller", "pid", "--gains", gains, "--duration", "6"]
    main([*ev, "--out", str(tmp_path / "basic")])
    note = capsys.readouterr().err
    assert (
        "was tuned on another arm than this evaluation's (m2 2.5 -> 1.74, torque limit 80 -> 60"
        in (note)
    )
    main([*ev, *arm, "--out", str(tmp_path / "own")])
    assert "cmpo: note" not in capsys.readouterr().err


def _run_folder(folder):
    """A run folder with a valid config.json and nothing trained (no agent.pt, no checkpoint)."""
    import dataclasses

    from cmpo.engine.config import preset_config, to_dict

    folder.mkdir()
    config = dataclasses.replace(preset_config("quick"), seed=0)
    (folder / "config.json").write_text(json.dumps(to_dict(config)))
    return folder


def test_tune_pid_refuses_a_duration_that_ends_inside_the_transient(tmp_path, capsys):
    # Nothing is measured before t = 5 s: gains.json had objective 0, rmse 0, "feasible": true.
    with pytest.raises(SystemExit) as err:
        main([*TUNE_QUICK, "--duration", "2", "--out", str(tmp_path)])
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert "duration=2.0" in message and "at least 5 s" in message
    assert not (tmp_path / "gains.json").exists()


@pytest.mark.parametrize(
    "command", [["evaluate", "--duration", "6"], [*TUNE_QUICK, "--duration", "6"]]
)
@pytest.mark.parametrize("seed", ["-1", "4294967296"])
def test_a_seed_outside_32_bits_is_refused(tmp_path, capsys, command, seed):
    with pytest.raises(SystemExit) as err:
        main([*command, "--seed", seed, "--out", str(tmp_path / "x")])
    assert err.value.code == 2
    assert f"--seed {seed}: expected an integer in [0, 2**32)" in capsys.readouterr().err


@pytest.mark.parametrize(
    "command", [["evaluate", "--duration", "6"], [*TUNE_QUICK, "--duration", "6"]]
)
def test_an_output_folder_that_is_a_file_is_refused(tmp_path, capsys, command):
    file = tmp_path / "afile"
    file.write_text("keep")
    for out, what in ((file, "is a file"), (file / "sub", "lies under the file")):
        with pytest.raises(SystemExit) as err:
            main([*command, "--out", str(out)])
        assert err.value.code == 2
        assert f"output folder {str(out)!r} {what}" in capsys.readouterr().err
    assert file.read_text() == "keep"


@pytest.mark.parametrize(
    "command", [["evaluate", "--duration", "6"], [*TUNE_QUICK, "--duration", "6"]]
)
def test_evaluate_and_tune_pid_refuse_to_write_into_a_training_run(tmp_path, capsys, command):
    run = _run_folder(tmp_path / "run")
    with pytest.raises(SystemExit) as err:
        main([*command, "--out", str(run)])
    assert err.value.code == 2
    assert "is a training run's folder (it has config.json)" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == ["config.json"]


def test_evaluate_replaces_an_earlier_evaluation(tmp_path):
    # An earlier evaluation's folder is replaced, as the experiments rely on.
    main(["evaluate", "--duration", "6", "--out", str(tmp_path / "ev")])
    (tmp_path / "ev" / ".metrics.json.x1y2.tmp").write_text("{")  # a killed write's debris
    main(["evaluate", "--duration", "6", "--seed", "3", "--out", str(tmp_path / "ev")])
    assert json.loads((tmp_path / "ev" / "metrics.json").read_text())["seed"] == 3


def test_evaluate_refuses_a_folder_holding_other_files(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    (mine / "pid").mkdir()
    with pytest.raises(SystemExit) as err:
        main(["evaluate", "--duration", "6", "--out", str(mine)])
    assert err.value.code == 2
    assert (
        f"output folder {str(mine)!r} holds notes.txt, pid, which an evaluation does not write"
        in capsys.readouterr().err
    )
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt", "pid"]
    # an experiment's evaluation: its source.json vouches for the agent the reports read
    (tmp_path / "ev").mkdir()
    (tmp_path / "ev" / "metrics.json").write_text("{}")
    (tmp_path / "ev" / "source.json").write_text("{}")
    with pytest.raises(SystemExit):
        main(["evaluate", "--duration", "6", "--out", str(tmp_path / "ev")])
    assert "is an evaluation of `cmpo experiment`" in capsys.readouterr().err


def test_evaluate_gains_that_name_a_folder(tmp_path, capsys):
    (tmp_path / "tuned").mkdir()
    (tmp_path / "tuned" / "gains.json").write_text("{}")
    with pytest.raises(SystemExit) as err:
        main(["evaluate", "--gains", str(tmp_path / "tuned"), "--out", str(tmp_path / "x")])
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert "is a folder: expected a gains.json file" in message
    assert f"did you mean {str(tmp_path / 'tuned' / 'gains.json')!r}" in message


@pytest.mark.parametrize("command", [["evaluate"], TUNE_QUICK])
def test_an_arm_whose_dynamics_overflow_is_refused(tmp_path, capsys, command):
    with pytest.raises(SystemExit) as err:  # an OverflowError traceback before
        main([*command, "--arm.l1", "1e300", "--duration", "6", "--out", str(tmp_path / "x")])
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert "the arm's parameters (l1 1e+300) overflow" in message and "basic has l1 1" in message


def test_evaluate_says_when_the_run_diverged(tmp_path, capsys):
    out = tmp_path / "smc"
    main(["evaluate", "--controller", "smc", "--arm.m2", "100000", "--duration", "6",
          "--out", str(out)])  # fmt: skip
    assert json.loads((out / "metrics.json").read_text())["diverged"] is True
    assert "DIVERGED" in capsys.readouterr().out
    main(["evaluate", "--duration", "6", "--out", str(tmp_path / "pid")])
    assert "DIVERGED" not in capsys.readouterr().out


def test_a_gain_box_does_not_label_the_sliding_mode(tmp_path, capsys):
    box = ["--gain-ranges.kp", "10", "4000", "5", "2000"]  # holds the shipped gains
    main(["evaluate", "--controller", "smc", *box, "--duration", "6", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert "--gain-ranges.* has no effect on --controller smc" in captured.err
    assert "own gain box" not in captured.out and "smc on basic:" in captured.out
    main(["evaluate", "--controller", "pid", *box, "--duration", "6", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert "own gain box" in captured.out and "no effect" not in captured.err


def test_evaluate_says_what_is_wrong_with_a_runs_agent(tmp_path, capsys):
    run = _run_folder(tmp_path / "run")
    argv = ["evaluate", "--controller", "agent", "--run", str(run), "--out", str(tmp_path / "x")]
    with pytest.raises(SystemExit):
        main(argv)
    message = capsys.readouterr().err
    assert "has no trained agent yet" in message and "does not match" not in message
    (run / "agent.pt").write_bytes(b"not a state dict")
    with pytest.raises(SystemExit):
        main(argv)
    message = capsys.readouterr().err
    assert "agent.pt cannot be loaded" in message and "does not match" not in message


def test_an_unfinished_run_used_as_an_agent_is_noted(tmp_path, capsys):
    from test_engine import train

    run = tmp_path / "run"
    train(run, "--total-steps", "300")
    (run / "agent.pt").unlink()  # as if killed after its last checkpoint
    steps = int(max((run / "checkpoint").glob("ckpt-*")).name.removeprefix("ckpt-"))
    capsys.readouterr()
    main(["evaluate", "--controller", "agent", "--run", str(run), "--duration", "6",
          "--out", str(tmp_path / "ev")])  # fmt: skip
    note = f"{run} has not finished (no agent.pt): its latest checkpoint stands in, the agent "
    assert f"cmpo: note: --run {note}after {steps} env steps" in capsys.readouterr().err
    train(tmp_path / "tuned", "--total-steps", "50", "--init-from", str(run))
    assert f"cmpo: note: --init-from {note}after {steps} env steps" in capsys.readouterr().err
    main(["evaluate", "--controller", "agent", "--run", str(tmp_path / "tuned"), "--duration",
          "6", "--out", str(tmp_path / "ev2")])  # fmt: skip
    assert "has not finished" not in capsys.readouterr().err  # a finished run: no note
    (run / "summary.json").unlink()
    main(["train", "--resume", str(run)])  # the final line says where it resumed, in mrad
    out = capsys.readouterr().out
    assert f"sac on basic: 300 env steps (resumed at {steps}) in " in out
    assert re.search(r"final eval rmse \(t>=5 s\) = \[\d+\.\d{3}, \d+\.\d{3}\] mrad", out)


def test_experiment_passes_every_option_to_run_experiment(tmp_path, monkeypatch):
    import types

    import cmpo.experiments

    seen = {}

    def fake(name, out, **options):
        seen.update(name=name, out=out, **options)
        return types.SimpleNamespace(failed=[])

    monkeypatch.setattr(cmpo.experiments, "run_experiment", fake)
    main(["experiment", "ablation", "--out", str(tmp_path), "--seeds", "2", "--preset",
          "paper", "--jobs", "3", "--retries", "4", "--override", "total_steps=50",
          "--dry-run"])  # fmt: skip
    overrides = seen.pop("overrides")
    assert overrides == [("total_steps", 50)]
    assert seen == {
        "name": "ablation", "out": tmp_path, "seeds": 2, "preset": "paper", "backend": "local",
        "jobs": 3, "retries": 4, "dry_run": True, "report_only": False,
    }  # fmt: skip
