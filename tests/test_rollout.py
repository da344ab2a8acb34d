"""Rollouts over a learned model: termination, NaN safety, schedule, branched rollouts."""

import numpy as np
import pytest
import torch

from cmpo.models.rollout import ModelEnv, branched_rollout, rollout_length
from cmpo.models.termination import arm_termination, no_termination


class FakeModel:
    """Predicts Δs = 0.1·a (broadcast), r = 1; sample 0 turns NaN, sample 1 speeds up."""

    def __init__(self) -> None:
        self.calls = []

    def predict(self, x, mode, member=None, generator=None):
        self.calls.append(mode)
        obs, action = x[:, :8], x[:, 8:]
        delta = 0.1 * action[:, :1].expand(-1, 8).clone()
        delta[:, 4] += 30.0 * (obs[:, 0] > 0.5)  # an arm above 0.5 rad spins up
        mean = torch.cat([delta, torch.ones(len(x), 1)], dim=1)
        mean[obs[:, 1] > 0.5] = float("nan")  # the model breaks down there
        return mean, torch.full_like(mean, 1e-4)


def test_model_env_never_emits_nan_and_flags_termination():
    obs = torch.zeros(4, 8)
    obs[1, 1] = 1.0  # NaN prediction
    obs[2, 0] = 1.0  # |q̇| 30 → after two steps 60 > 50
    env = ModelEnv(FakeModel(), arm_termination, generator=torch.Generator().manual_seed(0))
    action = torch.ones(4, 6)
    step = env.step(obs, action)
    assert torch.isfinite(step.next_obs).all() and torch.isfinite(step.reward).all()
    assert step.terminated.tolist() == [False, True, False, False]
    assert torch.equal(step.next_obs[1], obs[1])  # the last finite state is reported
    step2 = env.step(step.next_obs, action)
    assert step2.terminated[2] and not step2.terminated[0]


class ConstantGaussian:
    """Predicts mean 0 and variance 4 for every output: Δs ~ N(0, 4), r ~ N(0, 4)."""

    def predict(self, x, mode, member=None, generator=None):
        mean = torch.zeros(len(x), 9)
        return mean, torch.full_like(mean, 4.0)


def test_model_env_samples_with_the_predicted_standard_deviation():
    obs, action = torch.zeros(20_000, 8), torch.zeros(20_000, 6)
    noisy = ModelEnv(ConstantGaussian(), no_termination, generator=torch.Generator().manual_seed(0))
    step = noisy.step(obs, action)
    # σ = sqrt(var) = 2 (a var·ε or no noise would give 4 or 0); mean 0
    assert abs(float((step.next_obs - obs).std()) - 2.0) < 0.05
    assert abs(float(step.reward.std()) - 2.0) < 0.05 and abs(float(step.reward.mean())) < 0.05
    quiet = ModelEnv(ConstantGaussian(), no_termination, noise=False).step(obs, action)
    assert torch.equal(quiet.next_obs, obs) and torch.equal(quiet.reward, torch.zeros(20_000))


def test_branched_rollout_stops_terminated_samples_and_uses_the_policy():
    start = np.zeros((5, 8), np.float32)
    start[0, 1] = 1.0
    model = FakeModel()
    env = ModelEnv(model, arm_termination, noise=False)
    batch = branched_rollout(env, lambda o: np.full((len(o), 6), 0.5, np.float32), start, 3)
    # 5 samples at step 1, one of them terminated; 4 continue for steps 2 and 3.
    assert len(batch) == 5 + 4 + 4
    assert np.isfinite(batch.next_obs).all() and batch.terminated.sum() == 1
    assert batch.nonfinite == 1  # sample 0's NaN prediction is counted, not hidden
    np.testing.assert_allclose(batch.next_obs[5:9, 2], 0.1)  # Δs = 0.1·a, twice
    assert set(model.calls) == {"ts1"}
    assert len(branched_rollout(env, lambda o: o[:, :6], start[:0], 3)) == 0


def test_rollout_length_schedule_and_termination_functions():
    assert [rollout_length(s, (0, 100, 1, 15)) for s in (0, 50, 100, 10**6)] == [1, 8, 15, 15]
    assert rollout_length(10, (20, 20, 1, 4)) == 1 and rollout_length(30, (20, 20, 1, 4)) == 4
    # between integers: rounded to the nearest (MBPO's reference truncates: 2 here)
    assert rollout_length(3500, (1000, 5000, 1, 4)) == 3  # 1 + 0.625·3 = 2.875
    assert rollout_length(2000, (1000, 5000, 1, 4)) == 2  # 1.75
    x = torch.tensor([[0.0] * 8, [float("inf")] + [0.0] * 7])
    assert no_termination(x).tolist() == [False, True]


