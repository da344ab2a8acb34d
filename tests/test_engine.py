"""The training engine: determinism, kill-and-resume, fine-tuning, bad input, logging."""

import csv
import dataclasses
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import kill_after_first_checkpoint

import cmpo
from cmpo.cli import main
from cmpo.control.gains import GainRanges
from cmpo.curiosity.learner import CuriosityLearner
from cmpo.engine.checkpoint import latest_checkpoint
from cmpo.engine.config import (
    PRESETS,
    RunConfig,
    TrainSettings,
    from_dict,
    preset_config,
    to_dict,
)
from cmpo.engine.logger import Logger
from cmpo.engine.run import Run, RunError, export_policy, read_config
from cmpo.engine.tensorboard import crc32c, read_scalars
from cmpo.experiments.results import read_csv as read_table

TINY = [
    "--env",
    "basic",
    "--task.train-duration",
    "2",
    "--task.eval-duration",
    "5.5",
    "--train.eval-every",
    "300",
    "--train.learning-starts",
    "100",
    "--sac.hidden-sizes",
    "16",
    "16",
    "--sac.batch-size",
    "32",
]


TINY_MBPO = [
    "--algo",
    "mbpo",
    "--model.hidden-sizes",
    "16",
    "16",
    "--model.ensemble-size",
    "3",
    "--model.num-elites",
    "2",
    "--mbpo.model-train-freq",
    "100",
    "--mbpo.rollout-batch-size",
    "50",
    "--mbpo.updates-per-step",
    "2",
    "--mbpo.rollout-schedule",
    "100",
    "500",
    "1",
    "3",
    "--model-trainer.max-epochs",
    "5",
    "--mbpo.retain-rollouts",  # fewer than the runs' rounds: the oldest are dropped
    "4",
]
TINY_CMPO = [
    *TINY_MBPO,
    "--algo",
    "cmpo",
    "--curiosity.hidden-size",
    "16",
    "--curiosity.feature-dim",
    "8",
    "--curiosity.updates-per-retrain",
    "5",
    "--curiosity.batch-size",
    "32",
    "--cmpo.novelty-samples",
    "64",
]
ALGOS = {"sac": [], "mbpo": TINY_MBPO, "cmpo": TINY_CMPO}


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def train(out: Path, *extra: str) -> None:
    main(["train", *TINY, "--out", str(out), *extra])


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_same_seed_same_csvs_and_smoke(tmp_path, algo):
    extra = ALGOS[algo]
    train(tmp_path / "a", "--seed", "3", "--total-steps", "500", *extra)
    train(tmp_path / "b", "--seed", "3", "--total-steps", "500", *extra)
    train(tmp_path / "c", "--seed", "4", "--total-steps", "500", *extra)
    a, b, c = (tmp_path / x for x in "abc")
    assert (a / "metrics.csv").read_text() == (b / "metrics.csv").read_text()
    assert (a / "eval.csv").read_text() == (b / "eval.csv").read_text()
    assert (a / "metrics.csv").read_text() != (c / "metrics.csv").read_text()
    config = json.loads((a / "config.json").read_text())
    assert config["seed"] == 3 and config["algo"] == algo
    rows = read_csv(a / "metrics.csv")
    assert [r["env_steps"] for r in rows] == ["200", "400"]
    assert [r["episode"] for r in rows] == ["1", "2"]
    assert {"return", "loss_critic", "loss_actor", "alpha"} <= set(rows[0])
    evals = read_csv(a / "eval.csv")
    assert [r["env_steps"] for r in evals] == ["300", "500"]
    assert {"rmse_1", "rmse_2", "saturation_fraction", "return"} <= set(evals[0])
    assert all(np.isfinite(float(r["rmse_1"])) for r in evals)
    summary = json.loads((a / "summary.json").read_text())
    assert summary["env_steps"] == 500 and summary["final_eval"]["rmse_1"] > 0
    from cmpo.provenance import code_version

    assert summary["code"] == code_version() and summary["code"]["cmpo"] == cmpo.__version__
    assert summary["code_history"] == [code_version()]
    assert read_scalars(next((a / "tb").iterdir()))  # TensorBoard events beside the CSVs
    torch.load(a / "agent.pt", weights_only=True)


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_sigkill_mid_episode_then_resume_matches_uninterrupted(tmp_path, algo):
    args = [*TINY, "--seed", "5", "--total-steps", "1400", "--train.no-progress", *ALGOS[algo]]
    train(tmp_path / "full", *args[len(TINY) :])
    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "cmpo.cli", "train", *args, "--out", str(killed)]
    kill_after_first_checkpoint(cmd, killed, env)  # ~a third of an episode past it
    main(["train", "--resume", str(killed)])
    for name in ("eval.csv", "metrics.csv"):
        assert (killed / name).read_text() == (tmp_path / "full" / name).read_text(), name
    if algo in ("mbpo", "cmpo"):  # the model's own log resumes exactly too (wall times aside)
        drop = ("train_time_s", "rollout_time_s")
        rows = [
            [{k: v for k, v in r.items() if k not in drop} for r in read_csv(d / "model.csv")]
            for d in (killed, tmp_path / "full")
        ]
        assert rows[0] == rows[1] and len(rows[0]) == 14
    if algo == "cmpo":
        assert (killed / "curiosity.csv").read_text() == (
            tmp_path / "full" / "curiosity.csv"
        ).read_text()
    for name in ("agent.pt", "best/agent.pt"):  # the best evaluation's policy resumes too
        full = torch.load(tmp_path / "full" / name, weights_only=True)
        resumed = torch.load(killed / name, weights_only=True)
        for key, tensor in full["actor"].items():
            assert torch.equal(tensor, resumed["actor"][key]), name
    assert (killed / "best" / "best.json").read_text() == (
        tmp_path / "full" / "best" / "best.json"
    ).read_text()


TINY_AMPO = [
    *TINY_MBPO[2:],
    *("--algo", "ampo", "--ampo.critic-hidden-sizes", "16", "--ampo.feature-steps", "3"),
    *("--ampo.batch-size", "32", "--ampo.holdout-size", "50"),
]
# Each case's options, its episode length in env (agent) steps and train.checkpoint_every.
INSIDE_EPISODE_CASES = {
    **{algo: (extra, 200, 1) for algo, extra in ALGOS.items()},
    "ampo": (TINY_AMPO, 200, 1),
    "sac-errors-hold": (  # 3 s = 300 plant steps, each action held for 2
        [
            *("--task.agent-inputs", "errors", "--task.action-hold", "2"),
            *("--task.train-duration", "3", "--train.checkpoint-every", "3"),
        ],
        150,
        3,
    ),
}


