"""CMPO's curiosity: every equation on hand-computed tensors, the networks, η, ξ, ablations."""

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch

from cmpo.cli import main
from cmpo.curiosity.config import CMPOSettings, CuriosityConfig
from cmpo.curiosity.equations import (
    curiosity_loss,
    eta_loss,
    forward_error,
    intrinsic_reward,
    inverse_loss,
    novelty_distance,
    novelty_ratio,
    positive_negative_intrinsic,
    total_reward,
    update_eta,
)
from cmpo.curiosity.learner import CuriosityLearner
from cmpo.curiosity.networks import CuriosityModule
from cmpo.replay import Batch

SMALL = CuriosityConfig(feature_dim=8, hidden_size=32)


def batch_of(obs, action, next_obs, reward=None):
    n = obs.shape[0]
    zeros = torch.zeros(n)
    return Batch(obs, action, zeros if reward is None else reward, next_obs, zeros, zeros)


def learner(settings=None, config=SMALL, obs_dim=4, act_dim=2, seed=0, cls=CuriosityLearner):
    return cls(
        obs_dim, -np.ones(act_dim), np.ones(act_dim), config, settings or CMPOSettings(), seed
    )


def test_a_learner_subclass_is_recorded_as_itself_and_gets_the_models_reward():
    class Plain(CuriosityLearner):
        def intrinsic(self, error, extrinsic, predicted, is_real):
            return error

    class Named(CuriosityLearner):
        checkpoint_name = "my.variant"

    stock = "cmpo.curiosity.learner.CuriosityLearner"
    assert CuriosityLearner.qualified_name() == stock
    assert Plain.qualified_name().endswith(".Plain")  # not its parent's name
    assert Named.qualified_name() == "my.variant"
    with pytest.raises(ValueError, match=r"trained by my\.variant, not cmpo\.curiosity"):
        learner().load_state_dict(
            Named(4, -np.ones(2), np.ones(2), SMALL, CMPOSettings(), 0).state_dict()
        )
    # Without the sign rule CMPO's own learner needs no r̂ (not computed); a variant may.
    off = CMPOSettings(posneg=False)
    assert learner().needs_predicted_reward and not learner(off).needs_predicted_reward
    assert Plain(4, -np.ones(2), np.ones(2), SMALL, off, 0).needs_predicted_reward


# ----------------------------------------------------------------------- the equations
def test_inverse_loss_eq16_hand_value():
    a = torch.tensor([[1.0, -1.0], [0.5, 0.0]])
    a_hat = torch.tensor([[0.0, -1.0], [0.0, 1.0]])
    # squared errors 1, 0, 0.25, 1 -> mean 0.5625
    assert inverse_loss(a, a_hat).item() == pytest.approx(0.5625)


def test_forward_error_eq17_hand_value_and_detached_target():
    pred = torch.tensor([[0.6, 0.8], [1.0, 0.0]], requires_grad=True)
    target = torch.tensor([[1.0, 0.0], [1.0, 0.0]], requires_grad=True)
    err = forward_error(pred, target)
    # (0.4^2 + 0.8^2) = 0.8 and 0
    assert err.tolist() == pytest.approx([0.8, 0.0])
    err.sum().backward()
    assert target.grad is None  # no gradient reaches the target features
    assert pred.grad is not None and pred.grad.abs().sum() > 0


def test_curiosity_loss_eq18_and_beta_range():
    assert curiosity_loss(torch.tensor(3.0), torch.tensor(1.0), 0.25).item() == pytest.approx(1.5)
    assert curiosity_loss(torch.tensor(3.0), torch.tensor(1.0), 1.0).item() == pytest.approx(3.0)
    with pytest.raises(ValueError, match=r"beta=1\.5"):
        curiosity_loss(torch.tensor(1.0), torch.tensor(1.0), 1.5)


def test_positive_negative_intrinsic_eq20_sign_cases():
    error = torch.tensor([0.5, 0.5, 0.5, 0.5, 0.5])
    reward = torch.tensor([1.0, -1.0, 0.2, -3.0, 0.0])
    predicted = torch.tensor([0.0, 0.0, 0.2, 5.0, 9.0])
    is_real = torch.tensor([True, True, True, False, False])
    r_o = positive_negative_intrinsic(error, reward, predicted, is_real)
    # real: better than predicted -> +, worse -> -, equal -> 0; model samples always +
    assert r_o.tolist() == [0.5, -0.5, 0.0, 0.5, 0.5]


def test_eta_loss_eq24_gradient_is_mean_curiosity_minus_target():
    eta = torch.tensor(0.3, requires_grad=True)
    r_o = torch.tensor(0.7)
    loss = eta_loss(eta, r_o, 0.2)
    assert loss.item() == pytest.approx((0.3 - 1.0) * 0.7 - 0.3 * 0.2)
    loss.backward()
    assert eta.grad.item() == pytest.approx(0.7 - 0.2)


