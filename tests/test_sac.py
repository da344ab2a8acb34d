"""Tests of cmpo.agents.sac: the losses of Eqs. 8-10 on hand-computed cases, the squashed
Gaussian density, the batched twin critic, the learner's contracts and a learning smoke test."""

from __future__ import annotations

import copy
import dataclasses
import io
import itertools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from cmpo.agents.sac import (
    SAC,
    SACConfig,
    TwinCritic,
    actor_loss,
    critic_loss,
    polyak_update,
    squashed_gaussian_log_prob,
    temperature_loss,
)
from cmpo.replay import Batch, ReplayBuffer

TINY = SACConfig(hidden_sizes=(16, 16), batch_size=32)


@pytest.fixture(autouse=True)
def _one_torch_thread() -> Iterator[None]:
    # Tiny networks gain nothing from intra-op threads, and on a loaded 2-core machine OpenMP
    # threads that wait for each other make these tests many times slower.
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def _box(*shape: int, low: float = -1.0, high: float = 1.0) -> gym.spaces.Box:
    return gym.spaces.Box(low, high, shape, np.float32)


def _filled_buffer(obs_dim: int = 3, act_dim: int = 2, n: int = 200, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(n, obs_shape=(obs_dim,), action_shape=(act_dim,))
    buf.add(
        rng.standard_normal((n, obs_dim)),
        rng.uniform(-1, 1, (n, act_dim)),
        rng.standard_normal(n),
        rng.standard_normal((n, obs_dim)),
        rng.random(n) < 0.1,
        rng.random(n) < 0.1,
    )
    return buf


# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------


def test_config_defaults_match_the_spec() -> None:
    cfg = SACConfig()
    assert cfg.hidden_sizes == (256, 256)
    assert (cfg.lr_actor, cfg.lr_critic, cfg.lr_alpha) == (3e-4, 3e-4, 3e-4)
    assert (cfg.gamma, cfg.tau, cfg.batch_size) == (0.99, 0.005, 256)
    assert cfg.target_entropy is None and cfg.learn_alpha is True
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.gamma = 0.5  # type: ignore[misc]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("hidden_sizes", ()),
        ("hidden_sizes", (256, 0)),
        ("hidden_sizes", [256, 256]),
        ("lr_actor", 0.0),
        ("lr_critic", -1e-3),
        ("lr_alpha", float("nan")),
        ("gamma", 1.5),
        ("tau", 0.0),
        ("tau", 1.01),
        ("batch_size", 0),
        ("init_alpha", 0.0),
        ("target_entropy", float("inf")),
        ("learn_alpha", 1),
        ("log_std_min", 3.0),
        ("actor_critics", "max"),
        ("init_action", (float("inf"),)),
    ],
)
def test_config_rejects_bad_values_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"SACConfig\.{field}=.*accepted"):
        SACConfig(**{field: value})  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------
# Pure losses on hand-computed cases
# ----------------------------------------------------------------------------------------------


def test_critic_loss_hand_computed_terminated_vs_truncated() -> None:
    # Row 0 is terminated (no bootstrap); row 1 was cut by a time limit (terminated = 0), so it
    # bootstraps through the target critics like any other step.
    q = torch.tensor([[1.5, 3.08], [0.0, 4.08]], requires_grad=True)
    reward = torch.tensor([1.0, 2.0])
    terminated = torch.tensor([1.0, 0.0])
    next_q_target = torch.tensor([[3.0, 5.0], [4.0, 1.0]], requires_grad=True)
    next_log_prob = torch.tensor([0.5, -1.0])
    alpha, gamma = 0.2, 0.9
    loss, info = critic_loss(q, reward, terminated, next_q_target, next_log_prob, alpha, gamma)
    # min over critics: (3, 1); soft values: 3 - 0.2*0.5 = 2.9 and 1 + 0.2*1 = 1.2;
    # targets: 1 (terminated) and 2 + 0.9 * 1.2 = 3.08 (truncated row still bootstrapped).
    assert info["target_mean"].item() == pytest.approx((1.0 + 3.08) / 2)
    # residuals: critic 0 (0.5, 0.0), critic 1 (-1.0, 1.0) -> 0.5 * (0.125 + 1.0)
    assert loss.item() == pytest.approx(0.5 * ((0.25 + 0.0) / 2 + (1.0 + 1.0) / 2), rel=1e-6)
    assert info["q_mean"].item() == pytest.approx((1.5 + 3.08 + 0.0 + 4.08) / 4)
    loss.backward()
    assert q.grad is not None
    # dL/dq_ib = (q_ib - y_b) / B
    assert torch.allclose(q.grad, torch.tensor([[0.25, 0.0], [-0.5, 0.5]]), atol=1e-6)
    assert next_q_target.grad is None  # the target is a constant of Eq. 9