def test_arm_termination_flags_a_real_divergence_at_the_clipped_limit():
    # The env clips observed velocities to the limit: a real divergence shows |q̇| = 50 exactly.
    at_limit = torch.tensor([[0.0] * 4 + [50.0, 0.0] + [0.0] * 2, [0.0] * 4 + [49.9, 0.0, 0, 0]])
    assert arm_termination(at_limit).tolist() == [True, False]


def test_world_model_stores_a_predicted_divergence_like_a_real_one(tmp_path):
    from dataclasses import replace

    from cmpo.engine.config import RunConfig, preset_config
    from cmpo.engine.run import Run
    from cmpo.models.world import WorldModel
    from cmpo.replay import ReplayBuffer

    world_nonfinite: list[int] = []

    def stored_rewards(folder, config: RunConfig) -> tuple[np.ndarray, np.ndarray]:
        run = Run.start(folder, config)
        env = run.make_env()
        world = WorldModel(run, env)
        world.env = ModelEnv(FakeModel(), arm_termination, generator=torch.Generator())
        real = ReplayBuffer(10, (8,), (6,))
        obs = np.zeros((4, 8), dtype=np.float32)
        obs[1, 1] = 1.0  # FakeModel's prediction turns NaN there: a terminal model step
        real.add(obs, np.zeros((4, 6)), np.zeros(4), obs, np.zeros(4), np.zeros(4))
        world.rollout(run, real, lambda o: np.zeros((len(o), 6), dtype=np.float32))
        world_nonfinite.append(world.rollout_nonfinite)
        data = world.buffer.data()
        return data["reward"][data["terminated"].astype(bool)], data["reward"][
            ~data["terminated"].astype(bool)
        ]

    quick = preset_config("quick")
    config = replace(quick, mbpo=replace(quick.mbpo, rollout_batch_size=8))
    term, alive = stored_rewards(tmp_path / "a", config)
    # Every terminal row here is a NaN prediction (at obs[1]): counted, for model.csv
    assert world_nonfinite == [len(term)]
    # Absorbing (the default): r_min/(1−γ) = −100, as `learning_reward` stores a real divergence.
    assert len(term) > 0 and np.allclose(term, -100.0) and np.allclose(alive, 1.0, atol=0.1)
    # Terminal: the reward the arm gives at a real divergence, its lower bound r_min = −1
    # (was 0 for a non-finite prediction, which the model gives no reward for).
    config = replace(config, train=replace(config.train, divergence="terminal"))
    term, alive = stored_rewards(tmp_path / "t", config)
    assert len(term) > 0 and np.allclose(term, -1.0) and np.allclose(alive, 1.0, atol=0.1)


def test_model_data_builds_eq14_inputs_and_delta_targets_by_hand():
    from cmpo.models.world import model_data
    from cmpo.replay import ReplayBuffer

    real = ReplayBuffer(4, (2,), (1,))
    obs = np.array([[1.0, 2.0], [-1.0, 0.5]])
    next_obs = np.array([[1.5, 1.0], [-1.0, 0.75]])
    real.add(
        obs, np.array([[0.25], [-0.5]]), np.array([3.0, -2.0]), next_obs, np.zeros(2), np.zeros(2)
    )
    inputs, targets = model_data(real)
    assert inputs.tolist() == [[1.0, 2.0, 0.25], [-1.0, 0.5, -0.5]]  # (s, a)
    assert targets.tolist() == [[0.5, -1.0, 3.0], [0.0, 0.25, -2.0]]  # (s' − s, r)


def test_world_model_retrain_learns_a_known_delta_and_reward(tmp_path):
    """Δs = 0.1·a₀ on every state dimension and r = s₀: the retrained elites predict both."""
    from dataclasses import replace

    from cmpo.engine.config import preset_config
    from cmpo.engine.run import Run
    from cmpo.models.world import WorldModel
    from cmpo.replay import ReplayBuffer

    quick = preset_config("quick")
    config = replace(quick, model_trainer=replace(quick.model_trainer, max_epochs=60))
    run = Run.start(tmp_path / "run", config)
    world = WorldModel(run, run.make_env())
    rng = np.random.default_rng(0)
    n = 1024
    obs = rng.normal(size=(n, 8)).astype(np.float32)
    action = rng.uniform(-1, 1, size=(n, 6)).astype(np.float32)
    next_obs = obs + 0.1 * action[:, :1]
    real = ReplayBuffer(n, (8,), (6,))
    real.add(obs, action, obs[:, 0], next_obs, np.zeros(n), np.zeros(n))
    world.retrain(real)
    x = torch.as_tensor(np.concatenate([obs[:64], action[:64]], axis=1))
    mean, _ = world.model.predict(x, "mean")
    assert torch.allclose(mean[:, :8], 0.1 * x[:, 8:9].expand(-1, 8), atol=0.02)
    assert torch.allclose(mean[:, 8], x[:, 0], atol=0.1)


