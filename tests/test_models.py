"""Tests of cmpo.models: the batched Gaussian ensemble (Eqs. 13-15), its propagation modes, the
float64 normaliser and the trainer (bootstrap, early stopping with per-member restore, elites),
in the style of mbrl-lib's model tests."""

from __future__ import annotations

import dataclasses
import io
import math
from collections.abc import Iterator

import numpy as np
import pytest
import torch
from torch import nn

from cmpo.models import (
    EnsembleConfig,
    EnsembleLinear,
    GaussianEnsemble,
    ModelTrainer,
    Normalizer,
    TrainerConfig,
    gaussian_nll,
    soft_clamp_logvar,
)

SMALL = EnsembleConfig(ensemble_size=5, num_elites=3, hidden_sizes=(32, 32))


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    # Small networks gain nothing from intra-op threads on a loaded 2-core machine.
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _index_model(config: EnsembleConfig, in_dim: int = 3, out_dim: int = 2) -> GaussianEnsemble:
    """A model whose member b predicts mean b and log-variance -b/10 for every input."""
    model = GaussianEnsemble(in_dim, out_dim, config, seed=0)
    with torch.no_grad():
        model.output.weight.zero_()
        for b in range(config.ensemble_size):
            model.output.bias[b, 0, :out_dim] = float(b)
            model.output.bias[b, 0, out_dim:] = -b / 10.0
    return model


# ----------------------------------------------------------------------------------------------
# Eq. 15 and the soft bounds
# ----------------------------------------------------------------------------------------------


def test_gaussian_nll_hand_computed() -> None:
    # Member 0: errors (1, -2), lv (0, ln 2): (1 + 0) and (4/2 + ln 2) -> mean (3 + ln 2)/2.
    # Member 1: exact mean, lv (-1, 1): -1 and 1 -> mean 0. Summed over members.
    mean = torch.tensor([[[1.0, -2.0]], [[0.0, 0.0]]])
    logvar = torch.tensor([[[0.0, math.log(2.0)]], [[-1.0, 1.0]]])
    target = torch.zeros(1, 2)
    expected = (3.0 + math.log(2.0)) / 2.0
    assert gaussian_nll(mean, logvar, target).item() == pytest.approx(expected, rel=1e-6)
    # Averaged over samples: duplicating the batch changes nothing.
    doubled = gaussian_nll(mean.repeat(1, 2, 1), logvar.repeat(1, 2, 1), target.repeat(2, 1))
    assert doubled.item() == pytest.approx(expected, rel=1e-6)


def test_gaussian_nll_is_minimised_by_the_true_variance() -> None:
    # d/dlv [e^2 e^-lv + lv] = 0 at lv = log e^2.
    err = torch.full((1, 1, 1), 0.5)
    lvs = torch.linspace(-4, 2, 601)
    losses = torch.stack([gaussian_nll(err, lv.view(1, 1, 1), torch.zeros(1, 1)) for lv in lvs])
    assert lvs[losses.argmin()].item() == pytest.approx(math.log(0.25), abs=0.011)


def test_soft_clamp_stays_inside_bounds_with_gradient() -> None:
    lv = torch.linspace(-100, 100, 401, requires_grad=True)
    lo, hi = torch.tensor(-10.0), torch.tensor(0.5)
    out = soft_clamp_logvar(lv, lo, hi)
    # The second softplus can lift the top by softplus(lo - hi) = 2.8e-5: the bound is soft.
    assert bool((out >= lo).all()) and bool((out <= hi + 1e-4).all())
    # At lv = 0 the top bound bends it: hi − softplus(hi − 0) (the lower softplus is ~e^-10).
    assert out[200].item() == pytest.approx(0.5 - math.log1p(math.exp(0.5)), abs=1e-4)
    assert out[190].item() == pytest.approx(-5.0, abs=0.01)  # near identity well inside
    out.sum().backward()
    assert lv.grad is not None and bool((lv.grad >= 0).all())


# ----------------------------------------------------------------------------------------------
# The batched network
# ----------------------------------------------------------------------------------------------


def test_ensemble_linear_matches_per_member_matmul() -> None:
    layer = EnsembleLinear(4, 3, ensemble_size=6, generator=torch.Generator().manual_seed(1))
    x = torch.randn(6, 10, 4)
    out = layer(x)
    for b in range(6):
        torch.testing.assert_close(out[b], x[b] @ layer.weight[b] + layer.bias[b])
    sub = torch.tensor([4, 1])
    torch.testing.assert_close(layer(x[sub], sub), out[sub])