def test_critic_loss_treats_a_truncated_row_like_a_running_one() -> None:
    args = dict(
        q=torch.zeros(2, 1),
        reward=torch.ones(1),
        next_q_target=torch.full((2, 1), 10.0),
        next_log_prob=torch.zeros(1),
        alpha=0.0,
        gamma=0.5,
    )
    running, _ = critic_loss(terminated=torch.zeros(1), **args)  # type: ignore[arg-type]
    ended, _ = critic_loss(terminated=torch.ones(1), **args)  # type: ignore[arg-type]
    # y = 1 + 0.5 * 10 = 6 when bootstrapped, 1 when terminated; loss = 0.5 * 2 * y^2.
    assert running.item() == pytest.approx(36.0)
    assert ended.item() == pytest.approx(1.0)


def test_update_bootstraps_through_a_truncation() -> None:
    """``SAC.update`` on a batch whose rows are truncated equals the update on running rows.

    Two agents with the same seed see the same batch up to the ``truncated`` flag (all 1 vs
    all 0); a learner that stopped the bootstrap at ``terminated | truncated`` would differ.
    A third agent sees the rows as terminated and must differ, so the comparison can fail.
    """
    batch = _filled_buffer(n=64).sample(64, np.random.default_rng(0))
    running = dataclasses.replace(batch, terminated=torch.zeros(64), truncated=torch.zeros(64))
    cut = dataclasses.replace(running, truncated=torch.ones(64))
    ended = dataclasses.replace(running, terminated=torch.ones(64))
    agents = [SAC(_box(3), _box(2), SACConfig(hidden_sizes=(16,)), seed=1) for _ in range(3)]
    metrics = [agent.update(b) for agent, b in zip(agents, (running, cut, ended), strict=True)]
    assert metrics[0] == metrics[1]
    for a, b in zip(agents[0].critic.parameters(), agents[1].critic.parameters(), strict=True):
        assert torch.equal(a, b)
    assert metrics[2]["losses/critic"] != metrics[0]["losses/critic"]


def test_actor_loss_hand_computed() -> None:
    q_pi = torch.tensor([[1.0, 4.0], [2.0, 3.0]], requires_grad=True)
    log_prob = torch.tensor([-1.0, 0.5], requires_grad=True)
    loss, info = actor_loss(q_pi, log_prob, alpha=0.5)
    # min Q = (1, 3); mean(0.5 * (-1) - 1, 0.5 * 0.5 - 3) = mean(-1.5, -2.75)
    assert loss.item() == pytest.approx(-2.125)
    assert info["entropy"].item() == pytest.approx(0.25)
    loss.backward()
    assert log_prob.grad is not None and q_pi.grad is not None
    assert torch.allclose(log_prob.grad, torch.tensor([0.25, 0.25]))
    # Only the minimum critic of each row receives gradient, -1/B.
    assert torch.allclose(q_pi.grad, torch.tensor([[-0.5, 0.0], [0.0, -0.5]]))


def test_actor_loss_with_the_critics_mean_hand_computed() -> None:
    q_pi = torch.tensor([[1.0, 4.0], [2.0, 3.0]], requires_grad=True)
    log_prob = torch.tensor([-1.0, 0.5])
    loss, _ = actor_loss(q_pi, log_prob, alpha=0.5, critics="mean")
    # mean Q = (1.5, 3.5); mean(0.5 * (-1) - 1.5, 0.5 * 0.5 - 3.5) = mean(-2, -3.25)
    assert loss.item() == pytest.approx(-2.625)
    loss.backward()
    # Every critic receives gradient, -1/(n_critics B).
    assert q_pi.grad is not None and torch.allclose(q_pi.grad, torch.full((2, 2), -0.25))
    with pytest.raises(ValueError, match="critics='max'"):
        actor_loss(q_pi, log_prob, alpha=0.5, critics="max")


