"""``train.keep_best``: the policy of the best periodic evaluation is kept in ``RUN_DIR/best``."""

import csv
import json
import shutil

import numpy as np
import pytest
import torch
from test_engine import TINY

from cmpo.cli import main
from cmpo.engine.checkpoint import latest_checkpoint, load_checkpoint
from cmpo.engine.config import TrainSettings, preset_config
from cmpo.engine.run import Run, arm_controller, load_agent, make_env
from cmpo.evaluation.agent import AgentController
from cmpo.evaluation.rollout import rollout

# Seed 4's tiny run has its best evaluation before its last one (checked below), so that the
# kept policy is not simply the final agent.
ARGS = [*TINY, "--seed", "4", "--total-steps", "1500", "--train.no-progress"]
ARGS += ["--train.keep-checkpoints", "10"]  # every episode's checkpoint, to resume from any


def evals(folder):
    with open(folder / "eval.csv") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("best")
    main(["train", *ARGS, "--out", str(root / "on")])
    main(["train", *ARGS, "--train.no-keep-best", "--out", str(root / "off")])
    return root / "on", root / "off"


def test_best_holds_the_policy_of_the_highest_eval_return(runs):
    on, _ = runs
    rows = evals(on)
    returns = [float(r["return"]) for r in rows]
    first_max = int(np.argmax(returns))
    assert first_max < len(rows) - 1, "the test needs a run whose best evaluation is not its last"
    best = json.loads((on / "best" / "best.json").read_text())
    assert best["selected_by"] == "return"
    assert best["env_steps"] == int(rows[first_max]["env_steps"])
    assert best["return"] == pytest.approx(returns[first_max], rel=1e-12)
    assert json.loads((on / "summary.json").read_text())["best_eval"] == {
        k: v for k, v in best.items() if k != "selected_by"
    }

    # best/ is a run folder of its own: its agent replays the kept evaluation exactly
    config, agent = load_agent(on / "best")
    env = make_env(config, evaluation=True)
    controller = arm_controller(AgentController(agent), config)
    record = rollout(controller, env.config, config.task.eval_seed)
    assert float(record.reward.sum()) == pytest.approx(best["return"], rel=1e-9)
    # ... and it is not the final agent
    final = torch.load(on / "agent.pt", weights_only=True)["actor"]
    kept = torch.load(on / "best" / "agent.pt", weights_only=True)["actor"]
    assert any(not torch.equal(final[k], kept[k]) for k in final)


def test_keeping_the_best_policy_does_not_change_training(runs):
    on, off = runs
    assert not (off / "best").exists()
    assert json.loads((off / "summary.json").read_text())["best_eval"] is None
    for name in ("eval.csv", "metrics.csv"):
        assert (on / name).read_text() == (off / name).read_text(), name
    a = torch.load(on / "agent.pt", weights_only=True)["actor"]
    b = torch.load(off / "agent.pt", weights_only=True)["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_evaluate_reads_the_best_folder(runs, tmp_path):
    on, _ = runs
    out = tmp_path / "ev"
    main(["evaluate", "--controller", "agent", "--run", str(on / "best"), "--duration", "6",
          "--out", str(out)])  # fmt: skip
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"] == str(on / "best") and metrics["controller"] == "agent"


def test_a_tie_a_divergence_or_a_non_finite_return_is_not_kept(tmp_path):
    run = Run.start(tmp_path / "r", preset_config("quick"))
    run.best_eval = {"env_steps": 10, "return": 5.0}
    agent = None  # never touched: nothing is kept
    assert not run.keep_if_best(agent, {"return": 5.0})  # type: ignore[arg-type]
    assert not run.keep_if_best(agent, {"return": float("nan")})  # type: ignore[arg-type]
    assert not run.keep_if_best(agent, {"return": float("inf")})  # type: ignore[arg-type]
    diverged = {"return": 9.0, "diverged": 1.0}
    assert not run.keep_if_best(agent, diverged)  # type: ignore[arg-type]
    assert run.best_eval == {"env_steps": 10, "return": 5.0}
    assert not (tmp_path / "r" / "best").exists()


def test_keep_best_must_be_a_bool():
    with pytest.raises(ValueError, match="keep_best"):
        TrainSettings(keep_best=1)  # type: ignore[arg-type]


def actor_of(path):
    return torch.load(path, weights_only=True)["actor"]


def unfinish(run, keep_until):
    """A copy of the finished ``run`` as if killed after its checkpoint at ``keep_until`` steps."""
    for name in ("summary.json", "agent.pt"):
        (run / name).unlink()
    for ckpt in (run / "checkpoint").glob("ckpt-*"):
        if int(ckpt.name.split("-")[1]) > keep_until:
            shutil.rmtree(ckpt)
    (run / "checkpoint" / "latest.json").write_text(json.dumps({"name": f"ckpt-{keep_until:09d}"}))


def test_a_resumed_run_keeps_the_best_from_before_the_kill(runs, tmp_path):
    """The best (600 steps) beats every later evaluation; the resume starts at 1 200 steps."""
    on = runs[0]
    copy = shutil.copytree(on, tmp_path / "copy")
    unfinish(copy, 1200)
    shutil.rmtree(copy / "best")  # rewritten from the checkpoint, weights and all
    main(["train", "--resume", str(copy)])
    assert (copy / "best" / "best.json").read_text() == (on / "best" / "best.json").read_text()
    kept, original = actor_of(copy / "best" / "agent.pt"), actor_of(on / "best" / "agent.pt")
    assert all(torch.equal(kept[k], original[k]) for k in original)


def test_a_resume_drops_a_best_kept_after_its_checkpoint(runs, tmp_path):
    """best/ is the checkpoint's: none at 200 steps (no evaluation yet), 300's at 400 steps."""
    on = runs[0]
    for step, expected in ((200, None), (400, 300)):
        copy = shutil.copytree(on, tmp_path / f"copy{step}")
        unfinish(copy, step)
        best = (copy / "best" / "best.json").read_text()
        run = Run.resume(copy)
        # best/ changes when the loop starts (its first reset), not when the run is read
        assert (copy / "best" / "best.json").read_text() == best
        run.reset_env(run.make_env())
        run.logger.close()
        if expected is None:
            assert not (copy / "best").exists()
        else:
            assert json.loads((copy / "best" / "best.json").read_text())["env_steps"] == expected
    main(["train", "--resume", str(copy)])  # the replay finds the same best again
    assert (copy / "best" / "best.json").read_text() == (on / "best" / "best.json").read_text()


def test_the_best_folder_fine_tunes_but_does_not_resume(runs, tmp_path, capsys):
    on = runs[0]
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(on / "best")])
    assert "only evaluates" in capsys.readouterr().err
    main(["train", *TINY, "--init-from", str(on / "best"), "--total-steps", "150",
          "--train.no-progress", "--out", str(tmp_path / "ft")])  # fmt: skip
    assert json.loads((tmp_path / "ft" / "config.json").read_text())["init_from"] == str(
        on / "best"
    )


