"""AMPO (issue 6): the WGAN-GP pieces, the model adapter, and the training loop's contract
(smoke, determinism, SIGKILL-and-resume) with tiny networks."""

from __future__ import annotations

import copy
import io
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from conftest import kill_after_first_checkpoint

from cmpo.cli import main
from cmpo.models.adaptation import (
    AdaptationConfig,
    ModelAdapter,
    WassersteinCritic,
    critic_loss,
    elite_mse,
    feature_loss,
    gradient_penalty,
    wasserstein_estimate,
)
from cmpo.models.ensemble import EnsembleConfig, GaussianEnsemble

try:  # the engine tests' tiny settings, when tests/ is importable (it is under pytest)
    from test_engine import TINY, TINY_MBPO, read_csv
except ImportError:  # pragma: no cover
    from tests.test_engine import TINY, TINY_MBPO, read_csv


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


# ----------------------------------------------------------------------------------------------
# Pure functions
# ----------------------------------------------------------------------------------------------


def test_gradient_penalty_of_linear_critics_is_known() -> None:
    # f_b(h) = h . w_b has grad f_b = w_b everywhere: ||w_0|| = 5, ||w_1|| = 1.
    w = torch.tensor([[3.0, 4.0], [0.6, 0.8]], requires_grad=True)

    def critic(h: torch.Tensor) -> torch.Tensor:
        return (h * w[:, None, :]).sum(-1)

    real, fake = torch.randn(2, 7, 2), torch.randn(2, 7, 2)
    penalty = gradient_penalty(critic, real, fake, torch.rand(2, 7, 1))
    # Per sample over the feature axis: (5 - 1)^2 and (1 - 1)^2; a norm over all 7 samples
    # at once would give (5 sqrt 7 - 1)^2 instead.
    assert penalty.tolist() == pytest.approx([16.0, 0.0], abs=1e-5)
    # The graph is kept, so the penalty trains the critic:
    # d/dw (||w|| - 1)^2 = 2 (||w|| - 1) w / ||w||.
    penalty.sum().backward()
    assert w.grad is not None
    assert w.grad[0].tolist() == pytest.approx([4.8, 6.4], abs=1e-4)
    assert w.grad[1].tolist() == pytest.approx([0.0, 0.0], abs=1e-4)


def test_gradient_penalty_is_taken_between_real_and_model_features() -> None:
    # f(h) = ||h||^2 / 2 has grad f = h, so the penalty reads the interpolated point itself.
    # Sample 0: 0.25·(12, 0) + 0.75·(0, 16/3) = (3, 4), norm 5, (5 - 1)^2 = 16; the weights
    # swapped ((9, 4/3)) or eps on both ((3, 4/3)) give other norms. Sample 1: 0.5·(0.6, 0.8)
    # = (0.3, 0.4), norm 0.5, 0.25. Mean over samples: 8.125.
    real = torch.tensor([[[12.0, 0.0], [0.0, 0.0]]])
    fake = torch.tensor([[[0.0, 16.0 / 3.0], [0.6, 0.8]]])
    eps = torch.tensor([[[0.25], [0.5]]])
    penalty = gradient_penalty(lambda h: 0.5 * h.square().sum(-1), real, fake, eps)
    assert penalty.tolist() == pytest.approx([8.125], abs=1e-5)


def test_losses_hand_computed() -> None:
    estimate = wasserstein_estimate(
        torch.tensor([[1.0, 3.0], [0.0, 0.0]]), torch.tensor([[0.0, 1.0, 2.0], [1.0, 1.0, 1.0]])
    )
    assert estimate.tolist() == pytest.approx([1.0, -1.0])
    assert float(critic_loss(estimate, torch.tensor([0.5, 0.0]), 10.0)) == pytest.approx(5.0)
    assert float(feature_loss(estimate)) == pytest.approx(0.0)
    # A non-zero sum pins sign and sum-versus-mean: (2 + 0.5) summed, never averaged or negated.
    assert float(feature_loss(torch.tensor([2.0, 0.5]))) == pytest.approx(2.5)
    # -(2 + 0.5) + 10 (0.1 + 0.3) = 1.5 (a mean over members would give 0.75).
    penalty = torch.tensor([0.1, 0.3])
    assert float(critic_loss(torch.tensor([2.0, 0.5]), penalty, 10.0)) == pytest.approx(1.5)


def test_elite_mse_hand_computed() -> None:
    # Member b predicts the constant mean b; the targets are 0, so member b's MSE is b^2.
    model = GaussianEnsemble(3, 2, EnsembleConfig(3, 2, hidden_sizes=(4,)), seed=0)
    with torch.no_grad():
        model.output.weight.zero_()
        for b in range(3):
            model.output.bias[b, 0, :2] = float(b)
    model.elites = [2, 0]
    assert elite_mse(model, torch.randn(5, 3), torch.zeros(5, 2)) == pytest.approx(2.0)