def test_update_eta_steps_along_eq24_and_never_leaves_its_bounds():
    assert update_eta(0.5, 0.3, 0.1, 0.5, 1.0) == pytest.approx(0.4)  # above R-bar: shrink
    assert update_eta(0.5, 0.0, 0.1, 0.5, 1.0) == pytest.approx(0.55)  # below R-bar: grow
    assert update_eta(0.01, 4.0, 0.0, 1.0, 1.0) == 0.0
    assert update_eta(0.99, 0.0, 0.5, 1.0, 1.0) == 1.0
    rng = np.random.default_rng(0)
    for _ in range(200):
        value = update_eta(*rng.uniform(0, 2, 2), rng.uniform(0, 1), rng.uniform(0, 3), 1.5)
        assert 0.0 <= value <= 1.5
    with pytest.raises(ValueError, match="mean_curiosity=nan"):
        update_eta(0.5, float("nan"), 0.1, 0.1, 1.0)
    # The step is eta_loss's own gradient: equal to the closed form mean r^o − R̄, also
    # when called under no_grad (as the learner may be).
    with torch.no_grad():
        for _ in range(50):
            eta, r_o, target, lr = rng.uniform(0, 1, 4)
            assert update_eta(eta, r_o, target, lr, 10.0) == max(eta - lr * (r_o - target), 0.0)


def test_a_non_finite_curiosity_loss_stops_the_update_naming_the_learning_rate():
    lrn = learner()
    batch = Batch(*(torch.zeros(8, *shape) for shape in ((4,), (2,), (), (4,), (), ())))
    batch.next_obs[0, 0] = float("nan")
    with pytest.raises(FloatingPointError, match=r"non-finite loss .*\(--curiosity\.lr, now"):
        lrn.update(batch)


def test_normalize_action_maps_a_non_unit_box_to_the_unit_box():
    lrn = CuriosityLearner(4, np.array([-2.0, 0.0]), np.array([2.0, 4.0]), SMALL, CMPOSettings(), 0)
    a = torch.tensor([[-2.0, 0.0], [1.0, 3.0], [2.0, 4.0]])
    assert lrn.normalize_action(a).tolist() == [[-1.0, -1.0], [0.5, 0.5], [1.0, 1.0]]


def test_total_reward_eq25():
    out = total_reward(torch.tensor([0.25, -1.0]), torch.tensor([0.5, -2.0]), 0.5)
    assert out.tolist() == [0.5, -2.0]
    # η ≠ 1 − η: r^e + 0.25·r^o, where (1 − η)·r^o would give 0.625 and −2.5
    out = total_reward(torch.tensor([0.25, -1.0]), torch.tensor([0.5, -2.0]), 0.25)
    assert out.tolist() == [0.375, -1.5]
    assert intrinsic_reward(torch.tensor([0.5, -2.0]), 0.25).tolist() == [0.125, -0.5]


def test_novelty_ratio_eq26_value_and_clip_bounds():
    # |r_o| of env samples: mean(0.5, 0.25) = 0.375; model mean 0.125 -> d = 0.25
    assert novelty_distance(torch.tensor([-0.5, 0.25]), torch.tensor([0.125])) == 0.25
    assert novelty_distance(torch.tensor([0.5]), torch.tensor([1.5, 0.5])) == -0.5
    value = novelty_ratio(torch.tensor([-0.5, 0.25]), torch.tensor([0.125]), 2.0, 0.0, 1.0)
    assert value == pytest.approx(np.exp(-2.0 * 0.25**2))
    assert novelty_ratio(torch.tensor([3.0]), torch.tensor([0.0])) == 0.05  # clipped at min
    assert novelty_ratio(torch.tensor([0.1]), torch.tensor([0.1])) == 0.5  # clipped at max
    with pytest.raises(ValueError, match=r"xi_min=0\.6"):
        novelty_ratio(torch.tensor([0.1]), torch.tensor([0.1]), 1.0, 0.6, 0.5)
    for bad in (float("nan"), float("inf")):  # not a silent ξ_min or a NaN row count
        with pytest.raises(ValueError, match=f"distance is {bad}"):
            novelty_ratio(torch.tensor([bad]), torch.tensor([0.1]))


# ----------------------------------------------------------------------- the networks
def test_every_submodule_is_registered_and_optimised():
    lrn = learner()
    module = lrn.module
    for sub in (module.phi, module.inverse, module.forward_model):
        names = {id(p) for p in sub.parameters()}
        assert names and names <= {id(p) for p in module.parameters()}
    in_optimizer = {id(p) for g in lrn.optimizer.param_groups for p in g["params"]}
    assert in_optimizer == {id(p) for p in module.parameters()}
    keys = module.state_dict().keys()
    assert any(k.startswith("phi.") for k in keys)
    assert any(k.startswith("inverse.") for k in keys)
    assert any(k.startswith("forward_model.blocks.1.") for k in keys)


def test_features_are_unit_norm_and_curiosity_in_0_4():
    module = CuriosityModule(4, 2, SMALL, seed=1)
    x = torch.randn(64, 4) * 10
    assert torch.allclose(module.phi(x).norm(dim=-1), torch.ones(64), atol=1e-5)
    action = torch.rand(64, 2) * 2 - 1
    # The forward model's prediction is unit-norm too (Li et al.'s residual model), even when
    # its last layer's raw output is far from the sphere.
    with torch.no_grad():
        module.forward_model.out.weight.mul_(100.0)
    predicted = module.forward_model(module.phi(x), action)
    assert torch.allclose(predicted.norm(dim=-1), torch.ones(64), atol=1e-5)
    # So Eq. 17's error of two unit vectors is at most 4, reached at opposite ones.
    lrn = learner()
    with torch.no_grad():
        lrn.module.forward_model.out.weight.mul_(100.0)
    err = lrn.error(x, action, torch.randn(64, 4))
    assert bool((err <= 4 + 1e-5).all()) and err.max() > 1.0