def test_batched_ensemble_equals_separate_sequential_mlps() -> None:
    cfg = EnsembleConfig(ensemble_size=4, num_elites=2, hidden_sizes=(16, 12, 8))
    in_dim, out_dim = 5, 3
    model = GaussianEnsemble(in_dim, out_dim, cfg, seed=3)
    with torch.no_grad():  # distinct, non-default bounds so that the clamp is exercised
        model.max_logvar.copy_(torch.rand(4, 1, out_dim))
        model.min_logvar.copy_(-1.0 - torch.rand(4, 1, out_dim))
    layers = [*model.hidden, model.output]
    x = torch.randn(4, 20, in_dim) * 3.0
    mean, logvar = model(x)
    feats = model.trunk(x)
    assert mean.shape == (4, 20, out_dim) and feats.shape == (4, 20, 8)
    for b in range(4):
        modules: list[nn.Module] = []
        for i, layer in enumerate(layers):
            lin = nn.Linear(layer.in_dim, layer.out_dim)
            with torch.no_grad():
                lin.weight.copy_(layer.weight[b].T)
                lin.bias.copy_(layer.bias[b, 0])
            modules.append(lin)
            if i < len(layers) - 1:
                modules.append(nn.SiLU())
        seq = nn.Sequential(*modules)
        ref = seq(x[b])
        torch.testing.assert_close(mean[b], ref[:, :out_dim])
        ref_lv = soft_clamp_logvar(ref[:, out_dim:], model.min_logvar[b], model.max_logvar[b])
        torch.testing.assert_close(logvar[b], ref_lv)
        torch.testing.assert_close(feats[b], seq[:-1](x[b]))


def test_shared_input_broadcasts_to_all_members() -> None:
    model = GaussianEnsemble(3, 2, SMALL, seed=0)
    x = torch.randn(7, 3)
    mean_shared, lv_shared = model(x)
    mean_full, lv_full = model(x.expand(5, 7, 3).contiguous())
    torch.testing.assert_close(mean_shared, mean_full)
    torch.testing.assert_close(lv_shared, lv_full)


# ----------------------------------------------------------------------------------------------
# Propagation: TS1, member, mean
# ----------------------------------------------------------------------------------------------