def test_the_critics_mean_changes_only_the_actor_step() -> None:
    """Same seed and batch: the critics' step is Eq. 9's either way, the actor's differs."""
    batch = _filled_buffer(n=64).sample(64, np.random.default_rng(0))
    results = []
    for critics in ("min", "mean"):
        cfg = SACConfig(hidden_sizes=(16,), actor_critics=critics)  # type: ignore[arg-type]
        agent = SAC(_box(3), _box(2), cfg, seed=1)
        results.append((agent.update(batch), agent))
    (info_min, a_min), (info_mean, a_mean) = results
    assert info_min["losses/critic"] == info_mean["losses/critic"]
    for a, b in zip(a_min.critic.parameters(), a_mean.critic.parameters(), strict=True):
        assert torch.equal(a, b)
    assert info_min["losses/actor"] != info_mean["losses/actor"]
    assert any(
        not torch.equal(a, b)
        for a, b in zip(a_min.actor.parameters(), a_mean.actor.parameters(), strict=True)
    )


def test_temperature_loss_hand_computed() -> None:
    log_alpha = torch.tensor(math.log(0.5), requires_grad=True)
    log_prob = torch.tensor([-1.0, -2.0], requires_grad=True)
    loss, info = temperature_loss(log_alpha, log_prob, target_entropy=-1.0)
    # -0.5 * (mean(-1, -2) + (-1)) = -0.5 * -2.5
    assert loss.item() == pytest.approx(1.25)
    assert info["alpha"].item() == pytest.approx(0.5)
    loss.backward()
    # d/dlog_alpha of -alpha (mean log pi + H) is the loss itself; positive, so gradient descent
    # lowers alpha: the entropy (1.5) is above its bound (-1).
    assert log_alpha.grad is not None
    assert log_alpha.grad.item() == pytest.approx(1.25)
    assert log_prob.grad is None  # Eq. 10 trains only the temperature


def test_temperature_gradient_raises_alpha_when_entropy_is_too_low() -> None:
    log_alpha = torch.zeros((), requires_grad=True)
    loss, _ = temperature_loss(log_alpha, torch.tensor([3.0, 5.0]), target_entropy=-1.0)
    loss.backward()
    assert log_alpha.grad is not None and log_alpha.grad.item() == pytest.approx(-3.0)


def test_polyak_update_on_known_tensors() -> None:
    online = [torch.tensor([1.0, 2.0]), torch.tensor([[10.0]])]
    target = [torch.tensor([3.0, 4.0]), torch.tensor([[0.0]])]
    polyak_update(online, target, tau=0.25)
    assert torch.allclose(target[0], torch.tensor([2.5, 3.5]))
    assert torch.allclose(target[1], torch.tensor([[2.5]]))
    assert torch.equal(online[0], torch.tensor([1.0, 2.0]))  # online untouched
    polyak_update(online, target, tau=1.0)
    assert torch.equal(target[0], online[0]) and torch.equal(target[1], online[1])
    with pytest.raises(ValueError):
        polyak_update(online, target[:1], tau=0.5)


# ----------------------------------------------------------------------------------------------
# The tanh-squashed Gaussian
# ----------------------------------------------------------------------------------------------


def test_squashed_log_prob_matches_change_of_variables_with_autograd_jacobian() -> None:
    gen = torch.Generator().manual_seed(0)
    mean = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    log_std = 0.5 * torch.randn(5, 3, generator=gen, dtype=torch.float64)
    u = mean + log_std.exp() * torch.randn(5, 3, generator=gen, dtype=torch.float64)
    got = squashed_gaussian_log_prob(u, mean, log_std)
    for i in range(5):
        jac = torch.autograd.functional.jacobian(torch.tanh, u[i])
        _, log_abs_det = torch.linalg.slogdet(jac)
        gauss = torch.distributions.Normal(mean[i], log_std[i].exp()).log_prob(u[i]).sum()
        assert got[i].item() == pytest.approx((gauss - log_abs_det).item(), abs=1e-9)


def test_squashed_log_prob_is_finite_and_exact_where_tanh_saturates() -> None:
    u = torch.tensor([[-30.0], [-12.0], [12.0], [30.0]])
    zero = torch.zeros_like(u)
    got = squashed_gaussian_log_prob(u, zero, zero)
    assert torch.all(torch.isfinite(got))
    # log(1 - tanh(u)^2) = -2 log cosh(u) = -2 (|u| + log1p(exp(-2|u|)) - log 2), in float64.
    u64 = u.double()
    log_det = -2.0 * (u64.abs() + torch.log1p(torch.exp(-2.0 * u64.abs())) - math.log(2.0))
    expected = (-0.5 * u64.square() - 0.5 * math.log(2 * math.pi) - log_det).squeeze(-1)
    assert torch.allclose(got.double(), expected, rtol=1e-5)
    # The naive formula is -inf here in float32: the stable form is not a cosmetic choice.
    assert torch.isinf(torch.log(1 - torch.tanh(u[-1]) ** 2)).all()