def test_forward_model_feeds_the_action_to_every_block():
    module = CuriosityModule(4, 2, CuriosityConfig(feature_dim=8, hidden_size=16), seed=0)
    fwd = module.forward_model
    assert fwd.inp.in_features == 8 + 2 and fwd.out.in_features == 16 + 2
    assert all(block[0].in_features == 16 + 2 for block in fwd.blocks)
    # What every block (and the input and output layers) receives: its last 2 columns are a_t.
    seen: list[torch.Tensor] = []
    layers = [fwd.inp, *(block[0] for block in fwd.blocks), fwd.out]
    hooks = [m.register_forward_pre_hook(lambda _, args: seen.append(args[0])) for m in layers]
    action = torch.rand(5, 2) * 2 - 1
    fwd(module.phi(torch.randn(5, 4)), action)
    for hook in hooks:
        hook.remove()
    assert len(seen) == len(layers) >= 3
    for inputs in seen:
        assert torch.equal(inputs[:, -2:], action)


def toy_linear_data(n=512, seed=0):
    gen = torch.Generator().manual_seed(seed)
    A = torch.tensor(
        [[1.0, 0.1, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.9, 0.2], [0.0, 0.0, 0.0, 1.0]]
    )
    B = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    s = torch.randn(n, 4, generator=gen)
    a = torch.rand(n, 2, generator=gen) * 2 - 1
    return s, a, s @ A.T + a @ B.T


def test_inverse_model_recovers_actions_on_a_toy_linear_system():
    s, a, s_next = toy_linear_data(256)
    lrn = learner(config=dataclasses.replace(SMALL, beta=0.0, lr=3e-3))
    batch = batch_of(s, a, s_next)
    with torch.no_grad():
        phi = lrn.module.phi
        before = inverse_loss(a, lrn.module.inverse(phi(s), phi(s_next))).item()
    for _ in range(300):
        info = lrn.update(batch)
    # uniform actions on [-1, 1] have variance 1/3: a constant guess scores 0.33
    assert before > 0.2 and info["inverse_loss"] < 0.02
    held_s, held_a, held_next = toy_linear_data(256, seed=1)
    with torch.no_grad():
        held = inverse_loss(held_a, lrn.module.inverse(phi(held_s), phi(held_next))).item()
    assert held < 0.05


def test_forward_error_on_a_repeated_batch_falls_while_training():
    s, a, s_next = toy_linear_data(256)
    lrn = learner()
    batch = batch_of(s, a, s_next)
    first = lrn.error(s, a, s_next).mean().item()
    for _ in range(200):
        lrn.update(batch)
    assert lrn.error(s, a, s_next).mean().item() < 0.3 * first


def test_feature_gradient_flows_only_through_phi_of_s_t():
    # The forward loss with the target computed by phi equals the loss with the target
    # computed by a frozen copy: no gradient reaches phi through phi(s_{t+1}).
    s, a, s_next = toy_linear_data(64)
    module = CuriosityModule(4, 2, SMALL, seed=0)
    frozen = CuriosityModule(4, 2, SMALL, seed=0).phi.requires_grad_(False)
    grads = []
    for target_net in (module.phi, frozen):
        module.zero_grad()
        pred = module.forward_model(module.phi(s), a)
        forward_error(pred, target_net(s_next)).mean().backward()
        grads.append([p.grad.clone() for p in module.phi.parameters()])
    for g_live, g_frozen in zip(*grads, strict=True):
        assert torch.equal(g_live, g_frozen)


def test_the_curiosity_update_detaches_the_feature_target():
    # The gradient CuriosityLearner.update gives phi equals that of Eq. 17's loss with the
    # target phi(s_{t+1}) from a frozen copy, and differs from the undetached loss's.
    s, a, s_next = toy_linear_data(64)
    lrn = learner(config=dataclasses.replace(SMALL, beta=1.0))
    module = lrn.module
    frozen = copy.deepcopy(module.phi).requires_grad_(False)

    def phi_grad(target_net):
        module.zero_grad()
        pred = module.forward_model(module.phi(s), a)
        ((pred - target_net(s_next)) ** 2).sum(-1).mean().backward()
        return [p.grad.clone() for p in module.phi.parameters()]

    detached, undetached = phi_grad(frozen), phi_grad(module.phi)
    seen: list[torch.Tensor] = []
    step = lrn.optimizer.step

    def capture(*args, **kwargs):
        seen.extend(p.grad.clone() for p in module.phi.parameters())
        return step(*args, **kwargs)

    lrn.optimizer.step = capture
    lrn.update(batch_of(s, a, s_next))
    assert len(seen) == len(detached) > 0
    for got, want in zip(seen, detached, strict=True):
        assert torch.allclose(got, want, atol=1e-7)
    assert any(not torch.allclose(g, u, atol=1e-6) for g, u in zip(seen, undetached, strict=True))


