"""What a run records: the per-episode and per-evaluation values, buffer sizes and checkpoints.

Each test pins a value that a figure, a report or a resume reads and that no end-to-end test
would notice if it were wrong (a mutation review found them unpinned).
"""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
from test_engine import read_csv, train

from cmpo.agents.sac import SAC, SACConfig
from cmpo.engine.config import RunConfig, TaskSettings, TrainSettings, preset_config
from cmpo.engine.episodes import EpisodeLog
from cmpo.engine.logger import Logger
from cmpo.engine.run import Run


def test_a_diverged_evaluation_is_recorded_and_never_kept_as_best(tmp_path, monkeypatch):
    import cmpo.engine.run as run_module

    real_rollout = run_module.rollout

    def diverging(*args, **kwargs):
        return dataclasses.replace(real_rollout(*args, **kwargs), diverged=True)

    monkeypatch.setattr(run_module, "rollout", diverging)
    train(tmp_path / "run", "--total-steps", "300", "--train.eval-every", "100")
    rows = read_csv(tmp_path / "run" / "eval.csv")
    assert len(rows) == 3 and all(float(r["diverged"]) == 1.0 for r in rows)
    assert not (tmp_path / "run" / "best").exists()  # a diverged policy is never the best


def test_a_terminated_episode_is_logged_diverged_with_its_mean_losses(tmp_path):
    run = Run.start(tmp_path / "run", preset_config("quick"))
    env = run.make_env()
    agent = run.make_agent(env)
    log = EpisodeLog()
    assert all(np.isnan(v) for v in log.loss_means().values())  # before the first update
    log.step(0.5)
    log.step(0.25)
    log.add_losses({"losses/critic": 1.0, "losses/actor": -2.0})
    log.add_losses({"losses/critic": 3.0, "losses/actor": -4.0})
    assert log.loss_means() == {"loss_critic": 2.0, "loss_actor": -3.0}
    log.finish(run, agent, terminated=True)
    log.step(1.0)
    log.finish(run, agent, terminated=False)
    run.logger.close()
    first, second = read_csv(tmp_path / "run" / "metrics.csv")
    assert float(first["diverged"]) == 1.0 and float(second["diverged"]) == 0.0
    assert float(first["return"]) == 0.75 and int(first["length"]) == 2
    assert float(first["loss_critic"]) == 2.0 and float(first["loss_actor"]) == -3.0
    assert int(second["episode"]) == 2 and second["loss_critic"] in ("", "nan")


@pytest.mark.parametrize(("buffer_size", "capacity"), [(300, 300), (10**6, 1000)])
def test_the_real_buffer_holds_the_smaller_of_its_size_and_the_run(tmp_path, buffer_size, capacity):
    config = RunConfig(total_steps=1000, train=TrainSettings(buffer_size=buffer_size))
    run = Run.start(tmp_path / "run", config)
    assert run.real_buffer(run.make_env()).capacity == capacity


class _ThreeSteps(gym.Env):
    """Reward 1 per step, terminated at the third; records the seeds of its resets."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.seeds: list[int | None] = []
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.seeds.append(seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), 1.0, self.t == 3, False, {}


def test_a_gymnasium_evaluation_seeds_each_episode_and_ends_at_termination(tmp_path):
    config = RunConfig(
        env="Pendulum-v1",
        task=TaskSettings(eval_episodes=2, eval_seed=7),
        train=TrainSettings(keep_best=False),
    )
    run = Run.start(tmp_path / "run", config)
    env = _ThreeSteps()
    agent = SAC(env.observation_space, env.action_space, SACConfig(hidden_sizes=(8,)), seed=0)
    metrics = run.evaluate(agent, env)
    assert env.seeds == [7, 8]
    assert metrics == {"return": 3.0, "return_std": 0.0}


def test_only_the_newest_checkpoints_are_kept(tmp_path):
    run = tmp_path / "run"
    # TINY's 2 s episodes are 200 steps: checkpoints at 200, 400, 600 and 800 env steps
    train(run, "--total-steps", "800", "--train.keep-checkpoints", "2")
    kept = sorted(p.name for p in (run / "checkpoint").glob("ckpt-*"))
    assert kept == ["ckpt-000000600", "ckpt-000000800"]
    assert json.loads((run / "checkpoint" / "latest.json").read_text())["name"] == kept[-1]


def test_a_row_cut_by_a_kill_is_not_counted_and_the_next_row_is_whole(tmp_path):
    log = Logger(tmp_path, tensorboard=False)
    for step in (10, 20, 30):
        log.record("train/return", step / 10)
        log.dump(step)
    with open(tmp_path / "metrics.csv", "a") as f:
        f.write("40,4.")  # a kill in the middle of the fourth row
    again = Logger(tmp_path, tensorboard=False)
    assert again.rows() == {"train": 3}
    again.truncate({"train": 3})
    again.record("train/return", 5.0)
    again.dump(50)
    assert (tmp_path / "metrics.csv").read_text() == (
        "env_steps,return\n10,1.0\n20,2.0\n30,3.0\n50,5.0\n"
    )


def test_a_resume_refused_at_the_mid_episode_env_state_leaves_best_as_it_was(tmp_path, capsys):
    from cmpo.cli import main

    run = tmp_path / "run"
    train(run, "--total-steps", "350", "--train.eval-every", "100",
          "--train.checkpoint-every-steps", "70", "--train.keep-checkpoints", "10")  # fmt: skip
    (run / "summary.json").unlink()
    (run / "agent.pt").unlink()
    ckpt = run / "checkpoint" / "ckpt-000000280"  # inside the second 200-step episode
    (run / "checkpoint" / "latest.json").write_text(json.dumps({"name": ckpt.name}))
    state = json.loads((ckpt / "state.json").read_text())
    kept = json.loads((run / "best" / "best.json").read_text())["env_steps"]
    assert state["best_eval"]["env_steps"] != kept  # a resume that went on would rewrite best/
    state["mid_episode"]["env"]["loop"] = state["mid_episode"]["env"]["loop"][:-1]  # damaged
    (ckpt / "state.json").write_text(json.dumps(state))
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    with pytest.raises(SystemExit):
        main(["train", "--resume", str(run)])
    assert "loop values" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


def test_the_warmup_draws_uniform_actions_for_exactly_learning_starts_steps(tmp_path):
    from cmpo.engine.episodes import collect

    config = RunConfig(train=TrainSettings(learning_starts=5), sac=SACConfig(hidden_sizes=(8,)))
    run = Run.start(tmp_path / "run", config)
    env = run.make_env()
    agent, buffer = run.make_agent(env), run.real_buffer(env)
    draws = np.random.default_rng(config.seed)  # the run's generator, replayed
    obs, log = run.reset_env(env), EpisodeLog()
    for step in range(7):
        before = run.rng.bit_generator.state
        obs, _, _ = collect(run, env, agent, buffer, obs, log)
        stored = buffer.data()["action"][step]
        if step < 5:  # uniform in the box, from the run's generator
            expected = draws.uniform(env.action_space.low, env.action_space.high)
            np.testing.assert_array_equal(stored, expected.astype(np.float32))
        else:  # the actor's: the run's generator is not drawn from
            assert run.rng.bit_generator.state == before
    run.logger.close()