def test_ts1_draws_varied_elites_only_and_redraws_each_call() -> None:
    cfg = EnsembleConfig(ensemble_size=7, num_elites=3, hidden_sizes=(8,))
    model = _index_model(cfg)
    model.elites = [6, 2, 4]
    x = torch.randn(3000, 3)
    gen = torch.Generator().manual_seed(0)
    mean1, var1 = model.predict(x, "ts1", generator=gen)
    members = mean1[:, 0].round().long()
    assert set(members.tolist()) == {6, 2, 4}
    counts = torch.bincount(members, minlength=7)[[6, 2, 4]].float() / 3000
    assert bool((counts - 1 / 3).abs().max() < 0.05)
    # Both outputs come from the same member of each sample.
    torch.testing.assert_close(mean1[:, 1], mean1[:, 0])
    lo, hi = model.min_logvar[members, 0, 0], model.max_logvar[members, 0, 0]
    expected_lv = soft_clamp_logvar(-members.float() / 10.0, lo, hi)
    torch.testing.assert_close(var1[:, 0], expected_lv.exp().detach())
    # A new draw on the next call (the next rollout step), reproducible from the seed.
    mean2, _ = model.predict(x, "ts1", generator=gen)
    assert (mean2[:, 0] != mean1[:, 0]).float().mean() > 0.5
    mean_again, _ = model.predict(x, "ts1", generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(mean_again, mean1)


def test_member_mode_uses_one_member_for_every_sample() -> None:
    model = GaussianEnsemble(3, 2, SMALL, seed=1)
    model.normalizer.fit(np.random.default_rng(0).normal(2.0, 3.0, size=(100, 3)))
    x = torch.randn(2500, 3) * 3.0 + 2.0  # more rows than predict's chunk
    full_mean, full_lv = model(model.preprocess(x))
    for member in (0, 3, 4):
        mean, var = model.predict(x, "member", member=member)
        torch.testing.assert_close(mean, full_mean[member])
        torch.testing.assert_close(var, full_lv[member].exp())
    index_model = _index_model(SMALL)
    mean, _ = index_model.predict(x, "member", member=4)
    assert bool((mean == 4.0).all())


def test_mean_mode_is_the_elite_mixture() -> None:
    model = GaussianEnsemble(3, 2, SMALL, seed=2)
    model.elites = [4, 0, 2]
    x = torch.randn(2100, 3)
    full_mean, full_lv = model(model.preprocess(x))
    elite_mean, elite_var = full_mean[[4, 0, 2]], full_lv[[4, 0, 2]].exp()
    mean, var = model.predict(x, "mean")
    torch.testing.assert_close(mean, elite_mean.mean(0))
    expected_var = elite_var.mean(0) + ((elite_mean - elite_mean.mean(0)) ** 2).mean(0)
    torch.testing.assert_close(var, expected_var)


def test_mean_mode_on_hand_values() -> None:
    # Members predict means b and variances b + 1 for every input (log-variance bounds of
    # ±50, whose soft clamp is the identity here to float32); elites 4, 0, 2: mixture mean
    # (4 + 0 + 2)/3 = 2, variance mean(5, 1, 3) + population variance of (4, 0, 2) = 3 + 8/3.
    config = dataclasses.replace(SMALL, max_logvar=50.0, min_logvar=-50.0)
    model = _index_model(config)
    with torch.no_grad():
        for b in range(config.ensemble_size):
            model.output.bias[b, 0, 2:] = math.log(b + 1.0)
    model.elites = [4, 0, 2]
    mean, var = model.predict(torch.randn(7, 3), "mean")
    torch.testing.assert_close(mean, torch.full((7, 2), 2.0))
    torch.testing.assert_close(var, torch.full((7, 2), 3.0 + 8.0 / 3.0))


def test_predict_rejects_bad_arguments() -> None:
    model = GaussianEnsemble(3, 2, SMALL, seed=0)
    x = torch.zeros(4, 3)
    with pytest.raises(ValueError, match="member"):
        model.predict(x, "member")
    with pytest.raises(ValueError, match="member"):
        model.predict(x, "member", member=5)
    with pytest.raises(ValueError, match="member"):
        model.predict(x, "ts1", member=1)
    with pytest.raises(ValueError, match="mode"):
        model.predict(x, "bogus")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="elites"):
        model.elites = [0, 0, 1]
    with pytest.raises(
        ValueError, match=r"inputs of shape \(4, 7\): this ensemble takes 3 per row"
    ):
        model.predict(torch.zeros(4, 7))


def test_input_transform_is_applied_and_not_registered() -> None:
    phi = nn.Linear(2, 3)
    model = GaussianEnsemble(3, 2, SMALL, seed=0, input_transform=phi)
    assert all(not k.startswith("input_transform") for k in model.state_dict())
    assert sum(p.numel() for p in model.parameters()) == sum(
        p.numel() for p in GaussianEnsemble(3, 2, SMALL, seed=0).parameters()
    )
    x = torch.randn(6, 2)
    mean, _ = model.predict(x, "member", member=1)
    with torch.no_grad():
        ref, _ = model(model.normalizer.normalize(phi(x)))
    torch.testing.assert_close(mean, ref[1])
    # Without the hook the model reads x itself: 2 entries where it takes 3, named.
    model.input_transform = None
    with pytest.raises(ValueError, match=r"inputs of shape \(6, 2\): this ensemble takes 3"):
        model.predict(x, "member", member=1)


# ----------------------------------------------------------------------------------------------
# Normaliser
# ----------------------------------------------------------------------------------------------


