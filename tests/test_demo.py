"""The demo's shipped agent and policy export."""

import json
import sys
import types

import numpy as np
import pytest
import torch
from test_engine import train

from cmpo.demo import main as demo
from cmpo.demo import shipped_agent_path
from cmpo.engine.run import RunError, export_policy, load_agent


def test_exported_policy_acts_like_the_run_and_fine_tunes(tmp_path):
    run = tmp_path / "run"
    train(run, "--total-steps", "300")
    dest = export_policy(run, tmp_path / "export", note="a test export")
    state = torch.load(dest / "agent.pt", weights_only=True)
    assert not {"actor_optimizer", "critic_optimizer", "alpha_optimizer"} & set(state)
    assert (dest / "agent.pt").stat().st_size < (run / "agent.pt").stat().st_size
    assert "a test export" in (dest / "SOURCE.md").read_text()
    _, original = load_agent(run)
    _, exported = load_agent(dest)
    obs = np.random.default_rng(0).uniform(-1, 1, (16, 8)).astype(np.float32)
    for o in obs:
        assert np.array_equal(
            original.act(o, deterministic=True), exported.act(o, deterministic=True)
        )
    train(tmp_path / "tuned", "--total-steps", "150", "--init-from", str(dest))
    assert (tmp_path / "tuned" / "summary.json").is_file()
    # Exported again from a run without eval.csv, the earlier export's copy goes.
    assert (dest / "eval.csv").is_file()
    (run / "eval.csv").unlink()
    export_policy(run, dest)
    assert not (dest / "eval.csv").exists() and (dest / "summary.json").is_file()


def test_export_refuses_an_unfinished_run(tmp_path):
    with pytest.raises(RunError, match="does not exist"):
        export_policy(tmp_path / "nothing", tmp_path / "export")
    run = tmp_path / "run"
    train(run, "--total-steps", "300")
    (run / "summary.json").unlink()
    with pytest.raises(RunError, match="has not finished"):
        export_policy(run, tmp_path / "export")


@pytest.mark.parametrize(
    ("name", "preset"), [("cmpo-basic", "quick"), ("cmpo-pid-start", "pid-start")]
)
def test_shipped_agents_are_finished_cmpo_runs_on_basic(name, preset):
    folder = shipped_agent_path(name)
    config, agent = load_agent(folder)
    summary = json.loads((folder / "summary.json").read_text())
    assert config.algo == "cmpo" and config.env == "basic" and summary["env_steps"] == 20_000
    assert config.preset == preset and config.seed == 0
    assert "cmpo train" in (folder / "SOURCE.md").read_text()
    action = agent.act(np.zeros(agent.obs_shape, dtype=np.float32), deterministic=True)
    assert action.shape == (6,) and np.all(np.abs(action) <= 1)
    with pytest.raises(ValueError, match="'nope': expected one of cmpo-basic, cmpo-pid-start"):
        shipped_agent_path("nope")


def test_demo_evaluates_the_shipped_agent_and_the_classical_controllers(tmp_path, capsys):
    demo(["--out", str(tmp_path), "--train-steps", "0"])
    out = capsys.readouterr().out
    names = ("CMPO (shipped)", "CMPO, pid-start (shipped)", "PID (tuned)", "SMC ε=0", "SMC ε=0.2")
    for name in names:
        assert f"| {name} |" in out
    assert (tmp_path / "tracking.png").stat().st_size > 0
    metrics = {
        folder: json.loads((tmp_path / folder / "metrics.json").read_text())
        for folder in ("cmpo-shipped", "cmpo-pid-start", "pid-tuned")
    }
    for folder in ("cmpo-shipped", "cmpo-pid-start"):
        assert metrics[folder]["controller"] == "agent" and metrics[folder]["env"] == "basic"
    # what the README says of the two: the paper's recipe far above the PID, pid-start below
    pid_rmse = np.mean(metrics["pid-tuned"]["rmse"])
    assert np.mean(metrics["cmpo-shipped"]["rmse"]) > 10 * pid_rmse
    assert np.all(np.array(metrics["cmpo-pid-start"]["rmse"]) < metrics["pid-tuned"]["rmse"])
    for folder, controller in (("pid-tuned", "pid"), ("smc-eps0", "smc"), ("smc-eps0.2", "smc")):
        written = json.loads((tmp_path / folder / "metrics.json").read_text())
        assert written["controller"] == controller
    with pytest.raises(SystemExit):  # --as says which agent --ship replaces: alone, an error
        demo(["--as", "cmpo-pid-start"])
    assert "give --ship RUN_DIR" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        demo(["--out", str(tmp_path), "--train-steps", "-3"])
    # The demo's own check, not `cmpo train --total-steps -3` failing further down.
    assert exit_info.value.code == 2
    assert "--train-steps -3: expected an integer >= 0" in capsys.readouterr().err


def test_the_readmes_python_snippets_run(tmp_path, monkeypatch):
    """Every ```python block of README.md runs as written (docs that drift fail here)."""
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    blocks = [block.split("```", 1)[0] for block in readme.split("```python\n")[1:]]
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    for block in blocks:
        # Each block as a script's module of its own, importable as a script's __main__ is
        # (a learner class it defines is named `readme:Class`).
        module = types.ModuleType("readme")
        monkeypatch.setitem(sys.modules, "readme", module)
        exec(compile(block, "README.md", "exec"), module.__dict__)