def test_squashed_log_prob_matches_a_histogram_of_samples() -> None:
    gen = torch.Generator().manual_seed(1)
    mu, sigma = 0.3, 0.8
    a = torch.tanh(mu + sigma * torch.randn(400_000, generator=gen, dtype=torch.float64))
    edges = torch.linspace(-0.95, 0.95, 39, dtype=torch.float64)
    counts = torch.histc(a, bins=38, min=-0.95, max=0.95)
    freq = counts / a.numel()
    # Probability of each bin from the claimed density: trapezoid rule on a fine grid in a.
    mass = []
    for lo, hi in itertools.pairwise(edges):
        grid = torch.linspace(float(lo), float(hi), 41, dtype=torch.float64)
        u = torch.atanh(grid).unsqueeze(-1)
        dens = squashed_gaussian_log_prob(
            u, torch.full_like(u, mu), torch.full_like(u, math.log(sigma))
        ).exp()
        mass.append(torch.trapezoid(dens, grid))
    expected = torch.stack(mass)
    # ~10,000 samples per bin: binomial standard error about 1% of the bin's mass.
    assert torch.allclose(freq, expected, rtol=0.05, atol=2e-4)


def test_squashed_log_prob_noise_shortcut_equals_full_form() -> None:
    gen = torch.Generator().manual_seed(2)
    mean, log_std, noise = (torch.randn(6, 4, generator=gen) for _ in range(3))
    u = mean + log_std.exp() * noise
    assert torch.allclose(
        squashed_gaussian_log_prob(u, mean, log_std, noise),
        squashed_gaussian_log_prob(u, mean, log_std),
        atol=1e-5,
    )


def test_reparameterised_log_prob_pulls_the_mean_to_the_centre_by_two_tanh() -> None:
    # With u = mean + sigma * noise the Gaussian part of log pi does not move with the mean;
    # only tanh's Jacobian does: d log pi / d mean = 2 tanh(u) per dimension. In Eq. 8 this
    # is the temperature's pull 2 alpha tanh(u) towards the box's centre
    # (benchmarks/corner_pull.py; BENCHMARKS.md, session 16).
    mean = torch.tensor([[3.8, -3.8, 0.0, 0.5]], requires_grad=True)
    log_std = torch.tensor([[-1.0, 0.0, 0.3, -2.0]])
    noise = torch.tensor([[0.2, -0.1, 1.0, 0.0]])
    u = mean + log_std.exp() * noise
    (grad,) = torch.autograd.grad(squashed_gaussian_log_prob(u, mean, log_std, noise).sum(), mean)
    # by hand: u = [3.8 + 0.2 e^-1, -3.8 - 0.1, e^0.3, 0.5]
    expected = 2 * torch.tanh(torch.tensor([[3.8 + 0.2 / math.e, -3.9, math.exp(0.3), 0.5]]))
    assert torch.allclose(grad, expected, atol=1e-6)
    assert grad[0, 0] > 1.99 and grad[0, 1] < -1.99  # near a corner the pull is ~2, not ~0


# ----------------------------------------------------------------------------------------------
# The batched twin critic
# ----------------------------------------------------------------------------------------------


def _separate_mlps(critic: TwinCritic) -> list[nn.Sequential]:
    mlps = []
    for i in range(critic.n_critics):
        layers: list[nn.Module] = []
        for k, (w, b) in enumerate(zip(critic.weights, critic.biases, strict=True)):
            linear = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                linear.weight.copy_(w[i].T)
                linear.bias.copy_(b[i, 0])
            layers.append(linear)
            if k < len(critic.weights) - 1:
                layers.append(nn.ReLU())
        mlps.append(nn.Sequential(*layers))
    return mlps