def test_snapshot_is_what_the_world_model_reads_until_refreshed():
    lrn = learner()
    s, a, s_next = toy_linear_data(32)
    x = torch.cat([s, a], dim=-1)
    before = lrn.model_input(x, features_only=False)
    assert before.shape == (32, 4 + 8 + 2)
    assert torch.equal(before[:, :4], s) and torch.equal(before[:, -2:], a)
    lrn.update(batch_of(s, a, s_next))
    assert torch.equal(lrn.model_input(x, False), before)  # phi changed, the snapshot did not
    lrn.refresh_snapshot()
    assert not torch.equal(lrn.model_input(x, False), before)
    assert lrn.model_input(x, features_only=True).shape == (32, 8 + 2)


# ----------------------------------------------------------------------- η, ξ and ablations
def test_eta_follows_the_dual_update_per_batch():
    s, a, s_next = toy_linear_data(64)
    settings = CMPOSettings(eta_init=0.5, eta_lr=0.1, eta_target=0.05)
    lrn = learner(settings)
    error = lrn.error(s, a, s_next).mean().item()
    info = lrn.update(batch_of(s, a, s_next))
    assert info["forward_loss"] == pytest.approx(error, rel=1e-5)
    assert lrn.eta == pytest.approx(0.5 - 0.1 * (error - 0.05), rel=1e-5)


def shaped_rewards(lrn, n_real=3):
    s, a, s_next = toy_linear_data(8, seed=3)
    reward = torch.tensor([0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    batch = batch_of(s, a, s_next, reward)
    return lrn.shape_batch(batch, n_real, torch.tensor([0.0, 0.0, 0.5]))


def test_shape_batch_gives_eq25_with_signed_curiosity_on_real_rows():
    lrn = learner(CMPOSettings(eta_init=0.5))
    lrn.eta = 0.3  # as after some Eq. 24 steps: the fixed-ratio column keeps eta_init
    s, a, s_next = toy_linear_data(8, seed=3)
    error = lrn.error(s, a, s_next)
    out, stats = shaped_rewards(lrn)
    # real rows: r - r_hat = 0.1, -0.2, -0.2 (r_hat 0, 0, 0.5); model rows: sign +1
    sign = torch.tensor([1.0, -1.0, -1.0, 1, 1, 1, 1, 1])
    base = torch.tensor([0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert torch.allclose(out.reward, base + 0.3 * sign * error)
    assert stats.negative_share == pytest.approx(2 / 3)
    signed = sign * error
    assert stats.ro_real == pytest.approx(float(signed[:3].mean()), rel=1e-6)
    assert stats.ro_model == pytest.approx(float(error[3:].mean()), rel=1e-6)
    assert stats.intrinsic == pytest.approx(float((0.3 * signed).mean()), rel=1e-6)
    assert stats.intrinsic_fixed == pytest.approx(float((0.5 * signed).mean()), rel=1e-6)


def test_episode_means_of_the_batch_stats_skip_nan_entries():
    from cmpo.algos.cmpo import CuriosityMeans
    from cmpo.curiosity.learner import BatchStats

    lrn = learner(CMPOSettings(eta_init=0.4, xi_init=0.3))
    means = CuriosityMeans()
    nan = math.nan
    means.add(BatchStats(1.0, nan, 0.5, 0.2, 0.4))  # an all-real batch: no model mean
    means.add(BatchStats(3.0, 2.0, 0.0, 0.6, 1.2))
    means.add(BatchStats(nan, 4.0, nan, 1.0, 2.0))  # an all-model batch
    row = means.means(lrn)
    assert row == {
        "curiosity_eta": 0.4,
        "curiosity_xi": 0.3,
        "curiosity_ro_real": pytest.approx(2.0),
        "curiosity_ro_model": pytest.approx(3.0),
        "curiosity_negative_share": pytest.approx(0.25),
        "curiosity_intrinsic": pytest.approx(0.6),
        "curiosity_intrinsic_fixed": pytest.approx(1.2),
    }
    assert math.isnan(CuriosityMeans().means(lrn)["curiosity_ro_real"])


def run_one_update(settings):
    lrn = learner(settings)
    s, a, s_next = toy_linear_data(64)
    info = lrn.update(batch_of(s, a, s_next))
    s2, a2, n2 = toy_linear_data(64, seed=5)
    xi = lrn.update_xi(batch_of(s, a, s_next), batch_of(s2, a2, n2))
    out, stats = shaped_rewards(lrn)
    return lrn, info, xi, out.reward, stats


@pytest.mark.parametrize("switch", ["expansion", "posneg", "scheduler"])
def test_each_ablation_changes_exactly_its_module(switch):
    full = CMPOSettings(eta_init=0.5, eta_lr=0.1, xi_init=0.2)
    f_lrn, f_info, f_xi, f_reward, _ = run_one_update(full)
    a_lrn, a_info, a_xi, a_reward, _ = run_one_update(dataclasses.replace(full, **{switch: False}))
    # the curiosity networks learn the same in every variant
    assert a_info["forward_loss"] == f_info["forward_loss"]
    assert a_info["inverse_loss"] == f_info["inverse_loss"]
    for p, q in zip(f_lrn.module.parameters(), a_lrn.module.parameters(), strict=True):
        assert torch.equal(p, q)
    if switch == "expansion":
        assert a_lrn.eta == 0.5 and f_lrn.eta != 0.5
        assert a_xi == f_xi
    elif switch == "scheduler":
        assert a_xi == 0.2 and f_xi != 0.2
        assert a_lrn.eta == f_lrn.eta
        assert torch.equal(a_reward, f_reward)
    else:  # posneg: only the sign of negative real rows flips; eta and xi untouched
        assert a_lrn.eta == f_lrn.eta and a_xi == f_xi
        s, a, s_next = toy_linear_data(8, seed=3)
        error = f_lrn.error(s, a, s_next)
        diff = a_reward - f_reward
        assert torch.allclose(diff[:3], torch.tensor([0.0, 2.0, 2.0]) * f_lrn.eta * error[:3])
        assert torch.equal(diff[3:], torch.zeros(5))


def test_state_dict_round_trip_restores_everything(tmp_path):
    lrn = learner(CMPOSettings(eta_lr=0.1))
    s, a, s_next = toy_linear_data(64)
    for _ in range(3):
        lrn.update(batch_of(s, a, s_next))
    lrn.refresh_snapshot()
    state = lrn.state_dict()
    path = tmp_path / "curiosity_state.pt"
    torch.save(state, path)
    other = learner(CMPOSettings(eta_lr=0.1), seed=9)
    other.load_state_dict(torch.load(path, weights_only=True))
    assert other.eta == lrn.eta and other.xi == lrn.xi
    x = torch.cat([s, a], dim=-1)
    assert torch.equal(other.model_input(x, False), lrn.model_input(x, False))
    lrn.update(batch_of(s, a, s_next))
    other.update(batch_of(s, a, s_next))  # the optimiser moments came along
    assert torch.equal(lrn.error(s, a, s_next), other.error(s, a, s_next))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"eta_init": -0.1}, "eta_init=-0.1"),
        ({"eta_init": 2.0}, "eta_init=2.0"),
        ({"xi_min": 0.6}, "xi_min=0.6"),
        ({"xi_init": 1.5}, "xi_init=1.5"),
        ({"kappa": float("inf")}, "kappa=inf"),
        ({"model_input": "pixels"}, "model_input='pixels'"),
        ({"real_only_until": -1}, "real_only_until=-1"),
    ],
)
def test_bad_cmpo_settings_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CMPOSettings(**kwargs)