def test_world_model_retrains_from_learning_starts_and_keeps_its_rounds(tmp_path):
    from dataclasses import replace

    from cmpo.engine.config import MBPOSettings, preset_config
    from cmpo.engine.run import Run
    from cmpo.models.world import WorldModel

    settings = MBPOSettings(rollout_batch_size=10, rollout_schedule=(0, 0, 1, 3), retain_rollouts=4)
    assert settings.model_buffer_size == 10 * 3 * 4  # 4 rounds of the longest rollouts
    quick = preset_config("quick")
    config = replace(
        quick,
        algo="mbpo",
        train=replace(quick.train, learning_starts=1000),
        mbpo=replace(settings, model_train_freq=250),
    )
    run = Run.start(tmp_path / "run", config)
    world = WorldModel(run, run.make_env())
    assert world.buffer.capacity == 120
    due = []
    for step in (250, 500, 750, 1000, 1100, 1250, 1500):
        run.env_steps = step
        due.append(world.due(run))
    assert due == [False, False, False, True, False, True, True]  # not before learning starts


def test_the_model_buffer_holds_exactly_its_last_rounds_while_k_grows(tmp_path):
    # SPEC §6: the model buffer keeps the last retain-epochs of rollouts. Sized for the
    # longest rollouts, a plain ring would hold more, older rounds while k is still short.
    from dataclasses import replace

    from cmpo.engine.checkpoint import load_tensors, save_tensors
    from cmpo.engine.config import MBPOSettings, preset_config
    from cmpo.engine.run import Run, RunError
    from cmpo.models.world import WorldModel
    from cmpo.replay import ReplayBuffer

    settings = MBPOSettings(rollout_batch_size=10, rollout_schedule=(0, 4, 1, 5), retain_rollouts=2)
    quick = preset_config("quick")
    run = Run.start(tmp_path / "run", replace(quick, algo="mbpo", mbpo=settings))
    world = WorldModel(run, run.make_env())
    rng = np.random.default_rng(0)
    real = ReplayBuffer(100, (8,), (6,))
    obs = rng.normal(scale=0.1, size=(100, 8)).astype(np.float32)
    real.add(obs, np.zeros((100, 6)), np.zeros(100), obs, np.zeros(100), np.zeros(100))

    def policy(o: np.ndarray) -> np.ndarray:
        return rng.uniform(-1, 1, size=(len(o), 6)).astype(np.float32)

    counts, before = [], None
    for step in range(5):  # k = 1, 2, 3, 4, 5
        run.env_steps = step
        k, count, _ = world.rollout(run, real, policy)
        assert k == step + 1 and count > 0
        counts.append(count)
        assert world.rounds == counts[-2:] and len(world.buffer) == sum(counts[-2:])
        held = world.buffer.data()["obs"]
        if before is not None:  # the previous round is kept as it was, now first
            np.testing.assert_array_equal(held[: counts[-2]], before[-counts[-2] :])
        before = held
        serials = world.buffer.serials(np.arange(len(world.buffer)))
        total = world.buffer.total_added
        np.testing.assert_array_equal(serials, np.arange(total - len(world.buffer), total))
    assert len(world.buffer) < world.buffer.capacity == 10 * 5 * 2
    tensors = world.tensors()
    assert tensors["model_rounds"].tolist() == counts[-2:]
    # A checkpoint written without the rounds (an older version) is refused, not guessed.
    env = run.make_env()
    env.reset(seed=0)
    run.save(tensors, world.buffers(real), env)
    ckpt = sorted((tmp_path / "run" / "checkpoint").glob("ckpt-*"))[-1]
    saved = load_tensors(ckpt / "state.pt")
    rounds = saved.pop("model_rounds")
    save_tensors(saved, ckpt / "state.pt")
    with pytest.raises(RunError, match="has no model_rounds: it was written by a version"):
        WorldModel(Run.resume(tmp_path / "run"), env)
    # Round counts that do not add up to the buffer's rows, or more rounds than it keeps.
    for damaged in ([1, 2], [*rounds.tolist(), 0]):
        save_tensors({**saved, "model_rounds": torch.tensor(damaged)}, ckpt / "state.pt")
        with pytest.raises(RunError, match=r"model_rounds=\[.*\], which do not add up .* damaged"):
            WorldModel(Run.resume(tmp_path / "run"), env)
    save_tensors({**saved, "model_rounds": rounds}, ckpt / "state.pt")
    assert WorldModel(Run.resume(tmp_path / "run"), env).rounds == counts[-2:]
