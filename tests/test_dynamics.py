"""The arm's dynamics against an independent symbolic derivation and physical identities."""

import dataclasses

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from cmpo.envs.dynamics import ArmParams, TwoLinkArm, model_error
from cmpo.envs.presets import VARIANTS, arm_params


def lagrangian_model(params: ArmParams):
    """M, C (Christoffel), G of the planar 2-link arm derived from its Lagrangian with sympy.

    Angles from the horizontal; link i's centre of mass at lc_i along the link; a point
    payload at the tip. Independent of the lumped p-form used by the library.
    """
    q1, q2, v1, v2 = sp.symbols("q1 q2 v1 v2", real=True)
    q, v = sp.Matrix([q1, q2]), sp.Matrix([v1, v2])
    P = params
    pos1 = sp.Matrix([P.lc1 * sp.cos(q1), P.lc1 * sp.sin(q1)])
    elbow = sp.Matrix([P.l1 * sp.cos(q1), P.l1 * sp.sin(q1)])
    pos2 = elbow + sp.Matrix([P.lc2 * sp.cos(q1 + q2), P.lc2 * sp.sin(q1 + q2)])
    tip = elbow + sp.Matrix([P.l2 * sp.cos(q1 + q2), P.l2 * sp.sin(q1 + q2)])

    def speed2(pos):
        vel = pos.jacobian(q) * v
        return (vel.T * vel)[0]

    kinetic = (
        sp.Rational(1, 2) * P.m1 * speed2(pos1)
        + sp.Rational(1, 2) * P.I1 * v1**2
        + sp.Rational(1, 2) * P.m2 * speed2(pos2)
        + sp.Rational(1, 2) * P.I2 * (v1 + v2) ** 2
        + sp.Rational(1, 2) * P.payload * speed2(tip)
    )
    potential = P.g * (P.m1 * pos1[1] + P.m2 * pos2[1] + P.payload * tip[1])
    M = sp.simplify(sp.hessian(kinetic, v))
    C = sp.zeros(2, 2)
    for k in range(2):
        for j in range(2):
            C[k, j] = sum(
                sp.Rational(1, 2)
                * (sp.diff(M[k, j], q[i]) + sp.diff(M[k, i], q[j]) - sp.diff(M[i, j], q[k]))
                * v[i]
                for i in range(2)
            )
    G = sp.Matrix([sp.diff(potential, qi) for qi in q])
    args = (q1, q2, v1, v2)
    return (
        sp.lambdify(args, M, "numpy"),
        sp.lambdify(args, C, "numpy"),
        sp.lambdify(args, G, "numpy"),
        sp.lambdify(args, potential, "numpy"),
    )


def random_states(rng, n=20):
    return rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-5, 5, (n, 2))


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_matches_symbolic_derivation(variant):
    params = arm_params(variant)
    arm = TwoLinkArm(params)
    M_f, C_f, G_f, V_f = lagrangian_model(params)
    q, qd = random_states(np.random.default_rng(0))
    for qi, vi in zip(q, qd, strict=True):
        args = (*qi, *vi)
        np.testing.assert_allclose(arm.mass_matrix(qi), np.array(M_f(*args), float), atol=1e-12)
        np.testing.assert_allclose(arm.coriolis(qi, vi), np.array(C_f(*args), float), atol=1e-12)
        np.testing.assert_allclose(arm.gravity(qi), np.array(G_f(*args), float).ravel(), atol=1e-12)
        np.testing.assert_allclose(arm.potential(qi), float(V_f(*args)), atol=1e-12)


def test_p_form_of_the_variants_matches_spec():
    expected = {
        "basic": (2.9, 0.76, 0.87, 3.04, 0.87),
        "small-change": (3.335, 0.874, 1.0005, 3.496, 1.0005),
        "large-change": (3.65, 1.51, 1.62, 3.79, 1.62),
    }
    for variant, p in expected.items():
        np.testing.assert_allclose(arm_params(variant).p(), p, rtol=1e-12)