def test_twin_critic_equals_two_separate_mlps_with_the_same_weights() -> None:
    critic = TwinCritic(5, 2, (16, 8), generator=torch.Generator().manual_seed(0))
    assert [tuple(w.shape) for w in critic.weights] == [(2, 7, 16), (2, 16, 8), (2, 8, 1)]
    mlps = _separate_mlps(critic)
    obs, action = torch.randn(11, 5), torch.rand(11, 2) * 2 - 1
    q = critic(obs, action)
    assert q.shape == (2, 11)
    x = torch.cat([obs, action], dim=-1)
    for i, mlp in enumerate(mlps):
        assert torch.allclose(q[i], mlp(x).squeeze(-1), atol=1e-6)
    # Same gradients too (the batched layer is the same function of the same weights).
    q.sum().backward()
    for i, mlp in enumerate(mlps):
        mlp(x).sum().backward()
        first = mlp[0]
        assert isinstance(first, nn.Linear) and first.weight.grad is not None
        grad = critic.weights[0].grad
        assert grad is not None
        assert torch.allclose(grad[i].T, first.weight.grad, atol=1e-5)
    # The members are initialised independently.
    assert not torch.allclose(q[0], q[1])


def test_detached_critic_passes_gradient_to_actions_only() -> None:
    critic = TwinCritic(3, 1, (8,))
    action = torch.zeros(4, 1, requires_grad=True)
    critic(torch.randn(4, 3), action, detach_params=True).sum().backward()
    assert action.grad is not None and action.grad.abs().sum() > 0
    assert all(p.grad is None for p in critic.parameters())


# ----------------------------------------------------------------------------------------------
# The learner
# ----------------------------------------------------------------------------------------------


def test_target_entropy_defaults_to_minus_action_dim() -> None:
    assert SAC(_box(3), _box(3), TINY, seed=0).target_entropy == -3.0
    assert SAC(_box(3), _box(2, 2), TINY, seed=0).target_entropy == -4.0
    cfg = dataclasses.replace(TINY, target_entropy=-1.5)
    assert SAC(_box(3), _box(3), cfg, seed=0).target_entropy == -1.5


def test_rejects_unsupported_spaces() -> None:
    with pytest.raises(ValueError, match="Box"):
        SAC(_box(3), gym.spaces.Discrete(3), TINY)
    with pytest.raises(ValueError, match="finite"):
        SAC(_box(3), _box(2, low=-np.inf, high=np.inf), TINY)
    for seed in (1.5, -1, True):
        with pytest.raises(ValueError, match=f"seed={seed!r}: expected None or an integer >= 0"):
            SAC(_box(3), _box(2), TINY, seed=seed)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="config='x': expected a SACConfig"):
        SAC(_box(3), _box(2), "x")  # type: ignore[arg-type]
    SAC(_box(3), _box(2), TINY, seed=np.int64(3))  # a numpy integer is an integer


def test_act_shapes_bounds_and_determinism() -> None:
    space = gym.spaces.Box(
        np.array([0.0, -3.0], np.float32), np.array([1.0, 5.0], np.float32), dtype=np.float32
    )
    agent = SAC(_box(4), space, TINY, seed=0)
    one = agent.act(np.zeros(4), deterministic=True)
    assert one.shape == (2,) and one.dtype == np.float32
    assert np.array_equal(one, agent.act(np.zeros(4), deterministic=True))
    batch = agent.act(np.random.default_rng(0).standard_normal((50, 4)) * 10, deterministic=False)
    assert batch.shape == (50, 2)
    assert np.all(batch >= space.low) and np.all(batch <= space.high)
    assert not np.array_equal(agent.act(np.zeros(4)), agent.act(np.zeros(4)))
    with pytest.raises(ValueError, match="shape"):
        agent.act(np.zeros(3))
    # A NaN observation would give a NaN action, which check_action would blame on the
    # learning rates: refused here, where it is the input's fault.
    with pytest.raises(ValueError, match=r"obs \[0\.0, nan, 0\.0, 0\.0\] is not finite"):
        agent.act(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="obs batch is not finite"):
        agent.act(np.full((3, 4), np.inf))


def test_update_returns_the_fixed_metric_names() -> None:
    agent = SAC(_box(3), _box(2), TINY, seed=0)
    metrics = agent.update(_filled_buffer().sample(32, np.random.default_rng(0)))
    assert set(metrics) == {
        "losses/critic",
        "losses/actor",
        "losses/temperature",
        "losses/alpha",
        "losses/entropy",
        "losses/q_mean",
    }
    assert all(isinstance(v, float) and math.isfinite(v) for v in metrics.values())
    assert metrics["losses/alpha"] == pytest.approx(1.0)  # the alpha used by this first step
    assert agent.num_updates == 1


