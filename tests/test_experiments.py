"""cmpo.experiments: run declaration, resume logic, statistics, backends, figures, reports."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import typing
from pathlib import Path

import numpy as np
import pytest
import tyro

from cmpo.cli import ExperimentName, Train, main
from cmpo.engine.config import preset_config, to_dict
from cmpo.experiments import EXPERIMENTS, get_experiment, run_experiment, stats
from cmpo.experiments.base import eval_seed
from cmpo.experiments.report import (
    Condition,
    at_least,
    compare,
    compare_statistic,
    sign,
    verdict,
    verdict_table,
    within,
)
from cmpo.experiments.results import read_csv, read_json
from cmpo.experiments.runner import (
    Outcome,
    RunnerError,
    agent_digest,
    build_jobs,
    check_existing,
    job_state,
    run_jobs,
)
from cmpo.experiments.spec import Budget, EvalSpec, Layout, Plan, RunSpec, parse_override
from cmpo.experiments.training import threshold_eval

#: The tiny budget of the real runs here: a few seconds per run on a busy core.
TINY = (
    ("total_steps", 200),
    ("task.train_duration", 1.0),
    ("task.eval_duration", 5.5),
    ("sac.hidden_sizes", (8,)),
    ("sac.batch_size", 16),
    ("train.learning_starts", 50),
    ("train.eval_every", 100),
)
TINY_BUDGET = Budget("quick", TINY)
REPO = Path(__file__).resolve().parents[1]


# ============================================================================ declarations
def test_run_names_are_derived_from_the_fields_alone():
    a = RunSpec("cmpo", "basic", 0, (("model.lr", 1e-4), ("cmpo.expansion", False)))
    b = RunSpec("cmpo", "basic", 0, (("cmpo.expansion", False), ("model.lr", 0.0001)))
    assert a == b and hash(a) == hash(b) and a.name == b.name
    assert a.name == "cmpo-basic-no_expansion-model.lr=0.0001-s0"
    assert RunSpec("cmpo", "basic", 1).name != RunSpec("cmpo", "basic", 2).name
    long = RunSpec(
        "cmpo",
        "basic",
        0,
        tuple((f"cmpo.{k}", 0.01) for k in ("eta_lr", "kappa", "eta_target", "xi_min", "xi_init")),
    )
    assert long.name.startswith("cmpo-basic-cfg") and len(long.name) < 40


def test_budget_drops_overrides_equal_to_the_preset():
    budget = Budget("quick")
    assert budget.run("cmpo", "basic", 0, {"sac.lr-actor": 3e-4}) == RunSpec("cmpo", "basic", 0)
    assert budget.run("cmpo", "basic", 0, {"--model.lr": 1e-4}).overrides == (("model.lr", 1e-4),)
    assert Budget("quick", TINY).tag != Budget("quick").tag != Budget("paper").tag


def test_bad_declarations_name_the_value_and_what_is_accepted():
    with pytest.raises(ValueError, match=r"unknown override 'sac\.lr_acter'.*lr_actor"):
        RunSpec("sac", "basic", 0, (("sac.lr_acter", 1e-3),))
    with pytest.raises(ValueError, match=r"lr_actor=-1.0; accepted: a finite float > 0"):
        Budget().run("sac", "basic", 0, {"sac.lr_actor": -1.0})
    with pytest.raises(ValueError, match="unknown algorithm 'td3'"):
        RunSpec("td3", "basic", 0)
    with pytest.raises(ValueError, match=r"set by the run declaration, .*; choose how many"):
        RunSpec("sac", "basic", 0, (("seed", 3),))
    with pytest.raises(ValueError, match=r"not an override; choose it with .*--preset"):
        RunSpec("sac", "basic", 0, (("preset", "paper"),))
    with pytest.raises(ValueError, match=r"unknown preset 'slow'.*quick, paper"):
        Budget("slow")
    with pytest.raises(ValueError, match="unknown controller 'lqr'"):
        EvalSpec("lqr", "basic", 0)
    with pytest.raises(ValueError, match="needs run="):
        EvalSpec("agent", "basic", 0)
    assert parse_override("cmpo.no-expansion=False") == ("cmpo.no_expansion", False)
    with pytest.raises(ValueError, match=r"task\.arm_eval_runs=3.*accepted: 1"):
        threshold_eval(Budget("quick", (("task.arm_eval_runs", 3),)))


def test_the_pid_threshold_is_scored_with_the_runs_own_reward(tmp_path, capsys):
    # C4's "90 % of the tuned PID's return" must be on the scale of the runs' eval.csv: under
    # pid-start (steep, tailed reward) a SPEC-reward PID return put the line at a third.
    assert threshold_eval(Budget("quick")).reward == (0.35, 2.0, 0.0)
    assert threshold_eval(Budget("quick")).name == "pid-basic-p0.75-d30-s10000"
    steep = threshold_eval(Budget("pid-start"))
    assert steep.reward == (0.02, 100.0, 0.1)
    assert steep.name == "pid-basic-p0.75-d30-s10000-r0.02_100_0.1"
    assert steep.args()[-6:] == [
        "--reward-sigma", "0.02", "--reward-varsigma", "100.0", "--reward-tail", "0.1"
    ]  # fmt: skip
    returns = {}
    for label, spec in (("spec", threshold_eval(Budget("quick"))), ("steep", steep)):
        main(["evaluate", *spec.args(), "--duration", "6", "--out", str(tmp_path / label)])
        returns[label] = json.loads((tmp_path / label / "metrics.json").read_text())
    capsys.readouterr()
    # The same run of the same PID (rmse equal), scored by another reward.
    assert returns["spec"]["rmse"] == returns["steep"]["rmse"]
    assert "reward" not in returns["spec"]
    assert returns["steep"]["reward"] == {"sigma": 0.02, "varsigma": 100.0, "tail": 0.1}
    assert returns["steep"]["return"] > 1.05 * returns["spec"]["return"]


def test_generated_train_options_parse_to_the_declared_config(tmp_path):
    """What the runner passes to `cmpo train` is exactly the config it checks folders against."""
    layout = Layout(tmp_path, TINY_BUDGET)
    plan = get_experiment("all").declare(1, TINY_BUDGET)
    specs = {s.name: s for s in plan.runs}
    picked = [n for n in specs if "from_" in n or "no_posneg" in n or "sac.lr" in n][:3]
    picked.append("cmpo-basic-s0")
    for job in build_jobs(plan, layout):
        if job.kind != "train" or job.name not in picked:
            continue
        spec = specs[job.name]
        parsed = tyro.cli(
            Train,
            args=[*job.args, "--out", job.folder],
            default=Train(config=preset_config("quick")),
        )
        source = layout.run_folder(spec.init_from) if spec.init_from else None
        assert to_dict(parsed.config) == to_dict(spec.config(TINY_BUDGET, source)), job.name


def test_every_experiment_plans_under_the_pid_start_preset(tmp_path):
    """Each run of ``all`` resolves under ``pid-start`` and its options parse to that config."""
    budget = Budget("pid-start", TINY)
    layout = Layout(tmp_path, budget)
    plan = get_experiment("all").declare(1, budget)
    specs = {s.name: s for s in plan.runs}
    finetuned = [s for s in plan.runs if s.init_from is not None]
    assert finetuned and all(
        s.config(budget, tmp_path).train.init_policy == "random" for s in finetuned
    )
    for job in build_jobs(plan, layout):
        if job.kind != "train":
            continue
        spec = specs[job.name]
        source = layout.run_folder(spec.init_from) if spec.init_from else None
        config = spec.config(budget, source)
        assert config.preset == "pid-start"
        assert config.train.init_policy == ("random" if source else "pid"), job.name
        parsed = tyro.cli(
            Train,
            args=[*job.args, "--out", job.folder],
            default=Train(config=preset_config("pid-start")),
        )
        assert to_dict(parsed.config) == to_dict(config), job.name


def test_plans_share_runs_and_keep_sources_first():
    budget = Budget()
    plan = get_experiment("all").declare(0, budget)  # each member's default seeds
    names = [r.name for r in plan.runs]
    assert len(names) == len(set(names))
    assert names.count("cmpo-basic-s0") == 1
    assert sum(re.fullmatch(r"cmpo-basic-s\d+", n) is not None for n in names) == 5
    for i, spec in enumerate(plan.runs):
        if spec.init_from is not None:
            assert names.index(spec.init_from.name) < i
    ft = [r for r in plan.runs if r.init_from is not None]
    assert len(ft) == 3 and all(dict(r.overrides)["total_steps"] == 4000 for r in ft)
    training = get_experiment("training").declare(5, budget)
    assert {r.algo for r in training.runs} == {"sac", "mbpo", "ampo", "cmpo"}
    assert len(training.runs) == 20
    evals = {e.name for e in get_experiment("generalization").declare(3, budget).evals}
    assert f"pid-small-change-p0.75-d30-s{eval_seed(2)}" in evals
    assert set(typing.get_args(ExperimentName)) == set(EXPERIMENTS)


def test_bad_experiment_input_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(
        ValueError, match=r"unknown experiment 'trainnig': expected one of .*training"
    ):
        run_experiment("trainnig", tmp_path)
    with pytest.raises(ValueError, match=r"--seeds 0: expected an integer >= 1"):
        run_experiment("training", tmp_path, seeds=0)
    with pytest.raises(ValueError, match="unknown backend 'slurm': expected one of local, ray"):
        run_experiment("training", tmp_path, backend="slurm")
    from cmpo.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["experiment", "training", "--seeds", "0", "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "--seeds 0: expected an integer >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["experiment", "training", "--backend", "slurm", "--out", str(tmp_path)])
    assert "slurm" in capsys.readouterr().err


def test_dry_run_lists_states_and_runs_nothing(tmp_path):
    lines: list[str] = []
    result = run_experiment("ablation", tmp_path, seeds=2, dry_run=True, echo=lines.append)
    assert len(result.plan.runs) == 8 and not result.outcomes
    assert "8 runs and 0 evaluations" in lines[0] and "8 to start" in lines[0]
    assert not (tmp_path / "runs").exists()


# ============================================================================ resume logic
STUB = textwrap.dedent(
    """
    import json, os, sys, time
    from pathlib import Path

    args = sys.argv[1:]
    calls = Path(os.environ["STUB_CALLS"])
    def opt(name):
        return args[args.index(name) + 1]
    def record(what, folder):
        with open(calls, "a") as f:
            f.write(f"{what} {Path(folder).name}\\n")
    def maybe_fail(name):
        fail = os.environ.get("STUB_FAIL", "")
        if fail and fail == name:
            marker = calls.with_name(f"failed-{name}")
            if os.environ.get("STUB_FAIL_ALWAYS") or not marker.exists():
                marker.touch()
                print(f"stub failure of {name}", file=sys.stderr)
                sys.exit(3)
    if args[0] == "train":
        if "--resume" in args:
            folder = Path(opt("--resume"))
            record("resume", folder)
        else:
            folder = Path(opt("--out"))
            record("start", folder)
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "config.json").write_text("{}")
        maybe_fail(folder.name)
        if os.environ.get("STUB_HANG") == folder.name:
            time.sleep(120)
        (folder / "eval.csv").write_text("env_steps,return,diverged\\n100,1.0,0\\n200,2.0,0\\n")
        (folder / "agent.pt").write_text(str(time.time_ns()))  # each training its own weights
        (folder / "summary.json").write_text(json.dumps({"env_steps": 200, "wall_time_s": 1.0}))
    else:
        folder = Path(opt("--out"))
        record("evaluate", folder)
        maybe_fail(folder.name)
        if os.environ.get("STUB_TOUCH_AGENT") and "--run" in args:  # retrained meanwhile
            (Path(opt("--run")) / "agent.pt").write_text(str(time.time_ns()))
        folder.mkdir(parents=True)
        (folder / "metrics.json").write_text(json.dumps({"rmse": [0.01, 0.02]}))
        (folder / "trajectory.csv").write_text("t\\n0.01\\n")
    """
)


@pytest.fixture
def stub(tmp_path, monkeypatch):
    """A fake `cmpo` command that records its calls; returns (command, calls file)."""
    script = tmp_path / "stub_cmpo.py"
    script.write_text(STUB)
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv("STUB_CALLS", str(calls))
    for name in ("STUB_FAIL", "STUB_FAIL_ALWAYS", "STUB_HANG", "STUB_TOUCH_AGENT"):
        monkeypatch.delenv(name, raising=False)
    return (sys.executable, str(script)), calls


def _calls(path: Path) -> list[str]:
    lines = path.read_text().splitlines() if path.exists() else []
    path.unlink(missing_ok=True)
    return sorted(lines)


def _stub_plan() -> Plan:
    runs = [RunSpec("sac", "basic", s) for s in range(3)]
    ft = RunSpec("sac", "large-change", 0, (("total_steps", 50),), runs[0])
    evals = [EvalSpec("agent", "basic", 1000, run=runs[1]), EvalSpec("pid", "basic", 1000)]
    return Plan((*runs, ft), tuple(evals))


def test_a_killed_experiment_finishes_only_what_is_missing(tmp_path, stub):
    """Kill the runner mid-run; re-running resumes the partial run, skips the done ones."""
    command, calls = stub
    layout = Layout(tmp_path / "out")
    plan = _stub_plan()
    jobs = build_jobs(plan, layout)
    script = textwrap.dedent(
        f"""
        import json
        from cmpo.experiments.runner import Job, run_jobs
        jobs = [Job.from_dict(d) for d in json.loads({json.dumps([j.to_dict() for j in jobs])!r})]
        run_jobs(jobs, workers=1, command={list(command)!r})
        """
    )
    env = {**os.environ, "STUB_HANG": "sac-basic-s1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", script], env=env, start_new_session=True, cwd=REPO
    )
    hung = layout.run_folder(plan.runs[1]) / "config.json"
    done = layout.run_folder(plan.runs[0]) / "summary.json"
    deadline = time.monotonic() + 60
    while not (hung.exists() and done.exists()) and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the runner and its child, like a crash or Ctrl-C
    proc.wait()
    assert hung.exists() and done.exists()
    states = {j.name: job_state(j) for j in jobs}
    assert states["sac-basic-s0"] == "done" and states["sac-basic-s1"] == "partial"
    before = done.stat().st_mtime_ns
    _calls(calls)

    said: list[str] = []
    outcomes = run_jobs(jobs, workers=2, command=command, echo=said.append)
    by_name = {Path(j.folder).name: outcomes[j.key].status for j in jobs}
    assert by_name["sac-basic-s0"] == "skipped"
    assert by_name["sac-basic-s1"] == "resumed"
    assert any(re.match(r"\[\d/\d\] done \(resumed\) sac-basic-s1 \(\d+ s\)", m) for m in said)
    assert all(o.ok for o in outcomes.values())
    ran = _calls(calls)
    assert "resume sac-basic-s1" in ran and not any("sac-basic-s0" == c.split()[1] for c in ran)
    assert done.stat().st_mtime_ns == before
    assert all(job_state(j) == "done" for j in jobs)
    # evaluations were renamed from NAME.partial into place
    assert not list((layout.out / "evals").rglob("*.partial"))

    again = run_jobs(jobs, workers=2, command=command)
    assert {o.status for o in again.values()} == {"skipped"}
    assert _calls(calls) == []


def test_an_agent_evaluation_is_redone_when_its_run_is_trained_again(tmp_path, stub):
    command, calls = stub
    layout = Layout(tmp_path / "out")
    plan = _stub_plan()
    jobs = build_jobs(plan, layout)
    assert all(o.ok for o in run_jobs(jobs, workers=2, command=command).values())
    _calls(calls)
    run = layout.run_folder(plan.runs[1])
    agent_eval = next(j for j in jobs if j.kind == "evaluate" and "--run" in j.args)
    source = json.loads((Path(agent_eval.folder) / "source.json").read_text())
    assert source == {"run": str(run), "agent_sha256": agent_digest(run)}
    # Deleted to be trained again: its evaluation is not done while the run is not.
    shutil.rmtree(run)
    assert job_state(agent_eval) == "missing"
    outcomes = run_jobs(jobs, workers=2, command=command)
    assert outcomes[agent_eval.key].status == "started"
    assert _calls(calls) == [
        f"evaluate {Path(agent_eval.folder).name}.partial",
        f"start {run.name}",
    ]
    # Trained again by hand, finished before the evaluation ran: another agent.pt.
    (run / "agent.pt").write_text("other weights")
    assert job_state(agent_eval) == "missing"
    assert run_jobs(jobs, workers=2, command=command)[agent_eval.key].status == "started"
    assert all(job_state(j) == "done" for j in jobs)


def test_an_evaluation_whose_agent_changes_while_it_runs_is_not_kept(tmp_path, stub, monkeypatch):
    command, _ = stub
    layout = Layout(tmp_path / "out")
    jobs = build_jobs(_stub_plan(), layout)
    agent_eval = next(j for j in jobs if j.kind == "evaluate" and "--run" in j.args)
    monkeypatch.setenv("STUB_TOUCH_AGENT", "1")  # another runner retrains the run meanwhile
    outcome = run_jobs(jobs, workers=2, retries=0, command=command)[agent_eval.key]
    assert outcome.status == "failed" and "agent.pt changed during it" in outcome.message
    assert job_state(agent_eval) == "missing" and not Path(agent_eval.folder).exists()


def test_failed_jobs_are_retried_then_reported_and_block_their_dependents(
    tmp_path, stub, monkeypatch
):
    command, calls = stub
    layout = Layout(tmp_path / "out")
    jobs = build_jobs(_stub_plan(), layout)
    monkeypatch.setenv("STUB_FAIL", "sac-basic-s0")  # fails once, then succeeds on the retry
    outcomes = run_jobs(jobs, workers=2, retries=1, command=command)
    first = outcomes[f"train:{RunSpec('sac', 'basic', 0).name}"]
    assert first.ok and first.attempts == 2
    assert "resume sac-basic-s0" in _calls(calls)  # the retry continued the partial folder

    other = Layout(tmp_path / "out2")
    jobs = build_jobs(_stub_plan(), other)
    monkeypatch.setenv("STUB_FAIL", "sac-basic-s1")
    monkeypatch.setenv("STUB_FAIL_ALWAYS", "1")
    outcomes = run_jobs(jobs, workers=2, retries=1, command=command)
    failed = outcomes["train:sac-basic-s1"]
    assert failed.status == "failed" and failed.attempts == 2
    assert "stub failure of sac-basic-s1" in failed.message
    blocked = outcomes["evaluate:agent_sac-basic-s1-basic-p0.75-d30-s1000"]
    assert blocked.status == "blocked" and "train:sac-basic-s1" in blocked.message
    assert outcomes["train:sac-large-change-total_steps=50-from_sac-basic-s0-s0"].ok
    assert len(outcomes) == len(jobs)  # nothing dropped


def test_a_folder_with_another_config_is_refused(tmp_path):
    layout = Layout(tmp_path, TINY_BUDGET)
    spec = TINY_BUDGET.run("sac", "basic", 0)
    plan = Plan((spec,))
    folder = layout.run_folder(spec)
    folder.mkdir(parents=True)
    other = to_dict(TINY_BUDGET.run("sac", "basic", 1).config(TINY_BUDGET))
    (folder / "config.json").write_text(json.dumps(other))
    with pytest.raises(RunnerError, match=r"different config.*seed: 1 \(folder\) vs 0"):
        check_existing(plan, layout)
    (folder / "config.json").write_text(json.dumps(to_dict(spec.config(TINY_BUDGET))))
    check_existing(plan, layout)
    # A progress bar does not change what a run computes: a --train.no-progress run counts.
    quiet = to_dict(spec.config(TINY_BUDGET))
    quiet["train"]["progress"] = not quiet["train"]["progress"]
    (folder / "config.json").write_text(json.dumps(quiet))
    check_existing(plan, layout)
    # SAC never reads the world model's or curiosity's settings; its own section counts.
    unread = to_dict(spec.config(TINY_BUDGET))
    unread["model"]["hidden_sizes"], unread["cmpo"]["eta_lr"] = [7, 7], 0.5
    (folder / "config.json").write_text(json.dumps(unread))
    check_existing(plan, layout)
    unread["sac"]["gamma"] = 0.5
    (folder / "config.json").write_text(json.dumps(unread))
    with pytest.raises(RunnerError, match=r"sac.gamma: 0.5 \(folder\)"):
        check_existing(plan, layout)


def test_real_tiny_experiment_killed_resumed_and_replotted(tmp_path):
    """`cmpo experiment` for real: killed in its second run, re-run, then re-run to re-plot."""
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "cmpo.cli", "experiment", "ablation", "--seeds", "1"]
    argv += ["--jobs", "1", "--out", str(out), "--override"]
    argv += [f"{k}={','.join(map(str, v)) if isinstance(v, tuple) else v}" for k, v in TINY]
    proc = subprocess.Popen(
        argv, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    layout = Layout(out, TINY_BUDGET)
    runs = get_experiment("ablation").declare(1, TINY_BUDGET).runs
    first, second = (layout.run_folder(spec) for spec in runs[:2])
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if (first / "summary.json").exists() and (second / "config.json").exists():
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the experiment and its training, mid-run
    proc.wait()
    assert (first / "summary.json").exists(), proc.stderr.read().decode() if proc.stderr else ""
    assert not (layout.run_folder(runs[-1])).exists()
    stamp = (first / "summary.json").stat().st_mtime_ns

    lines: list[str] = []
    result = run_experiment("ablation", out, seeds=1, overrides=TINY, jobs=2, echo=lines.append)
    status = {k.split(":", 1)[1]: o.status for k, o in result.outcomes.items()}
    assert status[first.name] == "skipped"
    assert status[second.name] in ("resumed", "skipped")  # skipped if it finished before the kill
    assert {status[layout.run_folder(r).name] for r in runs[2:]} == {"started"}
    assert not result.failed, [o.message for o in result.failed]
    assert (first / "summary.json").stat().st_mtime_ns == stamp
    report = (out / "ablation" / "report.md").read_text()
    assert "## C10" in report and "**Verdict:" in report and "4 of 4 finished" in report
    assert (out / "ablation" / "fig11_ablation_curves.png").stat().st_size > 10_000
    assert "| C10 |" in (out / "REPORT.md").read_text()

    lines.clear()
    again = run_experiment("ablation", out, seeds=1, overrides=TINY, echo=lines.append)
    assert {o.status for o in again.outcomes.values()} == {"skipped"}
    assert not any(line.startswith("running") for line in lines)
    assert (first / "summary.json").stat().st_mtime_ns == stamp


def test_an_own_experiment_registers_and_runs_with_its_report(tmp_path):
    # docs/experiments.md "Your own experiment": declare the jobs, analyse them into claims,
    # register, run by name; the runner, layout and reports are the built-in ones'.
    from cmpo.experiments.base import Context, Experiment, classical_eval, plan_of
    from cmpo.experiments.registry import EXPERIMENTS, register_experiment
    from cmpo.experiments.report import ClaimResult, at_most

    class PidOnly(Experiment):
        name = "pid-only"
        claims = ("X1",)
        default_seeds = 2
        summary = "the tuned PID tracks basic within 10 mrad"

        def declare(self, seeds, budget):
            evals = [classical_eval(budget, "pid", "basic", s) for s in range(seeds)]
            return plan_of([], {"pid": evals})

        def analyse(self, ctx: Context) -> list[ClaimResult]:
            evals = [classical_eval(ctx.budget, "pid", "basic", s) for s in range(ctx.seeds)]
            rmse = ctx.eval_values(evals, "rmse")
            condition = at_most("rmse at most 10 mrad", rmse, 0.01, "PID", 1e3, " mrad")
            return [ClaimResult("X1", self.summary, "none", [condition])]

    with pytest.raises(ValueError, match="exists already"):
        register_experiment(type("Again", (PidOnly,), {"name": "training"})())
    with pytest.raises(ValueError, match=r"is not a cmpo\.experiments\.base\.Experiment"):
        register_experiment("pid-only")  # type: ignore[arg-type]
    register_experiment(PidOnly())
    try:
        result = run_experiment("pid-only", tmp_path, overrides=TINY, jobs=2, echo=lambda m: None)
        assert not result.failed and len(result.outcomes) == 2
        report = (tmp_path / "pid-only" / "report.md").read_text()
        assert "rmse at most 10 mrad" in report and "(n=2)" in report
        assert "| X1 |" in (tmp_path / "REPORT.md").read_text()
        # The report says how to make it again: the Python call, as the CLI lists built-ins.
        assert "run_experiment('pid-only', " in report and "cmpo experiment pid-only" not in report
        verdicts = (tmp_path / "VERDICTS.md").read_text()
        assert "| claim | statement | verdict |" in verdicts and "SPEC §8" not in verdicts
        # An own reference reaches every evaluation of an experiment, as an own arm does.
        own = (*TINY, ("task.trajectory.offset", (0.3, -0.2)))
        result = run_experiment("pid-only", tmp_path / "own", overrides=own, echo=lambda m: None)
        assert not result.failed
        written = list((tmp_path / "own" / "evals").rglob("metrics.json"))
        assert len(written) == 2
        for path in written:
            assert json.loads(path.read_text())["task"]["trajectory"]["offset"] == [0.3, -0.2]
    finally:
        del EXPERIMENTS["pid-only"]


# ============================================================================ ray backend
# Ray's start-up and its trial processes take minutes when both cores already train.
@pytest.mark.timeout(1500)
def test_ray_backend_runs_a_two_run_experiment_and_reports_a_failing_trial(tmp_path):
    # `make test` installs the ray extra; a broken or missing Ray must fail here, not skip.
    import ray  # noqa: F401

    layout = Layout(tmp_path / "out", TINY_BUDGET)
    good = [TINY_BUDGET.run("sac", "basic", s) for s in (0, 1)]
    bad = TINY_BUDGET.run("sac", "no-such-env", 0)  # `cmpo train` rejects it every time
    jobs = build_jobs(Plan((*good, bad)), layout)
    lines: list[str] = []
    outcomes = run_jobs(
        jobs, "ray", workers=2, retries=1, echo=lines.append, storage=layout.out / "ray"
    )
    for spec in good:
        key = f"train:{spec.name}"
        assert outcomes[key].status == "started", outcomes[key].message
        assert (layout.run_folder(spec) / "summary.json").exists()
    failed = outcomes[f"train:{bad.name}"]
    assert failed.status == "failed" and "no-such-env" in failed.message
    log = Path(layout.log_file("train", bad.name)).read_text()
    assert log.count("=== ") == 2  # tried, then retried once
    assert any("ray: starting a local instance with 2 CPUs" in line for line in lines)
    again = run_jobs(jobs[:2], "ray", workers=2)  # done: no Ray at all
    assert {o.status for o in again.values()} == {"skipped"}


# ============================================================================ statistics
def test_statistics_on_known_samples():
    assert stats.interquartile_mean([10, 1, 2, 3, 4, 5, 6, 7]) == pytest.approx(4.5)
    assert stats.interquartile_mean([5.0]) == 5.0
    rng = np.random.default_rng(1)
    x = rng.normal(3.0, 1.0, size=40)
    low, high = stats.bootstrap_ci(x, seed=7)
    assert (low, high) == stats.bootstrap_ci(x, seed=7)  # seeded
    se = x.std(ddof=1) / math.sqrt(x.size)  # normal approximation: mean ± 1.96 se
    # Measured within 0.01 of the normal approximation; a 90 % interval would be 0.047 off.
    assert low == pytest.approx(x.mean() - 1.96 * se, abs=0.02)
    assert high == pytest.approx(x.mean() + 1.96 * se, abs=0.02)
    # 5 − mean of a resample of {1, 2, 3}: the extremes 1 and 3 each have probability
    # 1/27 ≈ 3.7 % > 2.5 %, so the exact 95 % percentile interval is (5 − 3, 5 − 1).
    assert stats.bootstrap_diff_ci([5.0, 5.0, 5.0], [1.0, 2.0, 3.0]) == (2.0, 4.0)
    s = stats.summarize([1, 2, 3, 4, 100])
    assert (s.n, s.mean, s.iqm) == (5, 22.0, 3.0)
    with pytest.raises(ValueError, match="non-finite"):
        stats.summarize([1.0, math.nan])
    with pytest.raises(ValueError, match="at least one value"):
        stats.bootstrap_ci([])


def test_paired_bootstrap_removes_the_shared_seed_variation():
    # Three agents of very different quality, each a little better under condition b.
    a = np.array([10.0, 100.0, 1000.0])
    b = a * 0.98
    low, high = stats.bootstrap_ratio_ci(b, a, paired=True)
    assert (low, high) == pytest.approx((0.98, 0.98))
    wide = stats.bootstrap_ratio_ci(b, a)  # apart: the agents' spread swamps the 2 %
    assert wide[0] < 0.2 and wide[1] > 5
    assert stats.bootstrap_diff_ci(b, a, paired=True)[1] < 0 < stats.bootstrap_diff_ci(b, a)[1]
    with pytest.raises(ValueError, match="equal sizes, got 3 and 2"):
        stats.bootstrap_diff_ci(a, a[:2], paired=True)
    # The conditions built on them: similar within ±5 % holds only when paired.
    assert within("similar", b, a, 0.05, ("b", "a"), paired=True).status == "holds"
    assert within("similar", b, a, 0.05, ("b", "a")).status == "weak"
    paired = compare("b lower", b, a, "lower", ("b", "a"), paired=True)
    assert paired.status == "holds" and "paired by seed" in paired.numbers
    assert compare("b lower", b, a, "lower", ("b", "a")).status == "weak"
    # A missing value drops its whole pair, never shifts the pairing.
    gap_b = np.array([b[0], math.nan, b[2]])
    kept = within("similar", gap_b, a, 0.05, ("b", "a"), paired=True)
    assert kept.status == "holds" and "0.98 [0.98, 0.98]" in kept.numbers
    assert kept.numbers.endswith("left out as not finite: 1 of 3 seed pairs")


def test_conditions_say_which_samples_they_left_out():
    # A seed that never reached a threshold (inf) or was not measured (NaN) is not a sample;
    # every condition says how many it set aside, so a group is not read as complete.
    never = [1.0, math.inf, 2.0]
    assert compare("", never, [3.0, 3.0], "lower", ("A", "B")).numbers.endswith(
        "left out as not finite: 1 of 3 samples of A"
    )
    assert within("", [1.0, 1.0], [1.0, math.nan], 0.25, ("A", "B")).numbers.endswith(
        "1 of 2 samples of B"
    )
    assert at_least("", never, 0.5, "steps").numbers.endswith("1 of 3 samples of steps")
    assert sign("", [math.nan, 0.2, 0.3], True, "slope").numbers.endswith("1 of 3 samples of slope")
    missing = compare("", [math.inf, math.inf], [3.0], "lower", ("A", "B"))
    assert missing.status == "missing" and missing.numbers.endswith("2 of 2 samples of A")
    spread = compare_statistic("", lambda g: 1.0, [[1.0, math.nan], [2.0, 3.0]], True, "d")
    assert spread.numbers.endswith("1 of 2 samples of group 1")
    none = compare_statistic("", lambda g: 1.0, [[math.nan], [2.0]], True, "d")
    assert none.status == "missing" and none.numbers.endswith("1 of 1 samples of group 1")
    assert "left out" not in compare("", [1.0, 2.0], [3.0, 3.0], "lower", ("A", "B")).numbers


def test_settling_cell_says_when_nothing_settled():
    from cmpo.experiments.base import settling_cell

    never = np.array([True, True])
    assert settling_cell(np.array([30.0, 30.0]), never) == "never within 30 s (all 2 censored)"
    cell = settling_cell(np.array([3.0, 30.0]), np.array([False, True]))
    assert cell.endswith("(1 censored)") and cell.startswith("16.5")
    assert "censored" not in settling_cell(np.array([3.0, 4.0]), np.array([False, False]))


def test_learning_curves_on_a_common_grid():
    curves = [([100, 200, 300], [0.0, 1.0, 2.0]), ([150, 250, 350, 450], [1.0, 1.0, 1.0, 1.0])]
    grid = stats.common_grid([c[0] for c in curves])
    assert grid[0] == 150 and grid[-1] == 300 and len(grid) == 4
    ys = stats.interpolate_curves(curves, grid)
    assert ys[0].tolist() == pytest.approx([0.5, 1.0, 1.5, 2.0])
    mean, low, high = stats.curve_band(ys)
    assert mean.tolist() == pytest.approx([0.75, 1.0, 1.25, 1.5])
    assert np.all(low <= mean) and np.all(mean <= high)
    assert stats.area_under_curve([0, 10, 20], [4.0, 4.0, 4.0]) == 4.0
    assert stats.area_under_curve([0, 1, 3], [0.0, 2.0, 2.0]) == pytest.approx((1 + 4) / 3)
    assert stats.steps_to_threshold([300, 100, 200], [3.0, 1.0, 2.0], 2.0) == 200.0
    assert stats.steps_to_threshold([1, 2], [0.0, 0.0], 1.0) == math.inf
    assert stats.instability([0.0, 2.0, 1.0, 3.0]) == pytest.approx(1 / 3)
    assert stats.slope([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert (
        stats.settling_time([1.0, 2.0, 3.0], [[0.5, 0.0], [0.01, 0.0], [0.2, 0.0]], 0.1) == math.inf
    )


def test_verdict_rules():
    assert compare("", [1.0, 1.0], [2.0, 2.0], "lower", ("a", "b")).status == "holds"
    assert compare("", [3.0, 3.0], [2.0, 2.0], "lower", ("a", "b")).status == "fails"
    assert compare("", [1.0, 3.0], [2.1, 2.1], "lower", ("a", "b")).status == "weak"
    assert within("", [1.1, 1.1], [1.0, 1.0], 0.25, ("a", "b")).status == "holds"
    assert within("", [1.0, 1.6], [1.0, 1.0], 0.35, ("a", "b")).status == "weak"
    # One seed per group shows a direction at most (MIN_SAMPLES_TO_HOLD), paired or not.
    assert compare("", [1.0], [2.0], "lower", ("a", "b")).status == "weak"
    assert within("", [1.0], [1.0], 0.05, ("a", "b")).status == "weak"
    assert within("", [1.0], [1.0], 0.05, ("a", "b"), paired=True).status == "weak"
    c = lambda s: Condition("", s, "")  # noqa: E731
    assert verdict([c("holds")]) == "reproduced"
    assert verdict([c("weak"), c("fails")]) == "partly"
    assert verdict([c("fails")]) == "not reproduced"
    assert verdict([c("missing"), c("holds")]) == "not measured"


def test_c6_reads_the_first_and_the_last_third_of_a_run():
    from cmpo.experiments.training import _thirds

    early, late = _thirds(np.arange(7.0))  # ceil(7 / 3) = 3 points each
    assert early.tolist() == [0, 1, 2] and late.tolist() == [4, 5, 6]
    early, late = _thirds(np.array([5.0]))
    assert early.tolist() == late.tolist() == [5.0]


# ============================================================================ figures, reports
def _write_fixture(out: Path, seeds: int) -> Layout:
    """Synthetic CSV/JSON files for every run and evaluation of `all`, CMPO made the best."""
    layout = Layout(out, TINY_BUDGET)
    plan = get_experiment("all").declare(seeds, TINY_BUDGET)
    speed = {"cmpo": 3.0, "sac": 1.0, "mbpo": 1.5, "ampo": 1.2}
    steps = np.arange(100, 1100, 100)
    for spec in plan.runs:
        folder = layout.run_folder(spec)
        folder.mkdir(parents=True)
        rng = np.random.default_rng(spec.seed + 17 * len(spec.name))
        k = speed[spec.algo] * (0.6 if spec.overrides and spec.init_from is None else 1.0)
        ret = 900 * (1 - np.exp(-k * steps / 1000)) + rng.normal(0, 5, steps.size)
        rmse = 0.5 * np.exp(-k * steps / 1000) + 0.002
        lines = ["env_steps,rmse_1,rmse_2,input_cost_1,input_cost_2,return,diverged"]
        lines += [
            f"{s},{r:.6g},{r * 0.8:.6g},{800 - 20 * k:.6g},{90:.6g},{v:.6g},0"
            for s, r, v in zip(steps, rmse, ret, strict=True)
        ]
        (folder / "eval.csv").write_text("\n".join(lines) + "\n")
        if spec.algo == "cmpo":
            xi = np.clip(0.05 + 0.0004 * steps + rng.normal(0, 0.01, steps.size), 0.05, 0.5)
            ro = 0.5 * np.exp(-steps / 800) + 0.1
            eta = 0.02 + 0.00004 * steps
            rows = ["env_steps,eta,xi,intrinsic,intrinsic_fixed"]
            rows += [
                f"{s},{e:.6g},{x:.6g},{e * r:.6g},{0.1 * r:.6g}"
                for s, e, x, r in zip(steps, eta, xi, ro, strict=True)
            ]
            (folder / "curiosity.csv").write_text("\n".join(rows) + "\n")
        summary = {"env_steps": int(steps[-1]), "wall_time_s": 60.0, "machine": "fixture"}
        if spec.seed == 0:  # seed 0's runs record their code; the others predate the record
            summary["code"] = {"cmpo": "0.1.0", "commit": "f" * 40, "modified": False}
        (folder / "agent.pt").write_bytes(b"fixture")
        (folder / "summary.json").write_text(json.dumps(summary))
    t = np.arange(1, 601) * 0.01
    for ev in plan.evals:
        folder = layout.eval_folder(ev)
        folder.mkdir(parents=True)
        if ev.controller == "agent":
            assert ev.run is not None
            base = {"cmpo": 0.002, "sac": 0.05, "mbpo": 0.03, "ampo": 0.04}[ev.run.algo]
            if ev.env == "large-change":
                base *= 1.3 if ev.run.init_from is not None else 3.0
            cost = 700.0 + 100 * ev.disturbance_prob
        elif ev.controller == "pid":
            base, cost = 0.004, 1100.0
        else:
            base, cost = 0.0005 + 0.02 * ev.model_error, 1500.0
        base *= 1 + 0.05 * (ev.seed % 10)
        decay = 2.0 if ev.env == "large-change" and ev.run and not ev.run.init_from else 0.5
        e = (0.5 * np.exp(-t / decay) + base)[:, None] * np.array([1.0, 0.8])
        tau = 20 * np.sin(t)[:, None] * np.array([1.0, 0.5])
        header = "t,q_1,q_2,q_d_1,q_d_2,e_1,e_2,tau_1,tau_2,tau_cmd_1,tau_cmd_2,d_1,d_2"
        rows = [header] + [
            ",".join(
                f"{v:.6g}"
                for v in (
                    ti,
                    np.sin(ti) - a,
                    np.cos(ti) - b,
                    np.sin(ti),
                    np.cos(ti),
                    a,
                    b,
                    u,
                    w,
                    u,
                    w,
                    0.0,
                    0.0,
                )
            )
            for ti, (a, b), (u, w) in zip(t, e, tau, strict=True)
        ]
        (folder / "trajectory.csv").write_text("\n".join(rows) + "\n")
        metrics = {
            "rmse": [base, 0.8 * base],
            "max_abs_error": [2 * base, 1.6 * base],
            "input_cost": [cost * 0.9, cost * 0.1],
            "input_fluctuation": [cost / 200, cost / 2000],
            "saturation_fraction": 0.01,
            "return": 950.0 - 1000 * base,
        }
        (folder / "metrics.json").write_text(json.dumps(metrics))
    return layout


def test_bar_figures_survive_empty_and_unloggable_panels(tmp_path):
    from cmpo.experiments.figures import BarPanel, bars_figure

    panels = [
        BarPanel("no groups", "x", {}, "box"),
        BarPanel("nothing finished", "y", {"a": [math.nan], "b": []}, logy=True),
        BarPanel("one group", "z", {"SMC": [0.1, 0.2]}, logy=True),
    ]
    assert bars_figure(panels, tmp_path / "edge.png", "edge cases").is_file()


def test_figures_and_reports_from_a_fixture_of_csvs(tmp_path):
    out = tmp_path / "results"
    _write_fixture(out, seeds=2)
    lines: list[str] = []
    result = run_experiment("all", out, seeds=2, overrides=TINY, echo=lines.append)
    assert {o.status for o in result.outcomes.values()} == {"skipped"}  # nothing to train
    pngs = sorted(p.relative_to(out).as_posix() for p in out.glob("*/*.png"))
    expected = [
        "ablation/fig11_ablation_curves.png",
        "advanced/fig9_tracking.png",
        "disturbance/fig10_summary.png",
        "finetune/fig6_large_change_tracking.png",
        "finetune/fig7b_finetune_curves.png",
        "generalization/fig4_basic_tracking.png",
        "generalization/fig5_small-change_tracking.png",
        "sensitivity/fig12_sensitivity_curves.png",
        "training/fig7a_learning_curves.png",
        "training/fig7cd_curiosity.png",
        "training/fig8_tracking.png",
    ]
    for name in expected:
        assert name in pngs
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    verdicts = {c.claim: c.verdict for claims in result.claims.values() for c in claims}
    assert sorted(verdicts, key=lambda c: int(c[1:])) == [f"C{i}" for i in range(1, 12)]
    assert verdicts["C1"] == "reproduced"  # CMPO 2 mrad vs PID 4 mrad by construction
    # The fixture's CMPO learns 3x faster than SAC (2x MBPO, 2.5x AMPO) and ends highest.
    assert verdicts["C4"] == "reproduced"
    assert verdicts["C7"] == "reproduced"
    assert verdicts["C5"] == "reproduced"
    # Every condition of C2, C3, C6, C8 and C9 is decided by the fixture's construction:
    statuses = {
        c.claim: [cond.status for cond in c.conditions]
        for claims in result.claims.values()
        for c in claims
    }
    # C2: no env but large-change changes an rmse; agents' input cost 700 < the PID's 1 100.
    assert statuses["C2"] == ["holds", "holds", "holds"]
    # C3: on large-change the basic agent decays 4x slower and ends 3x higher, the fine-tuned
    # one 1.3x, above the 1.25x bound.
    assert statuses["C3"] == ["holds", "holds", "fails"]
    # C6: η = 0.02 + 4e-5·step against the fixed 0.1: 0.024-0.036 early (below), >= 0.048
    # late (at least 10 % of it).
    assert statuses["C6"] == ["holds", "holds"]
    # C8: SMC 0.0005 + 0.02ε against CMPO's 0.002; its input 1 500 against 700 (both measures).
    assert statuses["C8"] == ["holds"] * 5
    # C9: the agent's rmse does not depend on p_d; its input cost is 700 + 100·p_d.
    assert statuses["C9"] == ["holds", "holds"]
    assert "not measured" not in verdicts.values()
    top = (out / "REPORT.md").read_text()
    for claim in verdicts:
        assert f"| {claim} |" in top
    assert "](training/fig7a_learning_curves.png)" in top
    assert "fixture" in top and "Verdict rule" in top
    short = (out / "VERDICTS.md").read_text()
    assert "| C1 | on basic, trained CMPO's converged tracking error beats the tuned PID |" in short
    assert "**reproduced** (1 holds)" in short and "](generalization/report.md)" in short
    assert verdict_table(out, "results/").count("](results/") == len(verdicts)
    claims = json.loads((out / "training" / "claims.json").read_text())
    assert claims["budget"]["seeds"] == 2 and claims["budget"]["runs_done"] == 8
    assert claims["budget"]["code"] == "ffffffffffff (4 runs), unrecorded (4 runs)"
    assert "trained with (summary.json): ffffffffffff (4 runs)" in top
    # re-running re-plots from the files alone, with the same verdicts
    again = run_experiment("all", out, seeds=2, overrides=TINY, echo=lines.append)
    assert {c.claim: c.verdict for cs in again.claims.values() for c in cs} == verdicts


def test_missing_runs_give_not_measured_not_a_verdict(tmp_path):
    out = tmp_path / "results"
    layout = _write_fixture(out, seeds=1)
    for spec in get_experiment("training").declare(1, TINY_BUDGET).runs:
        if spec.algo == "ampo":
            (layout.run_folder(spec) / "summary.json").unlink()
    result = run_experiment("training", out, seeds=1, overrides=TINY, dry_run=True)
    assert sum(s == "partial" for s in result.states.values()) == 0  # no config.json: missing
    from cmpo.experiments.base import Context
    from cmpo.experiments.training import EXPERIMENT

    ctx = Context(layout, 1, out / "training")
    claims = {c.claim: c for c in EXPERIMENT.analyse(ctx)}
    assert claims["C4"].verdict == "not measured"
    assert any(c.status == "missing" for c in claims["C4"].conditions)


def test_outcome_ok():
    assert Outcome("k", "resumed").ok and not Outcome("k", "blocked").ok


def _write_curve(folder: Path, steps, returns, diverged=None) -> None:
    diverged = np.zeros(len(steps)) if diverged is None else diverged
    lines = ["env_steps,rmse_1,rmse_2,return,diverged"]
    lines += [
        f"{s},0.1,0.1,{r:.6g},{d:g}" for s, r, d in zip(steps, returns, diverged, strict=True)
    ]
    (folder / "eval.csv").write_text("\n".join(lines) + "\n")


def test_ablation_tests_the_one_effect_the_paper_reports_per_module(tmp_path):
    from cmpo.experiments.ablation import ablation_runs
    from cmpo.experiments.base import Context

    out = tmp_path / "results"
    layout = _write_fixture(out, seeds=5)
    steps = np.arange(20, 220, 20)  # TINY's 200 steps: the second half is steps >= 100
    rise = 900 * (1 - np.exp(-steps / 60))
    wobble = np.where((steps >= 100) & (np.arange(steps.size) % 2 == 1), -400.0, 0.0)
    shapes = {
        "CMPO": rise,
        "no-expansion": rise + wobble,  # as fast, unstable where it should converge
        "no-posneg": 900 * (1 - np.exp(-steps / 180)),  # slower
        "no-scheduler": rise,  # no effect
    }
    for name, specs in ablation_runs(TINY_BUDGET, 5).items():
        for spec in specs:
            noise = np.random.default_rng(spec.seed).normal(0, 5, steps.size)
            _write_curve(layout.run_folder(spec), steps, shapes[name] + noise)
    ctx = Context(layout, 5, out / "ablation")
    (ctx.folder).mkdir(parents=True, exist_ok=True)
    (claim,) = get_experiment("ablation").analyse(ctx)
    status = {c.text: c.status for c in claim.conditions}
    assert status == {
        "removing expansion makes learning less stable": "holds",
        "removing posneg slows learning": "holds",
        "removing scheduler slows learning": "fails",
    }
    assert claim.verdict == "partly"


def test_c4_reads_the_area_for_speed_and_the_last_evaluation_for_the_asymptote(tmp_path):
    # CMPO rises fastest but ends below SAC, whose curve starts lowest: CMPO learns faster than
    # every baseline (area) and its asymptote is not at least SAC's (last evaluation).
    from cmpo.experiments.base import Context
    from cmpo.experiments.training import training_runs

    out = tmp_path / "results"
    layout = _write_fixture(out, seeds=5)
    steps = np.arange(20, 220, 20)
    shapes = {
        "cmpo": 800 * (1 - np.exp(-steps / 10)),
        "sac": 900 * (1 - np.exp(-steps / 60)),
        "mbpo": 700 * (1 - np.exp(-steps / 60)),
        "ampo": 700 * (1 - np.exp(-steps / 60)),
    }
    for algo, specs in training_runs(TINY_BUDGET, 5).items():
        for spec in specs:
            noise = np.random.default_rng(spec.seed).normal(0, 2, steps.size)
            _write_curve(layout.run_folder(spec), steps, shapes[algo] + noise)
    ctx = Context(layout, 5, out / "training")
    ctx.folder.mkdir(parents=True, exist_ok=True)
    c4 = next(c for c in get_experiment("training").analyse(ctx) if c.claim == "C4")
    assert [cond.status for cond in c4.conditions] == ["holds", "holds", "holds", "fails"]
    assert c4.verdict == "partly"


def _finished_cmpo_run(tmp_path: Path) -> tuple[Layout, RunSpec, Path]:
    """A layout with CMPO seed 0's run folder marked finished (its CSVs are the test's)."""
    layout = Layout(tmp_path, TINY_BUDGET)
    spec = TINY_BUDGET.run("cmpo", "basic", 0)
    folder = layout.run_folder(spec)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(to_dict(spec.config(TINY_BUDGET))))
    (folder / "summary.json").write_text(json.dumps({"env_steps": 300}))
    return layout, spec, folder


def test_a_diverged_evaluation_scores_the_worst_return(tmp_path):
    from cmpo.experiments.base import Context

    layout, spec, folder = _finished_cmpo_run(tmp_path)
    _write_curve(folder, [100, 200, 300], [500.0, -40.0, 600.0], [0, 1, 0])
    x, y = Context(layout, 1, tmp_path).curve(spec)
    # TINY's evaluation: 5.5 s = 550 steps at the reward's lower bound of -1
    assert x.tolist() == [100, 200, 300] and y.tolist() == [500.0, -550.0, 600.0]


def test_a_finished_runs_missing_column_is_an_error_not_an_unfinished_run(tmp_path):
    from cmpo.experiments.base import Context

    layout, spec, folder = _finished_cmpo_run(tmp_path)
    (folder / "eval.csv").write_text("env_steps,rmse_1,rmse_2,return\n100,0.1,0.1,5.0\n")
    ctx = Context(layout, 1, tmp_path)
    with pytest.raises(ValueError, match=r"eval.csv has no column 'diverged'"):
        ctx.curve(spec)  # its diverged evaluations could not be scored
    with pytest.raises(ValueError, match=r"eval.csv of a finished run has no column 'rmse_x'"):
        ctx.curve(spec, "rmse_x")
    (folder / "summary.json").unlink()  # unfinished: it may not have logged the column yet
    assert ctx.curve(spec, "rmse_x", finished=False) is None


def _finished_agent_eval(layout, spec, folder):
    """An agent evaluation of the run ``spec`` (in ``folder``) as ``cmpo evaluate`` leaves it."""
    evaluation = EvalSpec("agent", "basic", 1000, run=spec)
    eval_folder = layout.eval_folder(evaluation)
    eval_folder.mkdir(parents=True)
    (eval_folder / "metrics.json").write_text(json.dumps({"rmse": [0.001, 0.002], "return": 9.0}))
    (eval_folder / "trajectory.csv").write_text("t\n0\n")
    (folder / "agent.pt").write_bytes(b"the agent")
    return evaluation, eval_folder


def test_reports_leave_out_an_evaluation_of_an_unfinished_or_retrained_run(tmp_path):
    # What the runner counts as done is what the reports read (runner.evaluation_done): an
    # agent's evaluation stops counting when its run is deleted to be trained again, or when
    # its agent.pt is another than the one evaluated.
    from cmpo.experiments.base import Context
    from cmpo.experiments.runner import SOURCE_FILE, agent_digest

    layout, spec, folder = _finished_cmpo_run(tmp_path)
    ctx = Context(layout, 1, tmp_path)
    evaluation, eval_folder = _finished_agent_eval(layout, spec, folder)
    (eval_folder / SOURCE_FILE).write_text(json.dumps({"agent_sha256": agent_digest(folder)}))
    assert ctx.eval_value(evaluation, "return") == 9.0
    missing = re.escape(f"{eval_folder / 'metrics.json'}: no metric 'input_cost'")
    for read in (lambda: ctx.eval_value(evaluation, "input_cost"),
                 lambda: ctx.eval_values([evaluation], "input_cost", joint=0)):  # fmt: skip
        with pytest.raises(ValueError, match=missing):  # a misspelt or absent metric: named
            read()
    (folder / "agent.pt").write_bytes(b"another agent, trained since")
    assert math.isnan(ctx.eval_value(evaluation, "return"))
    assert ctx.eval_values([evaluation], "rmse").size == 0
    (eval_folder / SOURCE_FILE).unlink()  # an evaluation from before source.json: the run decides
    assert ctx.eval_value(evaluation, "return") == 9.0
    (folder / "summary.json").unlink()
    assert math.isnan(ctx.eval_value(evaluation, "return"))
    plan = Plan(runs=(spec,), evals=(evaluation,))
    assert ctx.budget_info(plan, [], 0.0)["evals_done"] == 0


def test_a_non_finite_evaluation_stops_the_report_instead_of_dropping_a_seed(tmp_path):
    from cmpo.experiments.base import Context

    layout, spec, folder = _finished_cmpo_run(tmp_path)
    ctx = Context(layout, 1, tmp_path)
    _write_curve(folder, [100, 200, 300], [500.0, math.nan, 600.0])
    line_3 = r"eval.csv: column 'return' is not finite on line\(s\) \[3\]"
    with pytest.raises(ValueError, match=line_3):
        ctx.curve(spec)
    # The other files log NaN for "not measured yet": those rows are left out, as before.
    (folder / "curiosity.csv").write_text("env_steps,xi\n100,nan\n200,0.5\n")
    x, y = ctx.curve(spec, "xi", "curiosity.csv")
    assert x.tolist() == [200] and y.tolist() == [0.5]

    evaluation, eval_folder = _finished_agent_eval(layout, spec, folder)
    assert ctx.eval_values([evaluation], "rmse").tolist() == [0.0015]
    for bad in ({"rmse": [0.001, math.inf]}, {"rmse": [0.001, 0.002], "return": math.nan}):
        (eval_folder / "metrics.json").write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=r"metrics.json: metric '(rmse|return)' is not finite"):
            ctx.eval_values([evaluation], "rmse")
        with pytest.raises(ValueError, match="is not finite"):
            ctx.eval_value(evaluation, "return")


def test_sensitivity_compares_spreads_in_return_units_with_a_near_zero_default(tmp_path):
    from cmpo.experiments.base import Context
    from cmpo.experiments.sensitivity import default_rate, sensitivity_runs

    out = tmp_path / "results"
    layout = _write_fixture(out, seeds=3)
    steps = np.arange(20, 220, 20)
    # The default's curve averages about zero (as on the arm); the model's and curiosity's rates
    # move it by hundreds, the agent's by a few; the too-small model rate never rises.
    base = 200 * np.sin(steps / 40)
    for p, by_rate in sensitivity_runs(TINY_BUDGET, 3).items():
        default = default_rate(TINY_BUDGET, p)
        for rate, specs in by_rate.items():
            shift = 0.0 if rate == default else (3.0 if p == "agent_lr" else -300.0)
            if p == "model_lr" and rate < default / 50:
                shift = -900.0
            for spec in specs:
                noise = np.random.default_rng(spec.seed).normal(0, 5, steps.size)
                _write_curve(layout.run_folder(spec), steps, base + shift + noise)
    ctx = Context(layout, 3, out / "sensitivity")
    ctx.folder.mkdir(parents=True, exist_ok=True)
    (claim,) = get_experiment("sensitivity").analyse(ctx)
    assert [c.status for c in claim.conditions] == ["holds", "holds", "holds"]
    assert claim.verdict == "reproduced"


def test_report_only_starts_nothing_and_marks_the_report_interim(tmp_path):
    out = tmp_path / "results"
    layout = _write_fixture(out, seeds=2)
    ampo = [s for s in get_experiment("training").declare(2, TINY_BUDGET).runs if s.algo == "ampo"]
    for spec in ampo:  # AMPO "still training": no summary.json yet
        (layout.run_folder(spec) / "summary.json").unlink()
    result = run_experiment("training", out, seeds=2, overrides=TINY, report_only=True)
    assert result.outcomes == {}  # nothing was trained
    assert all(not (layout.run_folder(s) / "summary.json").exists() for s in ampo)
    report = (out / "training" / "report.md").read_text()
    assert "**interim report**" in report and "runs: 6 of 8 finished" in report
    verdicts = {c.claim: c.verdict for c in result.claims["training"]}
    assert verdicts["C4"] == "not measured"  # its AMPO curves are not finished
    # Under `all`, only the reports whose own runs are missing are marked interim.
    again = run_experiment("all", out, seeds=2, overrides=TINY, report_only=True)
    assert again.outcomes == {}
    assert "**interim report**" in (out / "training" / "report.md").read_text()
    assert "**interim report**" not in (out / "advanced" / "report.md").read_text()
    # A report is not replaced by one with fewer finished runs (a fresh clone's `results/`).
    report = (out / "training" / "report.md").read_text()
    sac = [s for s in get_experiment("training").declare(2, TINY_BUDGET).runs if s.algo == "sac"]
    for spec in sac:
        (layout.run_folder(spec) / "summary.json").unlink()
    said: list[str] = []
    run_experiment("training", out, seeds=2, overrides=TINY, report_only=True, echo=said.append)
    assert (out / "training" / "report.md").read_text() == report
    (kept,) = [m for m in said if m.startswith("training: its report records ")]
    recorded, here = map(int, re.findall(r"\d+", kept))
    assert recorded > here and kept.endswith(" are finished here: kept as it is")


def test_readme_verdict_table_is_the_committed_results():
    """The README's verdict table is ``verdict_table`` of the committed ``results/``, verbatim.

    It is pasted by hand after an experiment finishes; this catches a README that was not
    refreshed (or a report rebuilt without it).
    """
    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    start, end = "<!-- verdicts -->", "<!-- /verdicts -->"
    assert start in readme and end in readme, "README.md lost its verdict-table markers"
    pasted = readme[readme.index(start) + len(start) : readme.index(end)].strip()
    expected = verdict_table(root / "results", "results/").strip()
    assert pasted == expected, (
        "README.md's verdict table differs from results/; paste the output of "
        '`python -c "from pathlib import Path; from cmpo.experiments.report import '
        "verdict_table; print(verdict_table(Path('results'), 'results/'))\"` between the markers"
    )


@pytest.mark.parametrize(("kind", "logy"), [("bar", True), ("box", False)])
def test_a_missing_group_is_labelled_inside_its_panel(tmp_path, monkeypatch, kind, logy):
    # The label used to sit at y = 0 in data units: outside a box plot whose values are all
    # far from 0, or on a log axis (a linear bar panel always shows 0, so it is not a case).
    from cmpo.experiments import figures

    kept = {}

    def keep(fig, axes, used, title, path):
        fig.canvas.draw()
        kept["ax"] = axes[0, 0]
        return Path(path)

    monkeypatch.setattr(figures, "_finish", keep)
    groups = {"a": [900.0, 950.0, 990.0], "b": []}
    panel = figures.BarPanel("late return", "return", groups, kind=kind, logy=logy)
    figures.bars_figure([panel], tmp_path / "bars.png", "t")
    ax = kept["ax"]
    (label,) = [t for t in ax.texts if t.get_text() == "missing"]
    box = ax.get_window_extent()
    x, y = label.get_transform().transform(label.get_position())
    assert box.x0 <= x <= box.x1 and box.y0 <= y <= box.y1
    assert abs(x - ax.transData.transform((1, 900.0))[0]) < 1e-6  # at group b's position


def test_an_experiment_on_your_own_arm_evaluates_on_it(tmp_path):
    # Overrides of the plant reach every evaluation too (agents, PID and sliding mode
    # alike); other overrides reach only the training runs.
    from cmpo.cli import main

    budget = Budget("quick", (("task.arm.m2", 2.5), ("task.torque_limit", 80.0),
                              ("total_steps", 200)))  # fmt: skip
    jobs = build_jobs(_stub_plan(), Layout(tmp_path / "out", budget))
    trains = [j for j in jobs if j.kind == "train"]
    evals = [j for j in jobs if j.kind == "evaluate"]
    assert trains and evals
    for job in trains:
        args = " ".join(job.args)
        assert "--task.arm.m2 2.5" in args and "--task.torque-limit 80.0" in args
    for job in evals:
        args = " ".join(job.args)
        assert "--arm.m2 2.5" in args and "--torque-limit 80.0" in args
        assert "total-steps" not in args
    (pid,) = [j for j in evals if "--controller pid" in " ".join(j.args)]
    main(["evaluate", *pid.args, "--out", str(tmp_path / "pid")])
    metrics = json.loads((tmp_path / "pid" / "metrics.json").read_text())
    assert metrics["arm"]["m2"] == 2.5 and metrics["torque_limit"] == 80.0


def test_arm_overrides_that_would_merge_an_experiments_variants_are_refused(tmp_path):
    # The stub plan runs on basic and large-change, whose payloads differ (0 and 0.75).
    budget = Budget("quick", (("task.arm.payload", 0.5),))
    with pytest.raises(ValueError, match=r"payload=0\.5 would give basic and large-change"):
        build_jobs(_stub_plan(), Layout(tmp_path / "out", budget))
    # A run's own overrides may not change the plant: its evaluations would not follow.
    with pytest.raises(ValueError, match="change the plant"):
        RunSpec("sac", "basic", 0, (("task.arm.m1", 3.0),))


def test_result_readers_skip_only_a_half_written_last_row_and_reject_damaged_json(tmp_path):
    path = tmp_path / "eval.csv"
    path.write_text("env_steps,rmse_1\n100,0.5\n200,\n")  # an empty cell is NaN
    table = read_csv(path)
    assert table["env_steps"].tolist() == [100.0, 200.0] and np.isnan(table["rmse_1"][1])
    path.write_text("env_steps,rmse_1\n100,0.5\n200")  # killed mid-line: the row is skipped
    assert read_csv(path)["env_steps"].tolist() == [100.0]
    path.write_text("env_steps,rmse_1\n100,x\n200,0.3\n")
    with pytest.raises(ValueError, match=r"eval\.csv, line 2: not a row of numbers"):
        read_csv(path)
    assert read_json(tmp_path / "absent.json") is None
    (tmp_path / "summary.json").write_text('{"env_steps": 1')
    with pytest.raises(ValueError, match=r"summary\.json: not valid JSON"):
        read_json(tmp_path / "summary.json")
    (tmp_path / "summary.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="a JSON list; expected an object"):
        read_json(tmp_path / "summary.json")