@pytest.mark.parametrize("case", sorted(INSIDE_EPISODE_CASES))
def test_a_checkpoint_inside_an_episode_resumes_exactly(tmp_path, case):
    # A run checkpointing every 100 env steps is rewound to each checkpoint inside an episode,
    # as a kill there would leave it, and resumed: every file it writes equals the
    # uninterrupted run's, which equals a run without those checkpoints.
    extra, length, episodes = INSIDE_EPISODE_CASES[case]
    base = ["--seed", "5", "--total-steps", "500", "--train.no-progress", *extra]
    train(tmp_path / "plain", *base)
    full = tmp_path / "full"
    train(full, *base, "--train.checkpoint-every-steps", "100", "--train.keep-checkpoints", "20")
    names = [n for n in ("eval.csv", "metrics.csv", "model.csv", "curiosity.csv", "adapt.csv")
             if (full / n).exists()]  # fmt: skip

    def rows(folder: Path, name: str) -> list[dict[str, str]]:
        drop = ("train_time_s", "rollout_time_s", "adapt_time_s")  # wall times
        return [{k: v for k, v in r.items() if k not in drop} for r in read_csv(folder / name)]

    for name in names:
        assert rows(full, name) == rows(tmp_path / "plain", name), name
    saved = sorted((full / "checkpoint").glob("ckpt-*"))
    states = [json.loads((ckpt / "state.json").read_text()) for ckpt in saved]
    inside = [(c, st) for c, st in zip(saved, states, strict=True) if "mid_episode" in st]
    # Every 100 steps and at every `episodes`-th episode end; a multiple of 100 that ends an
    # episode is an end-of-episode checkpoint (with checkpoint_every 3 too: 300 of 150-step
    # episodes). With 200-step episodes, 300 is an evaluation step as well.
    ends = [n for n in range(1, 501) if n % length == 0 and (n // length) % episodes == 0]
    every = sorted({*range(100, 501, 100), *ends})
    assert [st["env_steps"] for st in states] == every
    assert [st["env_steps"] for _, st in inside] == [n for n in every if n % length]
    for ckpt, state in inside[:2]:
        assert state["mid_episode"]["episode"]["length"] == state["env_steps"] % length
        if case == "cmpo":  # the episode's batch statistics so far
            assert state["mid_episode"]["extra"]["curiosity_means"]["counts"]["ro_real"] > 0
        rewound = tmp_path / f"rewound-{ckpt.name}"
        shutil.copytree(full, rewound)
        for name in ("summary.json", "agent.pt"):
            (rewound / name).unlink()
        (rewound / "checkpoint" / "latest.json").write_text(json.dumps({"name": ckpt.name}))
        for later in saved[saved.index(ckpt) + 1 :]:
            shutil.rmtree(rewound / "checkpoint" / later.name)
        main(["train", "--resume", str(rewound)])
        for name in names:
            assert rows(rewound, name) == rows(full, name), (ckpt.name, name)
        done, resumed = (torch.load(d / "agent.pt", weights_only=True) for d in (full, rewound))
        for key, tensor in done["actor"].items():
            assert torch.equal(tensor, resumed["actor"][key]), (ckpt.name, key)
        best = [(d / "best" / "best.json").read_text() for d in (full, rewound)]
        assert best[0] == best[1]


def test_checkpoints_inside_an_episode_need_the_arm():
    with pytest.raises(ValueError, match="checkpoint_every_steps=-1"):
        TrainSettings(checkpoint_every_steps=-1)
    with pytest.raises(ValueError, match=r"checkpoint_every_steps=100: .*Gymnasium id"):
        RunConfig(env="Pendulum-v1", train=TrainSettings(checkpoint_every_steps=100))


def test_init_from_starts_with_the_trained_networks(tmp_path):
    train(tmp_path / "base", "--total-steps", "400")
    # No update happens in the new run (learning starts after its budget).
    train(
        tmp_path / "tuned",
        "--total-steps",
        "200",
        "--env",
        "large-change",
        "--train.learning-starts",
        "1000",
        "--init-from",
        str(tmp_path / "base"),
    )
    base = torch.load(tmp_path / "base" / "agent.pt", weights_only=True)
    tuned = torch.load(tmp_path / "tuned" / "agent.pt", weights_only=True)
    for net in ("actor", "critic", "critic_target"):
        assert base[net].keys() == tuned[net].keys()
        for key, tensor in base[net].items():
            assert torch.equal(tensor, tuned[net][key]), (net, key)
    assert torch.equal(base["log_alpha"], tuned["log_alpha"])
    # The optimisers start fresh: the base run's Adam moments are not carried over.
    assert base["num_updates"] > 0 and tuned["num_updates"] == 0
    for opt in ("actor_optimizer", "critic_optimizer", "alpha_optimizer"):
        assert base[opt]["state"] and not tuned[opt]["state"], opt
    fresh = tmp_path / "fresh"
    train(fresh, "--total-steps", "200", "--train.learning-starts", "1000", "--seed", "9")
    other = torch.load(fresh / "agent.pt", weights_only=True)
    first = next(iter(base["actor"]))
    assert not torch.equal(other["actor"][first], base["actor"][first])


def test_agent_evaluation_writes_scheduled_gains(tmp_path):
    train(tmp_path / "run", "--total-steps", "300")
    main(
        [
            "evaluate",
            "--controller",
            "agent",
            "--run",
            str(tmp_path / "run"),
            "--duration",
            "6",
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    table = read_table(tmp_path / "ev" / "trajectory.csv")
    labels = ("Kp1", "Kp2", "Ki1", "Ki2", "Kd1", "Kd2")
    assert set(labels) <= set(table)
    # Gains scheduled per step: inside the box, and changing as the state changes.
    box = GainRanges()
    lows = [box.kp[0][0], box.kp[1][0], box.ki[0][0], box.ki[1][0], box.kd[0][0], box.kd[1][0]]
    highs = [box.kp[0][1], box.kp[1][1], box.ki[0][1], box.ki[1][1], box.kd[0][1], box.kd[1][1]]
    for label, low, high in zip(labels, lows, highs, strict=True):
        column = table[label]
        assert len(column) == 600 and np.all((column >= low) & (column <= high)), label
        assert np.ptp(column) > 0, label
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["controller"] == "agent" and metrics["run"] == str(tmp_path / "run")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--cmpo.eta-init", "-1"], "eta_init=-1.0"),
        (["--curiosity.beta", "1.5"], "beta=1.5"),
        (["--total-steps", "-5"], "total_steps=-5"),
        (["--sac.gamma", "2"], "gamma=2.0"),
        (["--task.disturbance-prob", "1.5"], "disturbance_prob=1.5"),
        (["--env", "NoSuchEnv-v9"], "neither an arm variant"),
        (["--init-from", "/nonexistent/run"], "does not exist"),
        (["--seed", "-1"], "seed=-1: expected an integer in [0, 2**32)"),
        (["--seed", "99999999999999999999"], "seed=99999999999999999999: expected an integer"),
        (["--task.eval-seed", "-1"], "eval_seed=-1"),
        (["--task.eval-duration", "1e7"], "accepted at most 1,000,000 steps per episode"),
        (["--env", "Pendulum-v1", "--task.torque-limit", "3"], "task.torque_limit=3.0: options"),
    ],
)
def test_bad_train_input(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        train(tmp_path / "run", *argv)
    assert err.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # a rejected run leaves no folder to block a retry


def test_unknown_algo_is_rejected_by_the_parser(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        train(tmp_path / "run", "--algo", "ppo")
    assert err.value.code != 0 and "ppo" in capsys.readouterr().err


def test_run_folders_are_never_overwritten_silently(tmp_path, capsys):
    run = tmp_path / "run"
    train(run, "--total-steps", "200")
    before = (run / "metrics.csv").read_text()
    with pytest.raises(SystemExit):
        train(run, "--total-steps", "200", "--seed", "7")
    message = capsys.readouterr().err  # a finished run: --resume would be refused, so not it
    assert "already exists" in message and f"fine-tune from it with --init-from {run}" in message
    assert (run / "metrics.csv").read_text() == before
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(run)])
    assert "finished" in capsys.readouterr().err
    train(run, "--total-steps", "200", "--seed", "7", "--overwrite")
    assert json.loads((run / "config.json").read_text())["seed"] == 7


def test_resume_errors(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(tmp_path / "missing")])
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(tmp_path / "file")])
    assert "is a file, not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(tmp_path / "empty")])
    assert "no config.json" in capsys.readouterr().err
    run = tmp_path / "run"
    train(run, "--total-steps", "400")
    (run / "summary.json").unlink()
    ckpt = latest_checkpoint(run / "checkpoint")
    for inside in (ckpt, run / "checkpoint"):  # a checkpoint given for its run: named
        with pytest.raises(SystemExit):
            main(["evaluate", "--controller", "agent", "--run", str(inside), "--out",
                  str(tmp_path / "ev")])  # fmt: skip
        assert f"lies in the checkpoints of the run {str(run)!r}" in capsys.readouterr().err
    state = json.loads((ckpt / "state.json").read_text())
    (ckpt / "state.json").write_text(json.dumps({k: v for k, v in state.items() if k != "rows"}))
    with pytest.raises(SystemExit):  # not a resume that silently empties every CSV
        main(["train", "--resume", str(run)])
    assert "lacks rows" in capsys.readouterr().err
    (ckpt / "state.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(run)])
    assert "cannot be loaded" in capsys.readouterr().err
    (run / "config.json").write_text("{broken")
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(run)])
    assert "corrupted" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(run), "--seed", "3"])
    assert "drop the other options" in capsys.readouterr().err
    # A folder name with "=" (the experiment runner makes such names) is the folder, not an option.
    named = tmp_path / "total_steps=400"
    train(named, "--total-steps", "400")
    for argv in (["--resume", str(named)], [f"--resume={named}"]):
        with pytest.raises(SystemExit):
            main(["train", *argv])
        err = capsys.readouterr().err
        assert "has finished" in err and "drop the other options" not in err


