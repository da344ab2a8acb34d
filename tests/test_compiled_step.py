"""The vector env's torch.compile kernel against its numpy kernel (same semantics)."""

import shutil
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import cmpo  # noqa: F401  (registers the env)
from cmpo.control.gains import GainRanges
from cmpo.envs import ENV_ID
from cmpo.envs.compiled_step import joint_disturbance_int64
from cmpo.envs.disturbance import joint_disturbance
from cmpo.envs.vector_env import ManipulatorTrackingVectorEnv

# Raised inside torch's compiler stack while it builds the kernel, not by cmpo.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script_method` is deprecated")

needs_compiler = pytest.mark.skipif(
    not any(shutil.which(c) for c in ("g++", "clang++", "c++")),
    reason="torch.compile's CPU backend (Inductor) needs a C++ compiler",
)


def test_int64_disturbance_equals_the_uint64_one_bit_for_bit():
    rng = np.random.default_rng(0)
    key = rng.integers(0, 2**64, 5000, dtype=np.uint64)
    key[:3] = [0, 2**63, 2**64 - 1]  # both ends and the sign bit
    step = rng.integers(0, 10**6, 5000).astype(np.uint64)
    for joint, prob, bound in ((0, 0.75, 2.0), (1, 0.3, 5.0), (1, 1.0, 1.0)):
        want = joint_disturbance(key, step, joint, prob, bound)
        got = joint_disturbance_int64(
            torch.from_numpy(key.view(np.int64)),
            torch.from_numpy(step.view(np.int64)),
            joint,
            prob,
            bound,
        )
        np.testing.assert_array_equal(got.numpy(), want)
        assert 0 < np.mean(want != 0) <= prob + 0.05


def _run(envs, actions, seed):
    obs, _ = envs.reset(seed=seed)
    out = [obs]
    for a in actions:
        out.append(envs.step(a))
    return out