def test_bad_curiosity_config_is_rejected():
    with pytest.raises(ValueError, match="feature_dim=0"):
        CuriosityConfig(feature_dim=0)
    with pytest.raises(ValueError, match="lr=-1"):
        CuriosityConfig(lr=-1)


def test_short_ablation_flags_reach_the_config(tmp_path):
    from test_engine import TINY, TINY_CMPO

    out = tmp_path / "run"
    main(["train", *TINY, *TINY_CMPO, "--total-steps", "250", "--out", str(out),
          "--no-expansion", "--no-posneg", "--no-scheduler"])  # fmt: skip
    import json

    cfg = json.loads((out / "config.json").read_text())["cmpo"]
    assert (cfg["expansion"], cfg["posneg"], cfg["scheduler"]) == (False, False, False)
    import csv

    rows = list(csv.DictReader(open(out / "curiosity.csv")))
    assert rows and all(float(r["xi"]) == cfg["xi_init"] for r in rows)
    assert all(float(r["eta"]) == cfg["eta_init"] for r in rows)
    assert all(float(r["negative_share"]) == 0.0 for r in rows)


def test_logged_novelty_distance_is_the_one_xi_came_from(tmp_path):
    """curiosity.csv's novelty columns give back each row's ξ by Eq. 26 (Fig. 7C's data)."""
    from test_engine import TINY, TINY_CMPO

    out = tmp_path / "run"
    kappa = 300.0
    main(["train", *TINY, *TINY_CMPO, "--total-steps", "500", "--out", str(out),
          "--cmpo.kappa", str(kappa), "--cmpo.xi-min", "0", "--cmpo.xi-max", "1"])  # fmt: skip
    import csv

    rows = list(csv.DictReader(open(out / "curiosity.csv")))
    assert len(rows) >= 2
    for r in rows:
        error_real, error_model = float(r["novelty_error_real"]), float(r["novelty_error_model"])
        distance = float(r["novelty_distance"])
        assert error_real > 0 and error_model > 0
        assert distance == pytest.approx(error_real - error_model, rel=1e-6, abs=1e-9)
        assert float(r["xi"]) == pytest.approx(math.exp(-kappa * distance**2), rel=1e-6)
    assert any(0.0 < float(r["xi"]) < 0.99 for r in rows)  # not trivially at a clip bound