def test_resume_refuses_a_folder_its_checkpoint_does_not_match(tmp_path, capsys):
    run = tmp_path / "run"
    train(run, "--total-steps", "400")
    (run / "summary.json").unlink()
    (run / "agent.pt").unlink()
    reference = (run / "eval.csv").read_text()

    def resume_fails(folder: Path) -> str:
        with pytest.raises(SystemExit):
            main(["train", "--resume", str(folder)])
        return capsys.readouterr().err

    # A CSV the checkpoint counts rows of is gone: resuming would lose those rows for good.
    broken = tmp_path / "no-eval"
    shutil.copytree(run, broken)
    (broken / "eval.csv").unlink()
    assert "lacks eval.csv (1)" in resume_fails(broken)
    # config.json edited after the checkpoint (another discount): named, nothing trained.
    edited = tmp_path / "edited"
    shutil.copytree(run, edited)
    config = json.loads((edited / "config.json").read_text())
    config["sac"]["gamma"] = 0.9
    (edited / "config.json").write_text(json.dumps(config))
    assert "sac.gamma: checkpoint 0.99, config.json 0.9" in resume_fails(edited)
    # The checkpoint's own record unreadable (a field this version does not know) while
    # config.json reads: the two were one, so they differ; refused, not passed unchecked.
    unread = tmp_path / "unread"
    shutil.copytree(run, unread)
    for ckpt in (unread / "checkpoint").glob("ckpt-*"):
        state = json.loads((ckpt / "state.json").read_text())
        state["config"]["sac"]["momentum"] = 0.5
        (ckpt / "state.json").write_text(json.dumps(state))
    err = resume_fails(unread)
    assert "records a config this version cannot read" in err and "momentum" in err
    # A run from a version without a field this one has (its default filled in on both
    # sides) resumes: the comparison is of the configs as this version reads them.
    older = tmp_path / "older"
    shutil.copytree(run, older)
    config = json.loads((older / "config.json").read_text())
    del config["train"]["divergence"]
    (older / "config.json").write_text(json.dumps(config))
    for ckpt in (older / "checkpoint").glob("ckpt-*"):
        state = json.loads((ckpt / "state.json").read_text())
        del state["config"]["train"]["divergence"]
        (ckpt / "state.json").write_text(json.dumps(state))
    main(["train", "--resume", str(older)])
    assert (older / "eval.csv").read_text() == reference
    # A state.json counter of the wrong type: named, instead of a TypeError in the loop.
    typed = tmp_path / "typed"
    shutil.copytree(run, typed)
    state_file = latest_checkpoint(typed / "checkpoint") / "state.json"
    state = json.loads(state_file.read_text())
    state["env_steps"] = "abc"
    state_file.write_text(json.dumps(state))
    assert "env_steps='abc' in its state.json: expected an int >= 0" in resume_fails(typed)
    # Killed between the first checkpoint's rename and its pointer (here: the pointer gone):
    # the newest checkpoint folder, complete once renamed, is the one to go on from.
    pointerless = tmp_path / "pointerless"
    shutil.copytree(run, pointerless)
    newest = latest_checkpoint(pointerless / "checkpoint")
    (pointerless / "checkpoint" / "latest.json").unlink()
    assert latest_checkpoint(pointerless / "checkpoint") == newest
    resumed = Run.resume(pointerless)
    assert resumed.env_steps == int(newest.name.removeprefix("ckpt-")) > 0
    resumed.logger.close()
    main(["train", "--resume", str(pointerless)])
    assert (pointerless / "eval.csv").read_text() == reference
    # The newest checkpoint damaged: the error names the earlier one that loads, and how.
    damaged = tmp_path / "damaged"
    shutil.copytree(run, damaged)
    newest = latest_checkpoint(damaged / "checkpoint")
    (newest / "state.pt").write_bytes((newest / "state.pt").read_bytes()[:100])
    message = resume_fails(damaged)
    assert (
        "cannot be loaded" in message and "the earlier checkpoint ckpt-000000200 loads" in message
    )
    (damaged / "checkpoint" / "latest.json").write_text(json.dumps({"name": "ckpt-000000200"}))
    main(["train", "--resume", str(damaged)])
    assert (damaged / "eval.csv").read_text() == reference
    # The debris of killed atomic writes is removed, and the run finishes as it would have.
    (run / ".metrics.csv.x1y2.tmp").write_text("half a row")
    (run / "checkpoint" / ".ckpt-000000399.abc").mkdir()
    (run / "checkpoint" / ".latest.json.x1.tmp").write_text("{")
    main(["train", "--resume", str(run)])
    assert (run / "eval.csv").read_text() == reference
    assert not (run / ".metrics.csv.x1y2.tmp").exists()
    assert sorted(p.name for p in (run / "checkpoint").iterdir() if p.name.startswith(".")) == []