def test_only_the_temperature_loss_reaches_log_alpha_in_the_fused_backward() -> None:
    """Eqs. 8 and 9 use a detached alpha: log alpha's gradient is Eq. 10's alone.

    ``d/d log alpha of -alpha (mean log pi + H)`` is the loss itself; an alpha left attached in
    the actor's or critics' loss would add their terms to it through the one backward.
    """
    agent = SAC(_box(3), _box(2), dataclasses.replace(TINY, target_entropy=-0.5), seed=0)
    metrics = agent.update(_filled_buffer().sample(32, np.random.default_rng(0)))
    assert agent.log_alpha.grad is not None
    expected = metrics["losses/alpha"] * (metrics["losses/entropy"] - (-0.5))
    assert metrics["losses/temperature"] == pytest.approx(expected, rel=1e-5)
    assert agent.log_alpha.grad.item() == pytest.approx(metrics["losses/temperature"], rel=1e-5)


def test_a_non_finite_loss_stops_the_update_naming_it() -> None:
    batch = _filled_buffer().sample(32, np.random.default_rng(0))
    batch.reward[3] = float("nan")
    agent = SAC(_box(3), _box(2), TINY, seed=0)
    with pytest.raises(
        FloatingPointError,
        match=r"SAC update 1: a non-finite loss \(losses/critic=nan.*--sac\.lr-actor 0\.0003,",
    ):
        agent.update(batch)


def test_update_moves_targets_by_polyak_after_the_step() -> None:
    cfg = dataclasses.replace(TINY, tau=0.1)
    agent = SAC(_box(3), _box(2), cfg, seed=0)
    before_target = [p.detach().clone() for p in agent.critic_target.parameters()]
    before_online = [p.detach().clone() for p in agent.critic.parameters()]
    agent.update(_filled_buffer().sample(32, np.random.default_rng(0)))
    for old_t, old_o, new_o, new_t in zip(
        before_target,
        before_online,
        agent.critic.parameters(),
        agent.critic_target.parameters(),
        strict=True,
    ):
        assert not torch.equal(old_o, new_o)  # the critic took a step
        assert torch.allclose(new_t, 0.9 * old_t + 0.1 * new_o.detach(), atol=1e-7)


def test_alpha_stays_positive_and_fixed_alpha_stays_fixed() -> None:
    buf = _filled_buffer()
    rng = np.random.default_rng(0)
    # An entropy bound far below the policy's entropy drives alpha down; lr 1 makes it fast.
    cfg = dataclasses.replace(TINY, lr_alpha=1.0, target_entropy=-100.0)
    agent = SAC(_box(3), _box(2), cfg, seed=0)
    for _ in range(40):
        metrics = agent.update(buf.sample(32, rng))
    assert 0.0 < agent.alpha < 1e-3
    assert math.isfinite(metrics["losses/critic"]) and math.isfinite(metrics["losses/actor"])
    # A bound far above it drives alpha up.
    cfg = dataclasses.replace(TINY, lr_alpha=0.1, target_entropy=100.0)
    agent = SAC(_box(3), _box(2), cfg, seed=0)
    for _ in range(10):
        agent.update(buf.sample(32, rng))
    assert agent.alpha > 2.0
    fixed = SAC(_box(3), _box(2), dataclasses.replace(TINY, learn_alpha=False, init_alpha=0.3))
    for _ in range(5):
        metrics = fixed.update(buf.sample(32, rng))
    assert fixed.alpha == pytest.approx(0.3) and metrics["losses/alpha"] == pytest.approx(0.3)


def test_same_seed_gives_identical_updates_and_another_seed_does_not() -> None:
    buf = _filled_buffer()

    def run(seed: int) -> list[dict[str, float]]:
        agent = SAC(_box(3), _box(2), TINY, seed=seed)
        rng = np.random.default_rng(5)
        return [agent.update(buf.sample(32, rng)) for _ in range(5)]

    assert run(3) == run(3)
    assert run(3) != run(4)


def _round_trip(state: dict[str, object], tmp_path: Path) -> dict[str, object]:
    path = tmp_path / "sac.pt"
    torch.save(state, path)
    loaded = torch.load(path, weights_only=True)
    assert isinstance(loaded, dict)
    return loaded