def test_the_loop_gives_eq26_the_real_sample_first(tmp_path, monkeypatch):
    """ξ's distance is squared, so swapped buffers would only swap the logged errors."""
    from test_engine import TINY, TINY_CMPO

    from cmpo.engine.run import Run
    from cmpo.replay import ReplayBuffer

    real_buffers: list[ReplayBuffer] = []
    origin: dict[int, ReplayBuffer] = {}
    checked: list[bool] = []
    real_buffer, sample, update_xi = (
        Run.real_buffer,
        ReplayBuffer.sample,
        CuriosityLearner.update_xi,
    )

    def record_real(self, env):
        real_buffers.append(real_buffer(self, env))
        return real_buffers[-1]

    def tag(self, batch_size, rng):
        batch = sample(self, batch_size, rng)
        origin[id(batch)] = self
        return batch

    def spy(self, real, model):
        checked.append(origin[id(real)] is real_buffers[-1] is not origin[id(model)])
        return update_xi(self, real, model)

    monkeypatch.setattr(Run, "real_buffer", record_real)
    monkeypatch.setattr(ReplayBuffer, "sample", tag)
    monkeypatch.setattr(CuriosityLearner, "update_xi", spy)
    main(["train", *TINY, *TINY_CMPO, "--total-steps", "400", "--out", str(tmp_path / "run")])
    assert len(checked) >= 2 and all(checked)


# ----------------------------------------------------------------------- the shaping memo
def filled_buffer(n, seed, capacity=1000):
    from cmpo.replay import ReplayBuffer

    s, a, s_next = toy_linear_data(n, seed=seed)
    buf = ReplayBuffer(capacity, obs_shape=(4,), action_shape=(2,))
    reward = torch.linspace(-0.5, 0.5, n)
    buf.add(s.numpy(), a.numpy(), reward.numpy(), s_next.numpy(), np.zeros(n), np.zeros(n))
    return buf


class SumRewardModel:
    """A stand-in world model whose elite-mean reward is a known function of (s, a)."""

    def __init__(self):
        self.calls = 0

    def predict(self, x, mode):
        assert mode == "mean"
        self.calls += x.shape[0]
        mean = torch.zeros(x.shape[0], 5)
        mean[:, -1] = 0.1 * x.sum(dim=1)
        return mean, torch.ones_like(mean)


def fake_world_and_run(model_buffer, seed, real_only_until=0, env_steps=0):
    import types

    from cmpo.models.world import WorldModel

    world = types.SimpleNamespace(buffer=model_buffer, model=SumRewardModel())
    world.mixed_indices = types.MethodType(WorldModel.mixed_indices, world)
    world.mixed_batch = types.MethodType(WorldModel.mixed_batch, world)
    config = types.SimpleNamespace(
        sac=types.SimpleNamespace(batch_size=64),
        cmpo=CMPOSettings(real_only_until=real_only_until),
    )
    run = types.SimpleNamespace(config=config, rng=np.random.default_rng(seed), env_steps=env_steps)
    return world, run


@pytest.mark.parametrize("xi", [0.0, 0.004, 1.0])
def test_a_share_that_rounds_to_no_rows_draws_only_from_the_other_buffer(xi):
    from cmpo.algos.cmpo import ShapingMemo, curious_batch

    lrn = learner(CMPOSettings(xi_min=0.0, xi_max=1.0, xi_init=xi))
    real, model = filled_buffer(300, seed=1), filled_buffer(500, seed=2)
    world, run = fake_world_and_run(model, seed=7)
    batch, stats = curious_batch(run, lrn, world, real, ShapingMemo(real, model))
    n_real = lrn.real_count(64)
    assert n_real in (0, 64) and batch.obs.shape == (64, 4)
    assert torch.isfinite(batch.reward).all()
    assert math.isnan(stats.ro_real if n_real == 0 else stats.ro_model)
    with pytest.raises(ValueError, match="n_real=65"):
        world.mixed_indices(run, real, 65)


def test_batches_are_all_real_before_real_only_until_and_mixed_from_it():
    from cmpo.algos.cmpo import ShapingMemo, curious_batch

    lrn = learner(CMPOSettings(xi_init=0.25))
    real, model = filled_buffer(300, seed=1), filled_buffer(500, seed=2)
    real_rows = {tuple(row) for row in real.gather(np.arange(300)).obs.tolist()}
    for env_steps, expected_real in ((99, 64), (100, 16)):
        world, run = fake_world_and_run(model, seed=7, real_only_until=100, env_steps=env_steps)
        batch, stats = curious_batch(run, lrn, world, real, ShapingMemo(real, model))
        from_real = sum(tuple(row) in real_rows for row in batch.obs.tolist())
        assert from_real == expected_real
        assert math.isnan(stats.ro_model) == (expected_real == 64)
    assert lrn.xi == 0.25  # the option leaves Eq. 26's ξ alone