class PlainCuriosity(CuriosityLearner):
    """A CMPO variant for the tests: plain forward-error curiosity, no sign rule."""

    def intrinsic(self, error, extrinsic, predicted, is_real):
        return error


def test_a_cmpo_variant_is_named_in_its_config_and_resumes_only_as_itself(
    tmp_path, capsys, monkeypatch
):
    # The extension point: a CuriosityLearner whose intrinsic() is plain forward-error
    # curiosity, named by --cmpo.learner and run with the CMPO loop as it is.
    from cmpo.algos import cmpo as cmpo_loop
    from cmpo.curiosity.learner import learner_path

    path = learner_path(PlainCuriosity)
    assert path.endswith("test_engine:PlainCuriosity")
    folder = tmp_path / "variant"
    train(folder, *TINY_CMPO, "--total-steps", "400", "--cmpo.learner", path)
    assert json.loads((folder / "config.json").read_text())["cmpo"]["learner"] == path
    rows = read_csv(folder / "curiosity.csv")
    shaped = [r for r in rows if r["negative_share"] not in ("", "nan")]
    assert shaped and all(float(r["negative_share"]) == 0.0 for r in shaped)  # no sign rule
    assert all(float(r["ro_real"]) > 0 for r in shaped)
    (folder / "summary.json").unlink()
    (folder / "agent.pt").unlink()
    # From its first checkpoint, so that a resume would cut the CSVs back to its rows.
    first = sorted((folder / "checkpoint").glob("ckpt-*"))[0]
    (folder / "checkpoint" / "latest.json").write_text(json.dumps({"name": first.name}))
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    # Python handing the loop another class than the config names: refused, nothing changed.
    with pytest.raises(ValueError, match=r"learner=cmpo\.curiosity\.learner:CuriosityLearner but"):
        cmpo_loop.train(Run.resume(folder), learner=CuriosityLearner)
    # config.json edited back to stock CMPO: the checkpoint's own config says otherwise.
    stock = json.loads((folder / "config.json").read_text())
    stock["cmpo"]["learner"] = "cmpo.curiosity.learner:CuriosityLearner"
    edited = tmp_path / "edited"
    shutil.copytree(folder, edited)
    (edited / "config.json").write_text(json.dumps(stock))
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(edited)])
    assert "cmpo.learner: checkpoint" in capsys.readouterr().err
    # ... and with the checkpoint's config edited too, the learner's own record refuses it.
    for ckpt in (edited / "checkpoint").glob("ckpt-*"):
        state = json.loads((ckpt / "state.json").read_text())
        state["config"]["cmpo"]["learner"] = stock["cmpo"]["learner"]
        (ckpt / "state.json").write_text(json.dumps(state))
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(edited)])
    err = capsys.readouterr().err
    assert "this run's curiosity was trained by" in err and "PlainCuriosity" in err
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before
    main(["train", "--resume", str(folder)])  # config.json's learner resumes it
    assert (folder / "summary.json").is_file()
    assert (folder / "curiosity.csv").read_text().count("\n") == len(rows) + 1
    # A learner that cannot be imported stops before a folder exists; one in a script is
    # found only where that script runs.
    (tmp_path / "boom_learner.py").write_text("raise RuntimeError('boom')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for bad, reason in (
        ("boom_learner:X", "importing 'boom_learner' failed (RuntimeError: boom)"),
        ("no_such_pkg.mod:X", "cannot import 'no_such_pkg.mod' (No module"),
        ("cmpo.curiosity.learner:Nope", "cmpo.curiosity.learner has no Nope"),
        ("cmpo.replay:ReplayBuffer", "is not a subclass of cmpo.curiosity.learner.Curiosity"),
        ("__main__:PlainCuriosity", "found only when that script runs the loop"),
    ):
        with pytest.raises(SystemExit):
            train(tmp_path / "bad", *TINY_CMPO, "--cmpo.learner", bad)
        assert reason in capsys.readouterr().err and not (tmp_path / "bad").exists()
    # Checked before a folder is touched: --overwrite keeps the run it would replace, and
    # Run.start from Python creates nothing.
    kept = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    with pytest.raises(SystemExit):
        train(folder, *TINY_CMPO, "--overwrite", "--cmpo.learner", "nope:X")
    assert "cannot import 'nope'" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == kept
    config = dataclasses.replace(
        read_config(folder), cmpo=dataclasses.replace(read_config(folder).cmpo, learner="nope:X")
    )
    with pytest.raises(RunError, match="cannot import 'nope'"):
        Run.start(tmp_path / "fresh", config)
    assert not (tmp_path / "fresh").exists()
    with pytest.raises(SystemExit):
        train(tmp_path / "bad", *TINY_CMPO, "--cmpo.learner", "PlainCuriosity")
    assert "learner='PlainCuriosity'; accepted: 'module:Class'" in capsys.readouterr().err