def test_state_dict_round_trip_reproduces_actions_and_updates(tmp_path: Path) -> None:
    buf = _filled_buffer()
    rng = np.random.default_rng(0)
    agent = SAC(_box(3), _box(2, low=-2.0, high=2.0), TINY, seed=0)
    for _ in range(10):
        agent.update(buf.sample(32, rng))
    restored = SAC(_box(3), _box(2, low=-2.0, high=2.0), TINY, seed=123)
    restored.load_state_dict(_round_trip(agent.state_dict(), tmp_path))
    assert restored.num_updates == 10
    obs = np.random.default_rng(1).standard_normal((7, 3))
    assert np.array_equal(agent.act(obs, deterministic=True), restored.act(obs, deterministic=True))
    # The generator state travels too: the same stochastic actions...
    assert np.array_equal(agent.act(obs), restored.act(obs))
    # ...and the same next updates, including the optimiser moments.
    state = rng.bit_generator.state
    first = [agent.update(buf.sample(32, rng)) for _ in range(3)]
    rng.bit_generator.state = state
    second = [restored.update(buf.sample(32, rng)) for _ in range(3)]
    assert first == second
    for a, b in zip(agent.actor.parameters(), restored.actor.parameters(), strict=True):
        assert torch.equal(a, b)


def test_state_dict_is_plain_data() -> None:
    state = SAC(_box(3), _box(2), TINY, seed=0).state_dict()
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=True)
    assert set(loaded) >= {
        "actor",
        "critic",
        "critic_target",
        "log_alpha",
        "actor_optimizer",
        "critic_optimizer",
        "alpha_optimizer",
        "generator",
    }


def test_load_state_dict_rejects_unknown_version() -> None:
    agent = SAC(_box(3), _box(2), TINY, seed=0)
    state = agent.state_dict()
    state["version"] = 999
    with pytest.raises(ValueError, match="version"):
        agent.load_state_dict(state)


# ----------------------------------------------------------------------------------------------
# Learning smoke test
# ----------------------------------------------------------------------------------------------


def test_update_maps_stored_actions_of_an_off_centre_box_back_to_the_squashed_range() -> None:
    # Box [0, 2] x [0, 4]: centre (1, 2), half-range (1, 2). The critic must see a stored
    # env action a as (a - centre) / half_range, so [2, 4] -> [1, 1] and [0, 0] -> [-1, -1].
    space = gym.spaces.Box(np.zeros(2, np.float32), np.array([2.0, 4.0], np.float32))
    agent = SAC(_box(3), space, SACConfig(hidden_sizes=(8,), batch_size=3), seed=0)
    acts = agent.act(np.random.default_rng(0).uniform(-1, 1, (200, 3)))
    assert np.all((acts >= 0.0) & (acts <= [2.0, 4.0])) and acts[:, 1].max() > 2.0
    seen: list[torch.Tensor] = []
    hook = agent.critic.register_forward_pre_hook(lambda _, args: seen.append(args[1].clone()))
    stored = torch.tensor([[2.0, 4.0], [0.0, 0.0], [1.5, 1.0]])
    zeros = torch.zeros(3)
    agent.update(Batch(torch.zeros(3, 3), stored, zeros, torch.zeros(3, 3), zeros, zeros))
    hook.remove()
    expected = torch.tensor([[1.0, 1.0], [-1.0, -1.0], [0.5, -0.5]])
    torch.testing.assert_close(seen[0], expected)


def test_learns_the_best_action_of_a_one_step_task() -> None:
    """One-step task r = -(a - 0.5)^2 on the box [-2, 2]; every step terminates.

    The optimum 0.5 sits at 0.25 of the squashed range, so the test also fails if ``update``
    forgot to map the stored environment actions back to (-1, 1).
    """
    obs_space, act_space = _box(2), _box(1, low=-2.0, high=2.0)
    cfg = SACConfig(
        hidden_sizes=(32, 32), lr_actor=1e-3, lr_critic=1e-3, lr_alpha=1e-3, batch_size=128
    )
    agent = SAC(obs_space, act_space, cfg, seed=0)
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(4000, obs_shape=(2,), action_shape=(1,))
    for _ in range(12):
        obs = rng.uniform(-1, 1, (500, 2))
        # Half the data from the current policy, half uniform: the critic sees the whole box.
        action = np.where(rng.random((500, 1)) < 0.5, agent.act(obs), rng.uniform(-2, 2, (500, 1)))
        reward = -((action[:, 0] - 0.5) ** 2)
        buf.add(obs, action, reward, obs, np.ones(500, bool), np.zeros(500, bool))
        for _ in range(50):
            agent.update(buf.sample(cfg.batch_size, rng))
    test_obs = rng.uniform(-1, 1, (20, 2))
    greedy = agent.act(test_obs, deterministic=True)[:, 0]
    assert np.all(np.abs(greedy - 0.5) < 0.1), greedy