def test_mass_matrix_symmetric_positive_definite_batched():
    arm = TwoLinkArm(arm_params("large-change"))
    q, _ = random_states(np.random.default_rng(1), 500)
    M = arm.mass_matrix(q.reshape(25, 20, 2))
    assert M.shape == (25, 20, 2, 2)
    np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_mdot_minus_2c_is_skew_symmetric():
    arm = TwoLinkArm(arm_params("basic"))
    q, qd = random_states(np.random.default_rng(2))
    h = 1e-6
    mdot = (arm.mass_matrix(q + h * qd) - arm.mass_matrix(q - h * qd)) / (2 * h)
    n = mdot - 2 * arm.coriolis(q, qd)
    np.testing.assert_allclose(n, -np.swapaxes(n, -1, -2), atol=1e-7)
    assert np.abs(n).max() > 1e-2  # not trivially zero


def test_gravity_is_gradient_of_potential():
    arm = TwoLinkArm(arm_params("large-change"))
    q, _ = random_states(np.random.default_rng(3))
    h = 1e-6
    grad = np.stack(
        [(arm.potential(q + h * e) - arm.potential(q - h * e)) / (2 * h) for e in np.eye(2)],
        axis=-1,
    )
    np.testing.assert_allclose(arm.gravity(q), grad, atol=1e-6)


def test_forward_dynamics_solves_equation_of_motion():
    arm = TwoLinkArm(arm_params("basic"))
    q, qd = random_states(np.random.default_rng(4))
    tau = np.random.default_rng(5).uniform(-60, 60, q.shape)
    qdd = arm.forward_dynamics(q, qd, tau)
    lhs = np.einsum("nij,nj->ni", arm.mass_matrix(q), qdd)
    lhs += np.einsum("nij,nj->ni", arm.coriolis(q, qd), qd) + arm.gravity(q)
    np.testing.assert_allclose(lhs, tau, atol=1e-9)


def test_energy_conserved_without_input():
    arm = TwoLinkArm(arm_params("basic"))
    q, qd = np.array([[-0.5, -0.5], [1.0, 2.0]]), np.array([[0.0, 0.0], [1.5, -3.0]])
    e0 = arm.energy(q, qd)
    zero = np.zeros_like(q)
    energies = []
    for _ in range(1000):  # 10 s
        q, qd = arm.step(q, qd, zero, 0.01)
        energies.append(arm.energy(q, qd))
    drift = np.abs(np.array(energies) - e0).max(axis=0)
    assert np.all(drift < 1e-3 * np.maximum(1.0, np.abs(e0))), drift
    assert np.ptp(np.array(energies)[:, 1]) < 1e-3 * max(1.0, abs(e0[1]))


def test_work_energy_identity_on_closed_loop_with_disturbance(basic_env_factory):
    env = basic_env_factory(duration=10.0)
    arm = TwoLinkArm(env.config.arm)
    env.reset(seed=3)
    action = np.full(6, -0.2, dtype=np.float32)
    worst, work_total = 0.0, 0.0
    for _ in range(1000):
        s = env._state
        q0, v0 = np.array([s.q1, s.q2]), np.array([s.qd1, s.qd2])
        _, _, term, trunc, info = env.step(action)
        s = env._state
        q1, v1 = np.array([s.q1, s.q2]), np.array([s.qd1, s.qd2])
        de = arm.energy(q1, v1) - arm.energy(q0, v0)
        work = float((info["torque"] + info["disturbance"]) @ (q1 - q0))
        worst = max(worst, abs(de - work))
        work_total += abs(work)
        if term or trunc:
            break
    assert worst < 1e-5, worst
    assert work_total > 10.0  # the identity was exercised on real work