def test_the_presets_hold_their_documented_values():
    # docs/spec-notes.md §23 and SPEC §6: the quick preset's lighter schedule, paper's MBPO's
    quick, paper = preset_config("quick"), preset_config("paper")
    assert RunConfig() == quick  # what Python builds is what `cmpo train` starts from
    assert (quick.total_steps, paper.total_steps) == (20_000, 500_000)
    assert (quick.mbpo.model_train_freq, paper.mbpo.model_train_freq) == (500, 250)
    assert (quick.mbpo.updates_per_step, paper.mbpo.updates_per_step) == (3, 5)
    for config in (quick, paper):
        m = config.mbpo
        assert (m.rollout_batch_size, m.rollout_schedule, m.retain_rollouts) == (
            1000, (5000, 15000, 1, 5), 20
        )  # fmt: skip
        assert m.real_ratio == 0.05 and (config.model.ensemble_size, config.model.num_elites) == (
            7, 5
        )  # fmt: skip
    assert quick.model.hidden_sizes == (128,) * 3 and quick.model_trainer.max_epochs == 10
    # Everything else of the world model is SPEC §6's reference (the classes' defaults).
    from cmpo.models.ensemble import EnsembleConfig
    from cmpo.models.trainer import TrainerConfig

    assert quick.model_trainer == TrainerConfig(max_epochs=10)
    assert quick.model == EnsembleConfig(hidden_sizes=(128, 128, 128))
    assert quick.mbpo == dataclasses.replace(paper.mbpo, model_train_freq=500, updates_per_step=3)
    assert paper.model.hidden_sizes == (200,) * 4 and paper.model_trainer.max_epochs is None
    assert (quick.train.eval_every, paper.train.eval_every) == (2500, 5000)


def test_config_round_trip_and_presets():
    for name in PRESETS:
        config = preset_config(name)
        assert from_dict(RunConfig, json.loads(json.dumps(to_dict(config)))) == config
    assert preset_config("paper").total_steps > preset_config("quick").total_steps
    with pytest.raises(ValueError, match="unknown field"):
        from_dict(RunConfig, {"algo": "sac", "colour": 1})


# The option set H of BENCHMARKS.md's sessions 18-19, under which the learners beat the PID.
PID_START_OPTIONS = (
    "--train.init-policy pid --train.init-policy-bound 0.999 --train.warmup policy "
    "--sac.no-learn-alpha --sac.init-alpha 1e-5 --task.agent-inputs errors "
    "--task.observe-integral --task.reward-sigma 0.02 --task.reward-varsigma 100 "
    "--task.reward-tail 0.1 --cmpo.xi-max 0.95 --mbpo.updates-per-step 1"
).split()


def test_pid_start_preset_is_quick_with_the_measured_options(monkeypatch, capsys):
    import cmpo.cli

    seen: list[RunConfig] = []
    monkeypatch.setattr(cmpo.cli, "run_train", lambda args, argv: seen.append(args.config))
    out = ["--algo", "cmpo", "--out", "unused"]
    main(["train", "--preset", "quick", *PID_START_OPTIONS, *out])
    main(["train", "--preset", "pid-start", *out])
    spelled, preset = seen
    assert preset.preset == "pid-start" and spelled.preset == "quick"
    assert preset == dataclasses.replace(preset_config("pid-start"), algo="cmpo")
    assert to_dict(preset) == {**to_dict(spelled), "preset": "pid-start"}
    assert preset.total_steps == preset_config("quick").total_steps
    # an option still overrides the preset's value
    main(["train", "--preset", "pid-start", "--mbpo.updates-per-step", "3", *out])
    assert seen[-1].mbpo.updates_per_step == 3 and seen[-1].train.init_policy == "pid"
    # the PID start needs the arm: a Gymnasium task is refused, naming why
    with pytest.raises(SystemExit):
        main(["train", "--preset", "pid-start", "--env", "Pendulum-v1", *out])
    err = capsys.readouterr().err
    assert "init_policy='pid' (set by --preset pid-start)" in err
    assert "cannot go with env='Pendulum-v1'" in err and "--train.init-policy random" in err


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("total_steps", "20000", r"config.total_steps='20000': expected an integer"),
        ("train.divergence", "absorb", r"config.train.divergence='absorb': expected one of"),
        ("task.observe_integral", 1, r"config.task.observe_integral=1: expected True or False"),
        ("sac.lr_actor", True, r"config.sac.lr_actor=True: expected a number"),
        ("task.gain_ranges.kp", [[10, 3000]], r"kp=\[\[10, 3000\]\]: expected 2 groups"),
    ],
)
def test_a_saved_config_with_a_wrong_type_is_refused_naming_the_field(field, value, message):
    """config.json is checked by the same coercer as overrides (never loaded half-typed)."""
    saved = json.loads(json.dumps(to_dict(preset_config("quick"))))
    # Ints for floats and lists for tuples are what JSON gives: those load as the dataclass.
    assert from_dict(RunConfig, saved) == preset_config("quick")
    *path, name = field.split(".")
    section = saved
    for key in path:
        section = section[key]
    section[name] = value
    with pytest.raises(ValueError, match=message):
        from_dict(RunConfig, saved)