def test_policy_regularizer_pulls_saturated_means_back() -> None:
    # Rewards that do not depend on the action: only the regulariser shapes the actor's mean,
    # which starts saturated (a large head bias) and must shrink towards 0 with policy_reg > 0.
    space = _box(2)
    buffer = _filled_buffer()
    means = {}
    for reg in (0.0, 1.0):
        agent = SAC(
            _box(3),
            space,
            dataclasses.replace(
                TINY, policy_reg=reg, learn_alpha=False, init_alpha=1e-8, lr_actor=1e-2
            ),
            seed=0,
        )
        with torch.no_grad():
            agent.actor.head.bias[:2] = 4.0
        rng = np.random.default_rng(0)
        for _ in range(100):
            agent.update(buffer.sample(32, rng))
        obs = torch.as_tensor(buffer.data()["obs"][:64], dtype=torch.float32)
        means[reg] = agent.actor(obs)[0].abs().mean().item()
    assert means[1.0] < 0.5 * means[0.0]


def test_policy_regularizer_off_by_default_and_validated() -> None:
    assert SACConfig().policy_reg == 0.0
    with pytest.raises(ValueError, match="policy_reg=-1"):
        SACConfig(policy_reg=-1.0)


def test_fused_adam_equals_torch_adam_bit_for_bit() -> None:
    """FusedAdam's lean step is torch's fused Adam, through a reload and a missing gradient."""
    from cmpo.agents.fused_adam import FusedAdam

    gen = torch.Generator().manual_seed(0)
    init = [torch.randn(7, 5, generator=gen), torch.randn(5, generator=gen)]
    ours = [nn.Parameter(t.clone()) for t in init]
    theirs = [nn.Parameter(t.clone()) for t in init]
    fast = FusedAdam(ours, lr=3e-3)
    plain = torch.optim.Adam(theirs, lr=3e-3, fused=True)
    x = torch.randn(16, 7, generator=gen)

    def step(params: list[nn.Parameter], opt: Any, only_first: bool = False) -> None:
        opt.zero_grad()
        loss = ((x @ params[0]).tanh().sum(-1) ** 2).mean()
        if not only_first:
            loss = loss + (params[1] ** 3).sum()
        loss.backward()
        opt.step()

    slow_steps = []
    torch_step = fast.optimizer.step
    fast.optimizer.step = lambda: slow_steps.append(1) or torch_step()  # type: ignore[method-assign]
    for k in range(12):
        only_first = k == 7  # params[1] gets no gradient: torch's path, which skips it
        step(ours, fast, only_first)
        step(theirs, plain, only_first)
        if k == 4:  # a reload replaces the moment tensors the fast path cached
            fast.load_state_dict(copy.deepcopy(fast.state_dict()))
        if k == 9:  # as a checkpoint does: the step counters are views of one tensor here
            saved_bytes = io.BytesIO()
            torch.save(fast.state_dict(), saved_bytes)
            saved_bytes.seek(0)
            fast.load_state_dict(torch.load(saved_bytes, weights_only=True))
    # torch's own step ran for the first step, after each reload and for the missing gradient
    # only: the other 8 took the lean path.
    assert len(slow_steps) == 4
    for a, b in zip(ours, theirs, strict=True):
        assert torch.equal(a, b)
    assert fast.state_dict()["state"][1]["step"].item() == 11.0  # one step was skipped
    assert torch.equal(
        fast.state_dict()["state"][0]["exp_avg_sq"], plain.state_dict()["state"][0]["exp_avg_sq"]
    )
    # A reload with another learning rate: the lean path must read the new group.
    for opt in (fast, plain):
        saved = copy.deepcopy(opt.state_dict())
        saved["param_groups"][0]["lr"] = 0.05
        opt.load_state_dict(saved)
    for _ in range(4):
        step(ours, fast)
        step(theirs, plain)
    for a, b in zip(ours, theirs, strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="one plain Adam group"):
        fast.optimizer.param_groups[0]["amsgrad"] = True
        step(ours, fast)