def _fitted_distance(h_real: torch.Tensor, h_model: torch.Tensor, steps: int = 300) -> torch.Tensor:
    """W1 estimate of a fresh critic fitted on one half of the rows, measured on the other."""
    members, n, width = h_real.shape
    critic = WassersteinCritic(width, (32,), members, torch.Generator().manual_seed(0))
    optimizer = torch.optim.Adam(critic.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    fit, test = slice(0, n // 2), slice(n // 2, n)
    for _ in range(steps):
        eps = torch.rand(members, n // 2, 1, generator=gen)
        estimate = wasserstein_estimate(critic(h_real[:, fit]), critic(h_model[:, fit]))
        penalty = gradient_penalty(critic, h_real[:, fit], h_model[:, fit], eps)
        loss = critic_loss(estimate, penalty, 10.0)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.no_grad():
        return wasserstein_estimate(critic(h_real[:, test]), critic(h_model[:, test]))


def test_distance_estimate_separates_shifted_and_is_near_zero_for_identical() -> None:
    gen = torch.Generator().manual_seed(1)
    real = torch.randn(2, 1024, 4, generator=gen)
    model = torch.randn(2, 1024, 4, generator=gen)
    model[0, :, 0] += 3.0  # member 0: a translation by 3, so W1 = 3; member 1: identical laws
    shifted, same = _fitted_distance(real, model).tolist()
    assert shifted > 2.0
    assert abs(same) < 0.2


# ----------------------------------------------------------------------------------------------
# The adapter
# ----------------------------------------------------------------------------------------------


def _toy() -> tuple[GaussianEnsemble, torch.Tensor, torch.Tensor]:
    """A tiny ensemble, real inputs N(0, I) and model inputs shifted by 1.5 along one axis."""
    gen = torch.Generator().manual_seed(0)
    real = torch.randn(512, 3, generator=gen)
    shifted = torch.randn(512, 3, generator=gen) + torch.tensor([1.5, 0.0, 0.0])
    model = GaussianEnsemble(3, 2, EnsembleConfig(2, 1, hidden_sizes=(16, 16)), seed=0)
    model.normalizer.fit(real.double().numpy())
    return model, real, shifted


def _features(model: GaussianEnsemble, x: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model.trunk(model.preprocess(x))


def test_adaptation_lowers_the_distance_on_a_toy_shift() -> None:
    model, real, shifted = _toy()
    before = _fitted_distance(_features(model, real), _features(model, shifted))
    # A critic ten times faster than the trunk (the regime where a 5-step critic keeps up).
    config = AdaptationConfig(
        lr=1e-3, feature_lr=1e-4, feature_steps=100, batch_size=64, critic_hidden_sizes=(32,)
    )
    adapter = ModelAdapter(model, config, seed=1)
    gen = torch.Generator().manual_seed(2)
    reports = [adapter.adapt(real, shifted, gen) for _ in range(3)]
    after = _fitted_distance(_features(model, real), _features(model, shifted))
    assert (after < 0.5 * before).all(), (before, after)
    assert reports[-1].distance_after < reports[1].distance_before
    for report in reports:
        assert report.gradient_penalty >= 0 and report.wall_time_s > 0


def test_only_the_trunk_and_the_critics_change() -> None:
    model, real, shifted = _toy()
    adapter = ModelAdapter(model, AdaptationConfig(feature_steps=3, batch_size=16), seed=1)
    model_before = copy.deepcopy(model.state_dict())
    critic_before = copy.deepcopy(adapter.critic.state_dict())
    adapter.adapt(real, shifted, torch.Generator().manual_seed(0))
    after = model.state_dict()
    trunk = {k for k in after if k.startswith("hidden.")}
    assert trunk == {f"hidden.{i}.{p}" for i in range(2) for p in ("weight", "bias")}
    for key, tensor in after.items():
        changed = not torch.equal(tensor, model_before[key])
        assert changed == (key in trunk), key  # head, logvar bounds, normaliser, elites kept
    for key, tensor in adapter.critic.state_dict().items():
        # A constant offset cancels in mean f(real) - mean f(model) and in the penalty, so the
        # output bias has no gradient; every other critic parameter is trained.
        changed = not torch.equal(tensor, critic_before[key])
        assert changed == (key != "output.bias"), key
    assert all(p.grad is None for p in model.parameters())


def test_adapter_state_round_trip_continues_exactly() -> None:
    config = AdaptationConfig(feature_steps=2, batch_size=16)
    model, real, shifted = _toy()
    adapter = ModelAdapter(model, config, seed=1)
    gen = torch.Generator().manual_seed(0)
    adapter.adapt(real, shifted, gen)
    saved_model, saved_adapter = copy.deepcopy(model.state_dict()), adapter.state_dict()
    buf = io.BytesIO()
    torch.save({"model": saved_model, "adapter": saved_adapter}, buf)
    gen_state = gen.get_state()
    expected = adapter.adapt(real, shifted, gen)

    buf.seek(0)
    loaded = torch.load(buf, weights_only=True)  # tensors and plain data only
    other, _, _ = _toy()
    other.load_state_dict(loaded["model"])
    resumed = ModelAdapter(other, config, seed=99)
    resumed.load_state_dict(loaded["adapter"])
    got = resumed.adapt(real, shifted, torch.Generator().set_state(gen_state))
    assert got.distance_after == expected.distance_after
    assert got.critic_loss == expected.critic_loss
    for key, tensor in model.state_dict().items():
        assert torch.equal(tensor, other.state_dict()[key]), key


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("critic_steps", 0, "critic_steps=0"),
        ("feature_lr", -1.0, "feature_lr=-1.0"),
        ("gradient_penalty", float("nan"), "gradient_penalty=nan"),
        ("critic_hidden_sizes", (), "critic_hidden_sizes=()"),
        ("stop_after", -5, "stop_after=-5"),
        ("holdout_size", 0, "holdout_size=0"),
    ],
)
def test_bad_config_values_are_named(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        AdaptationConfig(**{field: value})


def test_adapt_rejects_empty_inputs() -> None:
    model, real, _ = _toy()
    with pytest.raises(ValueError, match="model_inputs"):
        ModelAdapter(model).adapt(real, real[:0], torch.Generator())


# ----------------------------------------------------------------------------------------------
# The training loop: smoke, determinism, SIGKILL mid-episode then resume
# ----------------------------------------------------------------------------------------------

assert TINY_MBPO[:2] == ["--algo", "mbpo"]
TINY_AMPO = [
    *TINY,
    *TINY_MBPO[2:],
    "--algo",
    "ampo",
    "--ampo.critic-hidden-sizes",
    "16",
    "--ampo.feature-steps",
    "3",
    "--ampo.batch-size",
    "32",
    "--ampo.holdout-size",
    "50",
    "--ampo.stop-after",
    "400",
    "--seed",
    "5",
    "--total-steps",
    "600",
    "--train.no-progress",
]
WALL_TIME = ("adapt_time_s", "train_time_s", "rollout_time_s")


def _rows(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in WALL_TIME} for r in read_csv(path)]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ampo") / "full"
    main(["train", *TINY_AMPO, "--out", str(out)])
    return out


def test_smoke_run_logs_the_adapt_namespace(full_run: Path) -> None:
    adapt = read_csv(full_run / "adapt.csv")
    # Retrains every 100 steps from learning_starts=100; adaptation stops after 400 env steps.
    assert [r["env_steps"] for r in adapt] == ["100", "200", "300", "400"]
    assert set(adapt[0]) == {
        "env_steps",
        "distance_before",
        "distance_after",
        "critic_loss",
        "feature_loss",
        "gradient_penalty",
        "holdout_mse_before",
        "holdout_mse_after",
        "real_size",
        "model_size",
        "adapt_time_s",
    }
    assert all(float(v) == float(v) for r in adapt for v in r.values())  # no NaN
    assert [r["env_steps"] for r in read_csv(full_run / "model.csv")][-1] == "600"
    assert [r["env_steps"] for r in read_csv(full_run / "eval.csv")] == ["300", "600"]
    assert (full_run / "summary.json").exists()


def test_same_seed_same_csvs(full_run: Path, tmp_path: Path) -> None:
    main(["train", *TINY_AMPO, "--out", str(tmp_path / "again")])
    for name in ("metrics.csv", "eval.csv", "adapt.csv", "model.csv"):
        assert _rows(tmp_path / "again" / name) == _rows(full_run / name), name


def test_sigkill_mid_episode_then_resume_matches_uninterrupted(
    full_run: Path, tmp_path: Path
) -> None:
    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "cmpo.cli", "train", *TINY_AMPO, "--out", str(killed)]
    # into the second episode: the phases at 300 and 400 are still to come
    kill_after_first_checkpoint(cmd, killed, env)
    main(["train", "--resume", str(killed)])
    for name in ("metrics.csv", "eval.csv", "adapt.csv", "model.csv"):
        assert _rows(killed / name) == _rows(full_run / name), name
    full = torch.load(full_run / "agent.pt", weights_only=True)
    resumed = torch.load(killed / "agent.pt", weights_only=True)
    for key, tensor in full["actor"].items():
        assert torch.equal(tensor, resumed["actor"][key])