def test_logger_csv_truncate_and_tensorboard(tmp_path):
    log = Logger(tmp_path)
    for step in (10, 20, 30):
        log.record("train/return", step / 10)
        log.record("train/episode", step // 10)
        log.dump(step)
    log.record("eval/rmse_1", 0.5)
    log.dump(30)
    assert log.rows() == {"train": 3, "eval": 1}
    log.record("train/new", 1.0)  # a column first seen later (a newer version resuming)
    log.dump(40)
    assert (tmp_path / "metrics.csv").read_text() == (
        "env_steps,return,episode,new\n10,1.0,1,\n20,2.0,2,\n30,3.0,3,\n40,,,1.0\n"
    )
    with pytest.raises(ValueError, match="namespace/name"):
        log.record("return", 1.0)
    log.close()
    again = Logger(tmp_path, tensorboard=False)
    files = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    again.truncate({"train": 2})
    assert again.rows() == {"train": 2}
    # Checked now, cut at the first write: a resume refused in between changes nothing.
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == files
    again.record("train/return", 5.0)
    again.dump(50)
    assert (
        tmp_path / "metrics.csv"
    ).read_text() == "env_steps,return,episode,new\n10,1.0,1,\n20,2.0,2,\n50,5.0,,\n"
    assert not (tmp_path / "eval.csv").exists()
    assert again.rows() == {"train": 3}
    with pytest.raises(ValueError, match="has 3 rows but the checkpoint expects 4"):
        Logger(tmp_path, tensorboard=False).truncate({"train": 4})
    scalars = read_scalars(next((tmp_path / "tb").iterdir()))
    assert (30, "eval/rmse_1", 0.5) in scalars and (20, "train/return", 2.0) in scalars
    assert crc32c(b"123456789") == 0xE3069283  # the CRC-32C check value


def test_divergence_is_learned_as_an_absorbing_worst_state(tmp_path):

    config = preset_config("quick")
    run = Run.start(tmp_path / "run", config)
    env = run.make_env()
    # The env's own reward (−0.3 here) is replaced by the lower bound −1 forever: −1/(1 − γ).
    assert run.learning_reward(env, -0.3, {"diverged": True}, 0.99) == pytest.approx(-100.0)
    assert run.learning_reward(env, 0.2, {"diverged": False}, 0.99) == 0.2
    terminal = Run.start(tmp_path / "t", RunConfig(train=TrainSettings(divergence="terminal")))
    assert terminal.learning_reward(env, -0.3, {"diverged": True}, 0.99) == -0.3
    with pytest.raises(ValueError, match="divergence='never'"):
        TrainSettings(divergence="never")


def test_collect_stores_the_learning_reward_and_logs_the_env_reward(tmp_path, monkeypatch):
    # The loop, not only Run.learning_reward: a diverged step is stored as -1/(1 - γ) = -100
    # while the episode's return counts the env's own reward.
    from cmpo.engine.episodes import EpisodeLog, collect

    run = Run.start(tmp_path / "run", preset_config("quick"))
    env = run.make_env()
    agent, buffer = run.make_agent(env), run.real_buffer(env)
    obs = run.reset_env(env)
    replies = iter(
        [
            (obs, 0.2, False, False, {"diverged": False}),
            (obs, -0.3, True, False, {"diverged": True}),
        ]
    )
    monkeypatch.setattr(env, "step", lambda action: next(replies))
    episode = EpisodeLog()
    for _ in range(2):
        collect(run, env, agent, buffer, obs, episode)
    stored = buffer.gather(np.arange(len(buffer)))
    assert stored.reward.tolist() == pytest.approx([0.2, -100.0])
    assert stored.terminated.tolist() == [0.0, 1.0]
    assert episode.ret == pytest.approx(-0.1) and episode.length == 2 and run.env_steps == 2


def test_mbpo_mixes_its_real_ratio_into_every_agent_batch(tmp_path, monkeypatch):
    from cmpo.models.world import WorldModel

    seen: list[int] = []
    mixed_batch = WorldModel.mixed_batch

    def spy(self, run, real, n_real):
        batch = mixed_batch(self, run, real, n_real)
        seen.append(n_real)
        assert batch.obs.shape[0] == 32
        return batch

    monkeypatch.setattr(WorldModel, "mixed_batch", spy)
    for ratio, n_real in (("0.05", 2), ("0.25", 8)):  # round(ratio · 32)
        seen.clear()
        out = tmp_path / ratio
        train(out, *TINY_MBPO, "--total-steps", "300", "--sac.batch-size", "32",
              "--mbpo.real-ratio", ratio)  # fmt: skip
        assert len(seen) > 100 and set(seen) == {n_real}


def test_code_version_names_the_commit_only_for_a_tracked_checkout(monkeypatch):
    from cmpo import provenance

    answers = {
        ("ls-files",): "src/cmpo/provenance.py",
        ("rev-parse",): "a" * 40,
        ("status",): " M src/cmpo/replay.py",
    }
    monkeypatch.setattr(provenance, "_git", lambda *args: answers.get(args[:1]))
    provenance.code_version.cache_clear()
    try:
        version = provenance.code_version()
        assert version == {"cmpo": cmpo.__version__, "commit": "a" * 40, "modified": True}
        assert provenance.describe(version) == "a" * 12 + "+modified"
        answers[("ls-files",)] = None  # an installed copy inside someone else's repository
        provenance.code_version.cache_clear()
        assert provenance.code_version()["commit"] is None
        assert provenance.describe(provenance.code_version()) == f"cmpo {cmpo.__version__}"
    finally:
        provenance.code_version.cache_clear()


def test_worst_eval_return_is_the_reward_bound_times_the_evaluation_steps():
    import dataclasses

    from cmpo.engine.run import worst_eval_return

    config = preset_config("quick")
    assert worst_eval_return(config) == -3000.0  # 30 s at 10 ms, reward bound -1
    held = dataclasses.replace(config, task=dataclasses.replace(config.task, action_hold=10))
    assert worst_eval_return(held) == -3000.0  # the evaluation scores every plant step
    assert worst_eval_return(dataclasses.replace(config, env="Pendulum-v1")) is None


# ----------------------------------------------------------- bad input never loses a run
def test_overwrite_checks_everything_before_it_deletes_the_old_run(tmp_path, capsys):
    old = tmp_path / "old"
    train(old, "--total-steps", "200")
    files = {p: p.read_bytes() for p in old.rglob("*") if p.is_file()}
    for argv, message in [
        (["--init-from", str(tmp_path / "nonexistent")], "does not exist"),
        (["--env", "Foo-v9"], "neither an arm variant"),
        (["--init-from", str(old)], "the folder that --overwrite would delete"),
        (["--init-from", f"{tmp_path}/./old/best/"], "the folder that --overwrite would delete"),
        (["--sac.init-action", "0", "0"], "init_action=(0.0, 0.0) has 2 values"),
        (["--seed", "-1"], "seed=-1"),
    ]:
        with pytest.raises(SystemExit) as err:
            train(old, "--total-steps", "200", "--overwrite", *argv)
        assert err.value.code == 2
        assert message in capsys.readouterr().err, argv
        assert {p: p.read_bytes() for p in old.rglob("*") if p.is_file()} == files, argv


def test_overwrite_replaces_only_a_run_folder(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "precious.txt").write_text("keep me")
    with pytest.raises(SystemExit) as err:
        train(mine, "--total-steps", "50", "--overwrite")
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert str(mine) in message and "no config.json" in message and "precious.txt" in message
    assert (mine / "precious.txt").read_text() == "keep me"
    with pytest.raises(SystemExit):  # without --overwrite: no advice that would fail
        train(mine, "--total-steps", "50")
    message = capsys.readouterr().err
    assert "cannot start a run in" in message and "--resume" not in message
    # A run folder with a file no run writes is not replaced either.
    run = tmp_path / "run"
    train(run, "--total-steps", "50")
    (run / "notes.md").write_text("my notes")
    with pytest.raises(SystemExit):
        train(run, "--total-steps", "50", "--overwrite")
    assert "notes.md" in capsys.readouterr().err and (run / "notes.md").exists()
    (run / "notes.md").unlink()
    train(run, "--total-steps", "50", "--overwrite", "--train.checkpoint-every-steps", "25")
    # Nor one with something of someone else's inside the folders a run writes.
    checkpoint = max((run / "checkpoint").glob("ckpt-*"))
    for mine, shown in [
        (checkpoint / "my-analysis.npy", f"checkpoint/{checkpoint.name}/my-analysis.npy"),
        (run / "tb" / "plots" / "a.png", "tb/plots/"),
    ]:
        mine.parent.mkdir(exist_ok=True)
        mine.write_text("mine")
        with pytest.raises(SystemExit):
            train(run, "--total-steps", "50", "--overwrite")
        assert f"it holds {shown}, which no run writes" in capsys.readouterr().err
        assert mine.read_text() == "mine"
        mine.unlink()
    (run / "tb" / "plots").rmdir()
    train(run, "--total-steps", "50", "--overwrite")  # the run's own files only: replaced
    link = tmp_path / "link"
    link.symlink_to(run)
    with pytest.raises(SystemExit):  # rmtree cannot replace a link: refused, not an OSError
        train(link, "--total-steps", "50", "--overwrite")
    assert "it is a symbolic link" in capsys.readouterr().err and (run / "summary.json").exists()
    # An exported policy and a run's best/ are not run folders: --overwrite keeps them.
    export = export_policy(run, tmp_path / "export")
    for folder, shown in ((export, "SOURCE.md"), (run / "best", "best.json")):
        files = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
        with pytest.raises(SystemExit):
            train(folder, "--total-steps", "50", "--overwrite")
        assert f"it holds {shown}, which no run writes" in capsys.readouterr().err
        assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == files
    # The debris of a killed start (the experiment runner overwrites it) is replaced.
    debris = tmp_path / "debris"
    (debris / "tb").mkdir(parents=True)
    (debris / "tb" / "events.out.tfevents.1.host.1").write_bytes(b"")
    (debris / ".config.json.abc123.tmp").write_text("{")
    (debris / "checkpoint" / ".ckpt-000000025.k2j1").mkdir(parents=True)  # a killed save
    (debris / "checkpoint" / ".ckpt-000000025.k2j1" / "state.pt").write_bytes(b"")
    (debris / "checkpoint" / ".ckpt-000000025.k2j1" / ".real.npz.x1y2.tmp").write_bytes(b"")
    train(debris, "--total-steps", "50", "--overwrite")
    assert (debris / "summary.json").is_file() and not (debris / ".config.json.abc123.tmp").exists()


def test_seed_fields_are_validated_in_the_config():
    from cmpo.engine.config import TaskSettings

    assert RunConfig(seed=2**32 - 1).seed == 2**32 - 1 and RunConfig(seed=None).seed is None
    for bad in (-1, 2**32, True, 1.0):
        with pytest.raises(ValueError, match=r"RunConfig.seed=.*expected an integer in \[0"):
            RunConfig(seed=bad)
    with pytest.raises(ValueError, match=r"TaskSettings.eval_seed=-1: expected an integer"):
        TaskSettings(eval_seed=-1)
    # every seed the periodic evaluation uses (eval_seed … eval_seed + n − 1) is checked
    top = TaskSettings(eval_seed=2**32 - 2, arm_eval_runs=3)
    with pytest.raises(ValueError, match=r"eval_seed=4294967294 with task.arm_eval_runs=3"):
        RunConfig(task=top)
    assert RunConfig(task=TaskSettings(eval_seed=2**32 - 3, arm_eval_runs=3))


def test_resume_takes_the_folder_however_it_is_spelled(tmp_path, capsys, monkeypatch):
    run = tmp_path / "run"
    train(run, "--total-steps", "50")
    monkeypatch.chdir(tmp_path)
    for spelled in (f"{run}/", "./run", "run/", f"{tmp_path}//run", f"{tmp_path}/./run"):
        for argv in (["--resume", spelled], [f"--resume={spelled}"]):
            with pytest.raises(SystemExit):
                main(["train", *argv])
            err = capsys.readouterr().err
            assert "has finished" in err and "drop the other options" not in err, spelled


def test_a_non_finite_loss_is_a_clear_error_and_the_checkpoint_stays(tmp_path, capsys):
    run = tmp_path / "run"
    with pytest.raises(SystemExit) as err:
        train(run, "--total-steps", "600", "--train.learning-starts", "250",
              "--sac.lr-actor", "1e8", "--sac.lr-critic", "1e8")  # fmt: skip
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert message.startswith("cmpo: error: SAC update") and "non-finite loss" in message
    assert latest_checkpoint(run / "checkpoint") is not None  # the first episode's (200 steps)
    # A rate so large that the first step leaves NaN weights while its losses were finite: the
    # actor's next action says so, naming the rates, not the env's "action has nan".
    with pytest.raises(SystemExit):
        train(tmp_path / "huge", "--total-steps", "600", "--train.learning-starts", "250",
              "--sac.lr-actor", "1e30", "--sac.lr-critic", "1e30")  # fmt: skip
    message = capsys.readouterr().err
    assert message.startswith("cmpo: error: the actor's action [nan") and (
        "is not finite after SAC update 1:" in message and "--sac.lr-actor 1e+30" in message
    )


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        (
            "pendulum",
            "observations of size 3 and actions of size 1, this run's env 8 and 6",
        ),
        ("other-sizes", "its sac.hidden_sizes are [8, 8], this run's are [16, 16]"),
        ("corrupt", "agent.pt cannot be loaded"),
        ("no-agent", "has no trained agent yet"),
    ],
)
def test_an_init_from_that_cannot_start_leaves_no_folder(tmp_path, capsys, kind, message):
    source = tmp_path / "source"
    if kind == "pendulum":
        main(["train", "--env", "Pendulum-v1", "--total-steps", "50", "--sac.hidden-sizes",
              "16", "16", "--task.eval-episodes", "1", "--out", str(source)])  # fmt: skip
    elif kind == "other-sizes":
        train(source, "--total-steps", "50", "--sac.hidden-sizes", "8", "8")
    else:
        train(source, "--total-steps", "50")  # 50 steps: no checkpoint, only agent.pt
        if kind == "corrupt":
            (source / "agent.pt").write_bytes(b"not a torch file")
        else:
            (source / "agent.pt").unlink()
    capsys.readouterr()
    with pytest.raises(SystemExit) as err:
        train(tmp_path / "tuned", "--total-steps", "50", "--init-from", str(source))
    assert err.value.code == 2
    got = capsys.readouterr().err
    assert f"--init-from {source}" in got and message in got
    assert not (tmp_path / "tuned").exists()