def test_memoised_shaping_equals_recomputed_shaping_and_goes_stale_on_invalidate():
    from cmpo.algos.cmpo import ShapingMemo, curious_batch, shaped

    lrn = learner(CMPOSettings(eta_init=0.5, xi_init=0.25))
    real, model = filled_buffer(300, seed=1), filled_buffer(500, seed=2)
    world, run_memo = fake_world_and_run(model, seed=7)
    plain, run_plain = fake_world_and_run(model, seed=7)  # the same draws, recomputed each time
    memo = ShapingMemo(real, model)

    def both():
        n_real = lrn.real_count(64)
        got, got_stats = curious_batch(run_memo, lrn, world, real, memo)
        want, want_stats = shaped(lrn, plain, plain.mixed_batch(run_plain, real, n_real), n_real)
        assert torch.equal(got.obs, want.obs)  # the same rows in the same order
        return got.reward, want.reward, got_stats, want_stats

    for _ in range(20):  # later batches hit rows memoised by earlier ones
        got, want, got_stats, want_stats = both()
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
        assert got_stats.negative_share == want_stats.negative_share
    # r̂ was computed once per distinct real row drawn, the plain way once per draw
    assert world.model.calls < plain.model.calls == 20 * 16
    calls = world.model.calls
    # The curiosity network changes: without invalidate the memo serves the old values...
    s, a, s_next = toy_linear_data(64)
    for _ in range(5):
        lrn.update(batch_of(s, a, s_next))
    stale_got, stale_want, _, _ = both()
    assert not torch.allclose(stale_got, stale_want, rtol=1e-5, atol=1e-6)
    # ... and after it, every value is computed with the new network.
    memo.invalidate()
    for _ in range(5):
        got, want, _, _ = both()
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    assert world.model.calls > calls
    # New real transitions (the ring overwrites the oldest rows) get fresh values.
    s, a, s_next = toy_linear_data(900, seed=4)
    real.add(s.numpy(), a.numpy(), np.zeros(900), s_next.numpy(), np.zeros(900), np.zeros(900))
    for _ in range(5):
        got, want, _, _ = both()
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_shape_batch_rejects_an_error_of_the_wrong_shape():
    lrn = learner()
    s, a, s_next = toy_linear_data(8, seed=3)
    with pytest.raises(ValueError, match=r"error has shape \(7,\); expected \(8,\)"):
        lrn.shape_batch(batch_of(s, a, s_next), 3, torch.zeros(3), error=torch.zeros(7))


def test_shape_batch_names_an_intrinsic_override_that_returns_a_bad_value():
    # A variant's intrinsic() of the wrong shape failed deep inside SAC's critic loss, and a
    # NaN one was blamed on the learning rates; both are named at the override now.
    s, a, s_next = toy_linear_data(8, seed=3)
    batch = batch_of(s, a, s_next)

    class Column(CuriosityLearner):
        def intrinsic(self, error, extrinsic, predicted, is_real):
            return error[:, None]

    class Nan(CuriosityLearner):
        def intrinsic(self, error, extrinsic, predicted, is_real):
            return error * float("nan")

    with pytest.raises(
        ValueError, match=r"Column\.intrinsic returned \(8, 1\): expected a tensor of shape \(8,\)"
    ):
        learner(cls=Column).shape_batch(batch, 3, torch.zeros(3))
    with pytest.raises(
        FloatingPointError,
        match=r"Nan\.intrinsic returned a non-finite r\^o: \(first: nan\) for a batch of finite",
    ):
        learner(cls=Nan).shape_batch(batch, 3, torch.zeros(3))
    # torch.sign(nan) is 0: a NaN r̂ would silently give no curiosity; the world model is named.
    nan_r = torch.tensor([0.0, float("nan"), 0.0])
    with pytest.raises(FloatingPointError, match=r"predicted rewards r̂ .* check --model\.lr"):
        learner().shape_batch(batch, 3, nan_r)
    errors = torch.full((8,), float("inf"))
    with pytest.raises(FloatingPointError, match=r"forward errors or rewards .* --curiosity\.lr"):
        learner().shape_batch(batch, 3, torch.zeros(3), error=errors)


def test_every_agent_batch_of_a_cmpo_run_equals_the_recomputed_one(tmp_path, monkeypatch):
    """In the training loop itself (retrains, new real rows, rollouts): memo == recompute."""
    import copy
    import types

    from test_engine import TINY, TINY_CMPO

    import cmpo.algos.cmpo as algo

    original = algo.curious_batch
    checked = []

    def checking(run, curiosity, world, real, memo):
        twin = types.SimpleNamespace(config=run.config, rng=copy.deepcopy(run.rng))
        batch, stats = original(run, curiosity, world, real, memo)
        n_real = curiosity.real_count(run.config.sac.batch_size)
        want, _ = algo.shaped(curiosity, world, world.mixed_batch(twin, real, n_real), n_real)
        assert torch.equal(batch.obs, want.obs)
        torch.testing.assert_close(batch.reward, want.reward, rtol=1e-5, atol=1e-6)
        checked.append(run.env_steps)
        return batch, stats

    monkeypatch.setattr(algo, "curious_batch", checking)
    out = tmp_path / "run"
    main(["train", *TINY, *TINY_CMPO, "--total-steps", "700", "--out", str(out), "--seed", "2"])
    # Batches before and after several retrains (every 100 steps in TINY_CMPO) were checked.
    assert len(checked) > 100 and min(checked) < 300 and max(checked) >= 600


# ------------------------------------------------------------ defaults, ξ and r̂ end to end
def test_defaults_match_spec_sections_6_and_7():
    from cmpo.engine.config import MBPOSettings
    from cmpo.models import EnsembleConfig

    assert CuriosityConfig().beta == 0.2  # Eq. 18
    s = CMPOSettings()
    assert (s.kappa, s.xi_min, s.xi_max) == (1.0, 0.05, 0.5)  # Eq. 26
    assert s.model_input == "state_features"  # Eq. 14's (s, φ(s).detach(), a)
    assert s.expansion and s.posneg and s.scheduler  # no ablation by default
    m = MBPOSettings()
    assert (m.real_ratio, m.model_train_freq, m.propagation) == (0.05, 250, "ts1")
    e = EnsembleConfig()
    assert (e.ensemble_size, e.num_elites, e.hidden_sizes) == (7, 5, (200, 200, 200, 200))
    assert (e.max_logvar, e.min_logvar, e.activation) == (0.5, -10.0, "silu")