def test_checkpoints_carry_the_best_evaluation_so_far(runs, tmp_path):
    """A resumed run compares new evaluations with the best before the kill, not from zero."""
    on = shutil.copytree(runs[0], tmp_path / "on")  # a resumed Run cuts its CSVs back
    path = latest_checkpoint(on / "checkpoint")
    checkpoint = load_checkpoint(path)
    step = checkpoint.state["env_steps"]
    before = [r for r in evals(on) if int(r["env_steps"]) <= step]
    best = max(before, key=lambda r: float(r["return"]))
    assert checkpoint.state["best_eval"]["env_steps"] == int(best["env_steps"])
    resumed = Run(on, load_agent(on)[0], checkpoint)
    assert resumed.best_eval == checkpoint.state["best_eval"]
    resumed.logger.close()


def test_several_arm_evaluation_runs_average_their_seeds_and_leave_training_alone(runs, tmp_path):
    from cmpo.evaluation.metrics import flat_metrics, record_metrics

    _, off = runs
    main(["train", *ARGS, "--train.no-keep-best", "--task.arm-eval-runs", "3",
          "--out", str(tmp_path / "three")])  # fmt: skip
    three = evals(tmp_path / "three")
    one = evals(off)
    assert [r["env_steps"] for r in three] == [r["env_steps"] for r in one]
    # the first seed's run is the one-run evaluation; the other two are new draws
    assert all(float(a["return"]) != float(b["return"]) for a, b in zip(three, one, strict=True))
    # the final agent, evaluated seed by seed, gives the last row's means
    config, agent = load_agent(tmp_path / "three")
    env = make_env(config, evaluation=True)
    per_seed = []
    for i in range(3):
        record = rollout(arm_controller(AgentController(agent), config), env.config, 10_000 + i)
        per_seed.append(flat_metrics(record_metrics(record, env.config.dt)))
    for key in ("return", "rmse_1", "rmse_2", "input_cost_1"):
        expected = np.mean([m[key] for m in per_seed])
        assert float(three[-1][key]) == pytest.approx(expected, rel=1e-6), key
    assert float(one[-1]["return"]) == pytest.approx(per_seed[0]["return"], rel=1e-6)
    # evaluating more draws the training's random numbers no more: the same final weights
    a = torch.load(off / "agent.pt", weights_only=True)["actor"]
    b = torch.load(tmp_path / "three" / "agent.pt", weights_only=True)["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_arm_eval_runs_must_be_positive():
    from cmpo.engine.config import TaskSettings

    with pytest.raises(ValueError, match="arm_eval_runs"):
        TaskSettings(arm_eval_runs=0)


def test_mean_metrics_refuses_no_runs_or_mismatched_keys():
    from cmpo.evaluation.metrics import mean_metrics

    with pytest.raises(ValueError, match="same metric keys"):
        mean_metrics([])
    with pytest.raises(ValueError, match="same metric keys"):
        mean_metrics([{"rmse_1": 1.0}, {"rmse_2": 1.0}])