def test_a_start_that_fails_before_its_first_step_removes_only_its_own_folder(
    tmp_path, capsys, monkeypatch
):
    import cmpo.algos.sac

    def broken(run):
        run.make_env()
        raise ValueError("a set-up failure of the loop")

    monkeypatch.setattr(cmpo.algos.sac, "train", broken)
    with pytest.raises(SystemExit):
        train(tmp_path / "new", "--total-steps", "50")
    err = capsys.readouterr().err
    assert "a set-up failure of the loop" in err and "removed" in err
    assert not (tmp_path / "new").exists()
    (tmp_path / "mine").mkdir()  # a folder that existed before the command stays
    with pytest.raises(SystemExit):
        train(tmp_path / "mine", "--total-steps", "50")
    assert (tmp_path / "mine").is_dir() and "removed" not in capsys.readouterr().err


def test_an_out_that_is_a_file_is_a_clear_error(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("hi")
    for out, message in [
        (afile, "is a file"),
        (afile / "sub", f"lies under the file {str(afile)!r}"),
    ]:
        with pytest.raises(SystemExit) as err:
            train(out, "--total-steps", "50")
        assert err.value.code == 2
        assert message in capsys.readouterr().err
    assert afile.read_text() == "hi"


def _saved_checkpoint(folder: Path) -> Path:
    """A checkpoint with one real buffer of 3 transitions, as ``Run.save`` writes it."""
    from cmpo.engine.checkpoint import save_checkpoint
    from cmpo.replay import ReplayBuffer

    buffer = ReplayBuffer(8, obs_shape=(3,), action_shape=(2,))
    for _ in range(3):
        buffer.add(np.zeros(3), np.zeros(2), 0.0, np.zeros(3), False, False)
    tensors = {"agent": {"w": torch.zeros(2)}}
    return save_checkpoint(folder, "ckpt-3", tensors, {"real": buffer}, {"env_steps": 3})


def test_damaged_checkpoint_buffers_raise_checkpoint_errors_naming_the_file(tmp_path):
    from cmpo.engine.checkpoint import CheckpointError, load_checkpoint
    from cmpo.replay import ReplayBuffer

    ckpt = _saved_checkpoint(tmp_path)
    loaded = load_checkpoint(ckpt)
    assert len(ReplayBuffer.load(loaded.buffers["real"])) == 3
    with pytest.raises(CheckpointError, match=r"ckpt-3 has no model\.npz: incomplete"):
        loaded.buffers["model"]  # what MBPO's resume asks for (a KeyError before)
    real = ckpt / "real.npz"
    real.write_bytes(real.read_bytes()[:2000])  # a truncated write: BadZipFile before
    with pytest.raises(CheckpointError, match=r"real\.npz cannot be read, it is truncated"):
        load_checkpoint(ckpt)
    real.unlink()
    with pytest.raises(CheckpointError, match=r"has no real\.npz"):
        load_checkpoint(ckpt).buffers["real"]


def test_checkpoint_files_are_checked_reproducible_and_readable_by_others(tmp_path):
    import zipfile

    from cmpo.engine.checkpoint import CheckpointError, load_checkpoint, save_tensors
    from cmpo.io import DIR_MODE, FILE_MODE, atomic_write

    ckpt = _saved_checkpoint(tmp_path)
    # mkdtemp's 0700 and mkstemp's 0600 would hide a checkpoint on a shared file system.
    assert ckpt.stat().st_mode & 0o777 == DIR_MODE
    assert (ckpt / "real.npz").stat().st_mode & 0o777 == FILE_MODE
    # One flipped byte inside a tensor: torch.load would read it as another number.
    state = ckpt / "state.pt"
    with zipfile.ZipFile(state) as archive:
        info = next(i for i in archive.infolist() if "/data/" in i.filename)
    raw = bytearray(state.read_bytes())
    name_and_extra = int.from_bytes(
        raw[info.header_offset + 26 : info.header_offset + 28], "little"
    )
    name_and_extra += int.from_bytes(
        raw[info.header_offset + 28 : info.header_offset + 30], "little"
    )
    raw[info.header_offset + 30 + name_and_extra] ^= 0xFF  # the first byte of its data
    state.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=rf"{info.filename!r} fails its CRC check"):
        load_checkpoint(ckpt)
    # Equal tensors, equal bytes, whatever the temporary name of the atomic write.
    tensors = {"w": torch.arange(4.0)}
    a = atomic_write(tmp_path / "a.pt", lambda tmp: save_tensors(tensors, tmp))
    b = atomic_write(tmp_path / "b.pt", lambda tmp: save_tensors(tensors, tmp))
    assert a.read_bytes() == b.read_bytes()
    # A later save removes what a killed one left in checkpoint/.
    (tmp_path / ".ckpt-9.abcd").mkdir()
    (tmp_path / ".latest.json.ab12.tmp").write_text("{")
    _saved_checkpoint(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_empty_checkpoint_state_says_why_it_cannot_be_loaded(tmp_path):
    from cmpo.engine.checkpoint import CheckpointError, load_checkpoint

    ckpt = _saved_checkpoint(tmp_path)
    (ckpt / "state.pt").write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"state\.pt cannot be loaded.*the file is empty"):
        load_checkpoint(ckpt)
