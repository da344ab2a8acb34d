"""``sac.lr_schedule = "linear"``: the agent's learning rates fall to 0 over the run."""

import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch
from test_best_policy import actor_of, unfinish
from test_engine import TINY

from cmpo.agents.sac import SAC, SACConfig
from cmpo.cli import main
from cmpo.engine.checkpoint import latest_checkpoint, load_checkpoint
from cmpo.engine.episodes import remaining_fraction
from cmpo.replay import ReplayBuffer

OBS = gym.spaces.Box(low=-np.inf, high=np.inf, shape=(3,), dtype=np.float32)
ACT = gym.spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)


def lrs(agent):
    return [opt.optimizer.param_groups[0]["lr"] for opt in
            (agent.actor_optimizer, agent.critic_optimizer, agent.alpha_optimizer)]  # fmt: skip


def test_the_fraction_scales_each_configured_rate_and_zero_freezes_the_weights():
    cfg = SACConfig(hidden_sizes=(16,), lr_actor=1e-3, lr_critic=2e-3, lr_alpha=4e-3)
    agent = SAC(OBS, ACT, cfg, seed=0)
    agent.set_lr_fraction(0.25)
    assert lrs(agent) == pytest.approx([2.5e-4, 5e-4, 1e-3])
    buffer = ReplayBuffer(64, OBS.shape, ACT.shape)
    rng = np.random.default_rng(0)
    for _ in range(64):
        buffer.add(rng.normal(size=3), rng.uniform(-1, 1, 2), 0.1, rng.normal(size=3), False, False)
    agent.update(buffer.sample(32, rng))  # the first step creates Adam's state
    agent.set_lr_fraction(0.0)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    agent.update(buffer.sample(32, rng))
    assert all(torch.equal(a, b) for a, b in zip(before, agent.actor.parameters(), strict=True))
    agent.set_lr_fraction(1.0)
    agent.update(buffer.sample(32, rng))
    assert not all(torch.equal(a, b) for a, b in zip(before, agent.actor.parameters(), strict=True))
    with pytest.raises(ValueError, match=r"fraction 1\.5"):
        agent.set_lr_fraction(1.5)
    with pytest.raises(ValueError, match="lr_schedule"):
        SACConfig(lr_schedule="cosine")  # type: ignore[arg-type]


def test_remaining_fraction():
    assert remaining_fraction(0, 400) == 1.0
    assert remaining_fraction(100, 400) == 0.75
    assert remaining_fraction(500, 400) == 0.0


ARGS = [*TINY, "--seed", "2", "--total-steps", "800", "--train.no-progress",
        "--train.keep-checkpoints", "10", "--sac.lr-schedule", "linear"]  # fmt: skip


def test_a_linear_run_checkpoints_its_rates_and_resumes_bit_exactly(tmp_path):
    full = tmp_path / "full"
    main(["train", *ARGS, "--out", str(full)])
    assert load_checkpoint(latest_checkpoint(full / "checkpoint")).state["env_steps"] == 800
    checkpoint = load_checkpoint(full / "checkpoint" / "ckpt-000000600")
    assert checkpoint.state["env_steps"] == 600
    for key in ("actor_optimizer", "critic_optimizer", "alpha_optimizer"):
        lr = checkpoint.tensors["agent"][key]["param_groups"][0]["lr"]
        assert lr == pytest.approx(3e-4 * (1 - 600 / 800)), key
    # a constant run's weights differ: the schedule acts
    constant = tmp_path / "constant"
    main(["train", *ARGS[:-2], "--out", str(constant)])
    a, b = actor_of(full / "agent.pt"), actor_of(constant / "agent.pt")
    assert not all(torch.equal(a[k], b[k]) for k in a)
    # killed after 400 steps and resumed, it ends with the same weights and logs
    copy = shutil.copytree(full, tmp_path / "copy")
    unfinish(copy, 400)
    main(["train", "--resume", str(copy)])
    c = actor_of(copy / "agent.pt")
    assert all(torch.equal(a[k], c[k]) for k in a)
    assert (copy / "metrics.csv").read_text() == (full / "metrics.csv").read_text()