def test_update_xi_is_eq_26_of_the_trained_networks_errors():
    lrn = learner(CMPOSettings(kappa=3.0, xi_min=0.0, xi_max=1.0))
    s, a, s_next = toy_linear_data(128, seed=3)
    for _ in range(100):
        lrn.update(batch_of(s, a, s_next))  # ξ must use the networks as they are now
    real = batch_of(s[:64], a[:64], s_next[:64])
    # A model that is off: its next states are unrelated to (s, a), so the error is larger.
    wrong = torch.randn(64, 4, generator=torch.Generator().manual_seed(5)) * 3
    model = batch_of(s[64:], a[64:], wrong)
    xi = lrn.update_xi(real, model)
    e_real = lrn.error(real.obs, real.action, real.next_obs).mean().item()
    e_model = lrn.error(model.obs, model.action, model.next_obs).mean().item()
    assert e_model > e_real  # the distance is not trivially zero
    assert xi == pytest.approx(np.exp(-3.0 * (e_real - e_model) ** 2), rel=1e-6)
    assert lrn.xi == xi and lrn.real_count(256) == round(xi * 256)
    assert lrn.novelty == pytest.approx(
        {"error_real": e_real, "error_model": e_model, "distance": e_real - e_model}, rel=1e-6
    )
    # with the scheduler off ξ stays where it is; the distance is still measured for the log
    off = learner(CMPOSettings(scheduler=False, xi_init=0.3))
    assert math.isnan(off.novelty["distance"])
    assert off.update_xi(real, model) == 0.3
    off_real = off.error(real.obs, real.action, real.next_obs).mean().item()
    assert off.novelty["error_real"] == pytest.approx(off_real, rel=1e-6)


def test_predicted_reward_is_the_elite_mean_reward_of_a_real_ensemble():
    from cmpo.algos.cmpo import predicted_reward
    from cmpo.models import EnsembleConfig, GaussianEnsemble

    model = GaussianEnsemble(6, 5, EnsembleConfig(4, 2, hidden_sizes=(8,)), seed=0)
    with torch.no_grad():  # a zeroed output layer: every member predicts its output bias
        model.output.weight.zero_()
        model.output.bias.zero_()
    model.elites = [1, 3]
    world = type("W", (), {"model": model})()
    obs, action = torch.randn(5, 4), torch.rand(5, 2)
    expected = model.predict(torch.cat([obs, action], dim=-1), "mean")[0][:, -1]
    got = predicted_reward(learner(), world, obs, action)  # type: ignore[arg-type]
    torch.testing.assert_close(got, expected)
    # The reward column is the last output, averaged over the elites only (hand-computed:
    # the network is zeroed, so every member predicts its own output bias).
    with torch.no_grad():
        for b in range(4):
            model.output.bias[b, 0, 4] = float(b)  # the mean half comes first: column 4 = r
    got = predicted_reward(learner(), world, obs, action)  # type: ignore[arg-type]
    torch.testing.assert_close(got, torch.full((5,), 2.0))  # mean of members 1 and 3
    off = learner(CMPOSettings(posneg=False))
    assert torch.equal(predicted_reward(off, world, obs, action), torch.zeros(5))


def test_the_loop_runs_algorithm_1s_model_block_in_its_order(tmp_path, monkeypatch):
    """At each model retrain: snapshot φ, retrain + roll out, curiosity and η, ξ, invalidate.

    docs/spec-notes.md §38 fixes this order (ξ last, with the curiosity just trained); agent
    batches come only after the first retrain (§64).
    """
    from test_engine import TINY, TINY_CMPO

    import cmpo.algos.cmpo as algo
    from cmpo.models.world import WorldModel

    events: list[str] = []

    def spy(owner, name, label):
        original = getattr(owner, name)

        def wrapped(*args, **kwargs):
            events.append(label)
            return original(*args, **kwargs)

        monkeypatch.setattr(owner, name, wrapped)

    spy(CuriosityLearner, "refresh_snapshot", "snapshot")
    spy(WorldModel, "retrain_and_rollout", "retrain")
    spy(CuriosityLearner, "update", "curiosity")
    spy(CuriosityLearner, "update_xi", "xi")
    spy(algo.ShapingMemo, "invalidate", "invalidate")
    spy(algo, "curious_batch", "agent")
    main(["train", *TINY, *TINY_CMPO, "--total-steps", "450", "--out", str(tmp_path / "r")])
    # Collapse repeats: "curiosity" ×K and "agent" ×M become one entry each.
    collapsed = [e for i, e in enumerate(events) if i == 0 or e != events[i - 1]]
    block = ["snapshot", "retrain", "curiosity", "xi", "invalidate"]
    assert collapsed[: len(block)] == block  # no agent batch before the first retrain
    retrains = collapsed.count("retrain")
    assert retrains >= 2
    cycle = [*block, "agent"]
    # Every retrain is followed by agent batches (unless it came at the very last step).
    assert collapsed in (cycle * retrains, cycle * (retrains - 1) + block)