def test_rk4_matches_tight_reference_on_closed_loop():
    """Integrate the same closed loop (PID, saturation, disturbance) with solve_ivp."""
    from cmpo.envs.closed_loop import SCALAR_OPS, pid_command
    from cmpo.envs.disturbance import joint_disturbance
    from cmpo.envs.tracking_env import ManipulatorTrackingEnv

    env = ManipulatorTrackingEnv(duration=10.0)
    arm = TwoLinkArm(env.config.arm)
    env.reset(seed=7)
    gains = (400.0, 200.0, 100.0, 50.0, 60.0, 15.0)
    action = np.array(
        [
            (np.log(g / lo) / np.log(hi / lo)) * 2 - 1
            for g, lo, hi in zip(gains, env.config.gains.low, env.config.gains.high, strict=True)
        ]
    )
    c = env._c
    # Reference: its own state, its own PID, the same disturbance draws, scipy's integrator.
    ref = env._state
    x = np.array([ref.q1, ref.q2, ref.qd1, ref.qd2])
    table = env._desired
    worst = 0.0

    def rhs(_t, y, u):
        return np.concatenate([y[2:], arm.forward_dynamics(y[:2], y[2:], u)])

    for k in range(1000):
        env.step(action.astype(np.float32))
        tau_u1, tau_u2, i1, i2, *_ = pid_command(c, ref, env_gains(env, action), SCALAR_OPS)
        tau = np.clip([tau_u1, tau_u2], c.tau_min, c.tau_max)
        d = [joint_disturbance(ref.key, k, j, c.prob, c.bound) for j in (0, 1)]
        sol = solve_ivp(rhs, (0, c.dt), x, args=(tau + d,), rtol=1e-11, atol=1e-12)
        x = sol.y[:, -1]
        qd_1, qd_2, vd_1, vd_2 = table[k + 1]
        ref = ref._replace(
            q1=x[0],
            q2=x[1],
            qd1=x[2],
            qd2=x[3],
            integral1=i1,
            integral2=i2,
            e_prev1=ref.e1,
            e_prev2=ref.e2,
            e1=qd_1 - x[0],
            e2=qd_2 - x[1],
            ed1=vd_1 - x[2],
            ed2=vd_2 - x[3],
            step=k + 1,
        )
        s = env._state
        worst = max(worst, abs(s.q1 - x[0]), abs(s.q2 - x[1]))
    # Issue 2 asks < 1e-4 rad; RK4 measures ~1e-6 here, and a second-order step would not
    # pass 1e-5.
    assert worst < 1e-5, worst


def env_gains(env, action):
    lo, hi = env.config.gains.low, env.config.gains.high
    a = np.asarray(action, dtype=np.float32).astype(np.float64)
    return tuple(lo * (hi / lo) ** ((a + 1) / 2))


def test_model_error_perturbs_physical_parameters_only():
    base = arm_params("basic")
    wrong = model_error(base, 0.2)
    assert wrong.m1 == pytest.approx(base.m1 * 1.2)
    assert wrong.I2 == pytest.approx(base.I2 * 1.2)
    assert (wrong.l1, wrong.lc2) == (base.l1, base.lc2)
    mixed = model_error(base, 0.5, signs=[1, -1, 1, -1, 1])
    assert mixed.m2 == pytest.approx(base.m2 * 0.5)
    assert np.all(np.linalg.eigvalsh(TwoLinkArm(mixed).mass_matrix(np.zeros(2))) > 0)
    with pytest.raises(ValueError, match="model error"):
        model_error(base, -1.0)
    with pytest.raises(ValueError, match="signs"):
        model_error(base, 0.1, signs=[1, 2, 1, 1, 1])


def test_bad_parameters_and_step_are_rejected():
    with pytest.raises(ValueError, match="m1"):
        dataclasses.replace(arm_params("basic"), m1=-1.0)
    with pytest.raises(ValueError, match=r"ArmParams\.m1=True: expected a finite number"):
        dataclasses.replace(arm_params("basic"), m1=True)
    with pytest.raises(ValueError, match="unknown variant 'huge'"):
        arm_params("huge")
    arm = TwoLinkArm(arm_params("basic"))
    with pytest.raises(ValueError, match=r"dt=-0\.01"):
        arm.step(np.zeros(2), np.zeros(2), np.zeros(2), -0.01)
    with pytest.raises(ValueError, match="shape"):
        arm.mass_matrix(np.zeros(3))