def test_normalizer_round_trip_and_constant_dimension() -> None:
    rng = np.random.default_rng(0)
    data = np.column_stack(
        [rng.normal(1e3, 1e-2, 500), np.full(500, 7.25), rng.normal(-3.0, 40.0, 500)]
    )
    norm = Normalizer(3)
    norm.fit(data)
    assert norm.std[1].item() == 1.0  # constant dimension: std 1, not 0
    assert norm.mean.dtype == torch.float64
    z = norm.normalize(torch.from_numpy(data))
    assert z.dtype == torch.float32 and bool(torch.isfinite(z).all())
    np.testing.assert_allclose(z.double().mean(0).numpy(), [0.0, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(z.double().std(0, unbiased=False).numpy(), [1, 0, 1], atol=1e-4)
    # float64 statistics: a 1e-2 spread around 1e3 survives z-scoring.
    back = norm.denormalize(z)
    np.testing.assert_allclose(back.double().numpy(), data, rtol=1e-6, atol=1e-4)
    other = Normalizer(3)
    other.load_state_dict(norm.state_dict())
    torch.testing.assert_close(other.normalize(torch.from_numpy(data)), z)
    with pytest.raises(ValueError, match="non-finite"):
        norm.fit(np.array([[0.0, np.nan, 1.0]]))
    with pytest.raises(ValueError, match="shape"):
        norm.fit(np.zeros((4, 2)))


# ----------------------------------------------------------------------------------------------
# Trainer
# ----------------------------------------------------------------------------------------------


def _toy_data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2.0, 2.0, size=(n, 3))
    y = np.column_stack([np.sin(x[:, 0]) + x[:, 1], x[:, 2] ** 2]) + rng.normal(0, 0.05, (n, 2))
    return x, y


def _identical_members(config: EnsembleConfig, in_dim: int, out_dim: int) -> GaussianEnsemble:
    model = GaussianEnsemble(in_dim, out_dim, config, seed=0)
    with torch.no_grad():
        for p in model.member_parameters():
            p.copy_(p[:1].expand_as(p))
    return model


def _max_member_spread(model: GaussianEnsemble) -> float:
    with torch.no_grad():
        return max(float((p - p[:1]).abs().max()) for p in model.member_parameters())


def test_bootstrap_makes_members_differ_and_without_it_they_stay_identical() -> None:
    x, y = _toy_data(300)
    tcfg = TrainerConfig(batch_size=64, max_epochs=3)
    boot = _identical_members(SMALL, 3, 2)
    ModelTrainer(boot, tcfg, seed=0).train(x, y)
    assert _max_member_spread(boot) > 1e-3
    same = _identical_members(SMALL, 3, 2)
    ModelTrainer(same, dataclasses.replace(tcfg, bootstrap=False), seed=0).train(x, y)
    assert _max_member_spread(same) < 1e-6


def test_logvar_bound_regulariser_pulls_the_learned_bounds_together() -> None:
    # PETS/MBPO's weight on sum(max_logvar) - sum(min_logvar): with it the learned bounds end
    # closer than without it; frozen bounds (learn_logvar_bounds=False) do not move at all.
    x, y = _toy_data(300)
    tcfg = TrainerConfig(batch_size=64, max_epochs=5)

    def width(**changes: object) -> float:
        model = GaussianEnsemble(3, 2, dataclasses.replace(SMALL, **changes), seed=0)
        ModelTrainer(model, tcfg, seed=0).train(x, y)
        return float((model.max_logvar.sum() - model.min_logvar.sum()).detach())

    bounds = GaussianEnsemble(3, 2, SMALL, seed=0).max_logvar.numel()  # per member and output
    start = bounds * (SMALL.max_logvar - SMALL.min_logvar)
    free, pulled = width(logvar_bound_weight=0.0), width(logvar_bound_weight=1.0)
    assert pulled < free - 0.01
    assert width(learn_logvar_bounds=False, logvar_bound_weight=1.0) == pytest.approx(start)


def test_training_reduces_holdout_error_ranks_elites_and_warm_starts() -> None:
    x, y = _toy_data(1000)
    model = GaussianEnsemble(3, 2, SMALL, seed=0)
    trainer = ModelTrainer(model, TrainerConfig(batch_size=64, max_epochs=15), seed=0)
    report = trainer.train(x, y)
    assert report.epochs == 15 and len(report.holdout_mse) == 5
    assert max(report.holdout_mse) < 0.5 * min(report.holdout_mse_history[0])
    assert report.elites == sorted(range(5), key=lambda b: report.holdout_mse[b])[:3]
    assert model.elites == report.elites
    assert report.logvar_min < report.logvar_max and math.isfinite(report.train_nll)
    assert report.wall_time_s > 0
    # Warm start: the second call begins where the first ended, with the same optimiser.
    steps_before = trainer.optimizer.state[model.output.weight]["step"].item()
    second = trainer.train(x, y)
    assert max(second.holdout_mse_history[0]) < 0.5 * min(report.holdout_mse_history[0])
    assert trainer.optimizer.state[model.output.weight]["step"].item() > steps_before


def test_early_stopping_restores_each_members_best_weights() -> None:
    # Pure-noise targets: the hold-out MSE can only get worse once members start memorising
    # the 48 training rows, so the last epoch is far from the best one.
    rng = np.random.default_rng(1)
    x = rng.normal(size=(60, 4))
    y = rng.normal(size=(60, 1))
    cfg = EnsembleConfig(
        ensemble_size=3, num_elites=2, hidden_sizes=(64, 64), lr=1e-2, weight_decay=0.0
    )
    model = GaussianEnsemble(4, 1, cfg, seed=0)
    tcfg = TrainerConfig(batch_size=8, max_epochs=80, patience=80)
    report = ModelTrainer(model, tcfg, seed=0).train(x, y)
    history = np.array(report.holdout_mse_history)
    assert report.epochs == 80 and history.shape == (81, 3)
    best = history[0].copy()
    for row in history[1:]:  # the trainer's rule: a >= 1 % drop replaces the best
        best = np.where(row <= best * 0.99, row, best)
    assert bool((history[-1] > 1.2 * best).all())  # overfitting really happened
    np.testing.assert_allclose(report.holdout_mse, best, rtol=1e-5)


def test_patience_stops_training() -> None:
    x, y = _toy_data(200)
    model = GaussianEnsemble(3, 2, SMALL, seed=0)
    tcfg = TrainerConfig(batch_size=32, patience=2, min_improvement=0.5)
    report = ModelTrainer(model, tcfg, seed=0).train(x, y)
    history = np.array(report.holdout_mse_history)
    assert report.epochs == len(history) - 1 < 30
    # The last `patience` epochs improved no member's best by half.
    best = history[0].copy()
    stale = 0
    for row in history[1:]:
        improved = row <= best * 0.5
        best = np.where(improved, row, best)
        stale = 0 if improved.any() else stale + 1
    assert stale == 2


def test_same_seed_same_result() -> None:
    x, y = _toy_data(300)
    tcfg = TrainerConfig(batch_size=64, max_epochs=3)
    preds = []
    for _ in range(2):
        model = GaussianEnsemble(3, 2, SMALL, seed=4)
        report = ModelTrainer(model, tcfg, seed=9).train(x, y)
        preds.append((report.holdout_mse, model.predict(torch.from_numpy(x), "mean")[0]))
    assert preds[0][0] == preds[1][0]
    torch.testing.assert_close(preds[0][1], preds[1][1], rtol=0, atol=0)


def test_fits_heteroscedastic_sine() -> None:
    # y = sin(x) + sigma(x) eps with sigma growing with |x| (smoothly, so that a 64-unit network
    # can represent it at x = 0): the predicted std must follow it.
    rng = np.random.default_rng(0)
    n = 3000
    x = rng.uniform(-3.0, 3.0, size=(n, 1))

    def sigma(v: np.ndarray) -> np.ndarray:
        return 0.1 + 0.1 * v**2

    y = np.sin(x) + sigma(x) * rng.normal(size=(n, 1))
    cfg = EnsembleConfig(ensemble_size=5, num_elites=3, hidden_sizes=(64, 64), lr=3e-3)
    model = GaussianEnsemble(1, 1, cfg, seed=0)
    ModelTrainer(model, TrainerConfig(batch_size=64, max_epochs=60, patience=10), seed=0).train(
        x, y
    )
    grid = np.linspace(-2.7, 2.7, 55)[:, None]
    mean, var = model.predict(torch.from_numpy(grid), "mean")
    std = var.sqrt().numpy().ravel()
    true_std = sigma(grid).ravel()
    assert np.abs(mean.numpy().ravel() - np.sin(grid).ravel()).max() < 0.25
    assert np.corrcoef(std, true_std)[0, 1] > 0.8
    ratio = std / true_std
    assert ratio.min() > 1 / 1.5 and ratio.max() < 1.5, ratio


# ----------------------------------------------------------------------------------------------
# Checkpoints and configuration
# ----------------------------------------------------------------------------------------------


def test_save_load_round_trip_weights_only() -> None:
    x, y = _toy_data(300)
    model = GaussianEnsemble(3, 2, SMALL, seed=0)
    ModelTrainer(model, TrainerConfig(batch_size=64, max_epochs=2), seed=0).train(x * 10 + 3, y)
    model.elites = [3, 1, 4]
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    loaded = GaussianEnsemble(3, 2, SMALL, seed=123)
    loaded.load_state_dict(state)
    assert loaded.elites == [3, 1, 4]
    torch.testing.assert_close(loaded.normalizer.mean, model.normalizer.mean, rtol=0, atol=0)
    xt = torch.from_numpy(x * 10 + 3)
    for mode, member in (("mean", None), ("member", 2)):
        a = model.predict(xt, mode, member=member)  # type: ignore[arg-type]
        b = loaded.predict(xt, mode, member=member)  # type: ignore[arg-type]
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    a = model.predict(xt, "ts1", generator=torch.Generator().manual_seed(5))
    b = loaded.predict(xt, "ts1", generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("cls", "field", "value"),
    [
        (EnsembleConfig, "ensemble_size", 0),
        (EnsembleConfig, "num_elites", 8),
        (EnsembleConfig, "hidden_sizes", (200, 0)),
        (EnsembleConfig, "hidden_sizes", [200]),
        (EnsembleConfig, "activation", "gelu"),
        (EnsembleConfig, "learn_logvar_bounds", 1),
        (EnsembleConfig, "min_logvar", 1.0),
        (EnsembleConfig, "max_logvar", math.inf),
        (EnsembleConfig, "lr", 0.0),
        (EnsembleConfig, "weight_decay", -1e-5),
        (EnsembleConfig, "logvar_bound_weight", math.nan),
        (TrainerConfig, "holdout_ratio", 1.0),
        (TrainerConfig, "max_holdout", -1),
        (TrainerConfig, "batch_size", 0),
        (TrainerConfig, "max_epochs", 0),
        (TrainerConfig, "patience", 0),
        (TrainerConfig, "min_improvement", 1.5),
        (TrainerConfig, "bootstrap", "yes"),
    ],
)
def test_bad_config_values_raise_naming_the_field(cls: type, field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field}=") as info:
        cls(**{field: value})
    assert "accepted" in str(info.value)


def test_train_rejects_bad_data() -> None:
    model = GaussianEnsemble(3, 2, SMALL, seed=0)
    trainer = ModelTrainer(model, TrainerConfig(max_epochs=1), seed=0)
    with pytest.raises(ValueError, match="targets"):
        trainer.train(np.zeros((10, 3)), np.zeros((10, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        trainer.train(np.full((10, 3), np.inf), np.zeros((10, 2)))


def test_diverging_training_raises_naming_epoch_loss_and_learning_rate() -> None:
    # lr=1e8 sends the weights to NaN at once; without the check the best-weights restore
    # hid it (pre-training weights, train_nll=nan) and MBPO ran on.
    from cmpo.models.trainer import ModelTrainingError

    x, y = _toy_data(300)
    model = GaussianEnsemble(3, 2, dataclasses.replace(SMALL, lr=1e8), seed=0)
    trainer = ModelTrainer(model, TrainerConfig(batch_size=64, max_epochs=5), seed=0)
    with pytest.raises(ModelTrainingError, match=r"epoch 1 .*nan.*--model\.lr, now 1e\+08"):
        trainer.train(x, y)
    assert issubclass(ModelTrainingError, FloatingPointError)
    assert issubclass(ModelTrainingError, ValueError)  # the CLI prints it as `cmpo: error:`


@pytest.mark.parametrize(("ratio", "cap", "n_hold"), [(0.2, 10, 10), (0.2, 5000, 200)])
def test_the_normaliser_is_fitted_on_the_training_rows_of_a_capped_holdout(ratio, cap, n_hold):
    x, y = _toy_data(1000)
    x[:, 1] += np.arange(1000) / 100  # a trend: every row changes the mean
    tcfg = TrainerConfig(batch_size=64, max_epochs=1, holdout_ratio=ratio, max_holdout=cap)
    model = GaussianEnsemble(3, 2, SMALL, seed=0)
    trainer = ModelTrainer(model, tcfg, seed=4)
    split = torch.Generator().manual_seed(4)  # the trainer's split, drawn the same way
    perm = torch.randperm(1000, generator=split).numpy()
    trainer.train(x, y)
    train_rows = x[perm[n_hold:]]
    np.testing.assert_allclose(model.normalizer.mean.numpy(), train_rows.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(model.normalizer.std.numpy(), train_rows.std(axis=0), rtol=1e-12)