@needs_compiler
def test_compiled_kernel_equals_numpy_kernel_with_autoreset_and_divergence():
    num, seed = 37, 3  # not a multiple of the kernel's vector width: the tail runs too
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (160, num, 6)).astype(np.float32)
    actions[:, :12] = rng.uniform(-1, -0.8, (160, 12, 6))  # gentle gains: these arms truncate
    overrides = {"duration": 0.5, "velocity_limit": 3.0, "disturbance_prob": 0.5}
    runs = {
        kernel: _run(
            gym.make_vec(
                ENV_ID,
                num_envs=num,
                vectorization_mode="vector_entry_point",
                kernel=kernel,
                **overrides,
            ),
            actions,
            seed,
        )
        for kernel in ("numpy", "compiled")
    }
    ref, got = runs["numpy"], runs["compiled"]
    np.testing.assert_array_equal(got[0], ref[0])
    n_term = n_trunc = 0
    for (o, r, term, trunc, info), (o2, r2, term2, trunc2, info2) in zip(
        ref[1:], got[1:], strict=True
    ):
        assert o2.dtype == np.float32 and o2.shape == (num, 8) and o2.flags.c_contiguous
        # torch's vectorised sin/cos and numpy's tan-based pair differ in the last bits.
        np.testing.assert_allclose(o2, o, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(r2, r, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(term2, term)
        np.testing.assert_array_equal(trunc2, trunc)
        assert info2.keys() == info.keys()
        for key, value in info.items():
            if value.dtype == bool:
                np.testing.assert_array_equal(info2[key], value, err_msg=key)
            else:
                np.testing.assert_allclose(info2[key], value, rtol=1e-6, atol=1e-6, err_msg=key)
        np.testing.assert_array_equal(info2["disturbance"], info["disturbance"])
        n_term += term.sum()
        n_trunc += trunc.sum()
    assert n_term > 0 and n_trunc > 0


@needs_compiler
@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the 1e300 limit
def test_compiled_kernel_blown_up_arms_errors_and_info_ownership():
    # Derivative gains far past the loop's stability limit, no saturation and no velocity
    # limit: the state itself overflows (the non-finite path, not just `|q̇|` too large).
    ranges = GainRanges(kd=((2000.0, 4000.0), (2000.0, 4000.0)))
    config = {"gains": ranges, "tau_min": -1e9, "tau_max": 1e9, "velocity_limit": 1e300}
    envs = ManipulatorTrackingVectorEnv(3, kernel="compiled", **config)
    ref = ManipulatorTrackingVectorEnv(3, kernel="numpy", **config)
    actions = np.ones((3, 6))
    actions[0] = -1.0
    for env in (envs, ref):
        env.reset(seed=0)
        for _ in range(500):
            o, r, term, _, info = env.step(actions)
            # (The observation's velocity clip is the configured 1e300: inf in float32.)
            assert np.all(np.isfinite(o[:, [0, 1, 2, 3, 6, 7]]))
            assert all(np.all(np.isfinite(v)) for v in info.values())
            if term.any():
                break
        assert term[1:].all(), term  # the arms at the largest Kd blow up (arm 0 may not)
        assert info["diverged"][term].all() and np.all(r[term] == -1.0)
        assert np.all(np.abs(info["error"][term]) < 1e300)  # the last finite state's error
    # Until the blow-up amplifies the kernels' last-bit differences, they agree.
    envs.reset(seed=0)
    ref.reset(seed=0)
    for _ in range(2):
        np.testing.assert_allclose(envs.step(actions)[0], ref.step(actions)[0], rtol=1e-6)
    # The info's arrays are the caller's: writing to them leaves the env's state alone.
    envs.reset(seed=0)
    ref.reset(seed=0)
    _, _, _, _, info = envs.step(actions)
    ref.step(actions)
    info["error"][:] = 1e6
    np.testing.assert_allclose(envs.step(actions)[0], ref.step(actions)[0], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match=r"nan at index"):
        envs.step(np.full((3, 6), np.nan))
    with pytest.raises(ValueError, match=r"1\.5 at index"):
        envs.step(np.full((3, 6), 1.5))


def test_unknown_kernel_is_rejected():
    with pytest.raises(ValueError, match=r"kernel='jax'.*'numpy', 'compiled'"):
        ManipulatorTrackingVectorEnv(2, kernel="jax")


@needs_compiler
def test_compiled_kernel_takes_int_bounds_and_read_only_actions():
    # A config may hold ints (e.g. from `--override env.tau_max=60`) or numpy scalars.
    config = {"tau_min": -60, "tau_max": np.int64(60), "velocity_weight": ((0.01, 0), (0, 0.01))}
    envs = ManipulatorTrackingVectorEnv(5, kernel="compiled", **config)
    ref = ManipulatorTrackingVectorEnv(5, kernel="numpy", **config)
    actions = np.random.default_rng(0).uniform(-1, 1, (5, 6))
    actions.setflags(write=False)
    envs.reset(seed=1)
    ref.reset(seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch warns on a non-writable array: not ours to see
        for _ in range(20):
            o, r, *_ = envs.step(actions)
            o2, r2, *_ = ref.step(actions)
            np.testing.assert_allclose(o, o2, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(r, r2, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kernel", ["numpy", pytest.param("compiled", marks=needs_compiler)])
def test_vector_env_pickles_mid_episode_and_continues_identically(kernel):
    # A compiled kernel cannot be pickled; the env pickles its arguments and rebuilds it
    # (what a process pool or Ray does with an env it is handed).
    import pickle

    config = {"tau_min": -60, "tau_max": np.int64(60), "velocity_weight": ((0.01, 0), (0, 0.01))}
    envs = ManipulatorTrackingVectorEnv(5, kernel=kernel, **config)
    actions = np.random.default_rng(0).uniform(-1, 1, (5, 6))
    envs.reset(seed=3)
    for _ in range(5):
        envs.step(actions)
    clone = pickle.loads(pickle.dumps(envs))
    assert clone.kernel == kernel and clone is not envs
    for _ in range(20):
        o, r, term, trunc, _ = envs.step(actions)
        o2, r2, term2, trunc2, _ = clone.step(actions)
        np.testing.assert_array_equal(o, o2)
        np.testing.assert_array_equal(r, r2)
        np.testing.assert_array_equal(term | trunc, term2 | trunc2)


@needs_compiler
@pytest.mark.parametrize("integral", ["trapezoid", "bumpless"])
def test_compiled_kernel_observes_the_integral_as_the_numpy_kernel(integral):
    rng = np.random.default_rng(2)
    actions = rng.uniform(-0.5, 0.5, (40, 5, 6)).astype(np.float32)
    runs = {
        kernel: _run(
            gym.make_vec(
                ENV_ID,
                num_envs=5,
                vectorization_mode="vector_entry_point",
                kernel=kernel,
                duration=0.3,
                observe_integral=True,
                integral=integral,
            ),
            actions,
            0,
        )
        for kernel in ("numpy", "compiled")
    }
    for ref, got in zip(runs["numpy"][1:], runs["compiled"][1:], strict=True):
        assert got[0].shape == (5, 10)
        np.testing.assert_allclose(got[0], ref[0], rtol=1e-6, atol=1e-7)
    assert np.any(runs["compiled"][-1][0][:, 8:] != 0)


@needs_compiler
def test_compiled_kernel_gives_the_tailed_reward_of_the_numpy_kernel():
    actions = np.random.default_rng(1).uniform(-0.5, 0.5, (30, 4, 6)).astype(np.float32)
    rewards = {}
    for kernel in ("numpy", "compiled"):
        env = gym.make_vec(
            ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", kernel=kernel,
            duration=0.3, sigma=0.02, varsigma=100.0, reward_tail=0.2,
        )  # fmt: skip
        env.reset(seed=5)
        rewards[kernel] = np.array([env.step(a)[1] for a in actions])
    np.testing.assert_allclose(rewards["compiled"], rewards["numpy"], rtol=1e-6, atol=1e-7)
    assert np.ptp(rewards["numpy"]) > 0
