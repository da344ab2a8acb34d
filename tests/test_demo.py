"""The demo's shipped agent and policy export."""

import json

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


def test_export_refuses_an_unfinished_run(tmp_path):
    with pytest.raises(RunError, match="does not exist"):
        export_policy(tmp_path / "nothing", tmp_path / "export")
    run = tmp_path / "run"
    train(run, "--total-steps", "300")
    (run / "summary.json").unlink()
    with pytest.raises(RunError, match="has not finished"):
        export_policy(run, tmp_path / "export")


def test_shipped_agent_is_a_finished_cmpo_run_on_basic():
    folder = shipped_agent_path()
    config, agent = load_agent(folder)
    summary = json.loads((folder / "summary.json").read_text())
    assert config.algo == "cmpo" and config.env == "basic" and summary["env_steps"] > 0
    assert "cmpo train" in (folder / "SOURCE.md").read_text()
    action = agent.act(np.zeros(8, dtype=np.float32), deterministic=True)
    assert action.shape == (6,) and np.all(np.abs(action) <= 1)


def test_demo_evaluates_the_shipped_agent_and_the_classical_controllers(tmp_path, capsys):
    demo(["--out", str(tmp_path), "--train-steps", "0"])
    out = capsys.readouterr().out
    for name in ("CMPO (shipped)", "PID (tuned)", "SMC ε=0", "SMC ε=0.2"):
        assert f"| {name} |" in out
    assert (tmp_path / "tracking.png").stat().st_size > 0
    metrics = json.loads((tmp_path / "cmpo-shipped" / "metrics.json").read_text())
    assert metrics["controller"] == "agent" and metrics["env"] == "basic"
    for folder, controller in (("pid-tuned", "pid"), ("smc-eps0", "smc"), ("smc-eps0.2", "smc")):
        written = json.loads((tmp_path / folder / "metrics.json").read_text())
        assert written["controller"] == controller
    with pytest.raises(SystemExit) as exit_info:
        demo(["--out", str(tmp_path), "--train-steps", "-3"])
    # The demo's own check, not `cmpo train --total-steps -3` failing further down.
    assert exit_info.value.code == 2
    assert "--train-steps -3: expected an integer >= 0" in capsys.readouterr().err
