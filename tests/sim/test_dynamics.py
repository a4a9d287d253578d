"""Pinocchio dynamics against the closed-form Euler-Lagrange equations (sim/equations.py, with C
and g derived in sim/lagrange.py), the scaling law against URDFs generated at each scale, falling
under gravity, energy conservation, the batched step and the integrators."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import SCALES, SPEC_G, SPEC_L, rel_err, spec_fingertip
from scipy.integrate import solve_ivp

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.model import urdf
from finger_rl.sim import dynamics as dy
from finger_rl.sim import lagrange as lg
from finger_rl.sim.batched import BatchedDynamics
from finger_rl.sim.integrators import CONTROL_DT, DEFAULT_INTEGRATOR, IntegratorError, parse_integrator

SOURCES = ("paper", "mesh")
REL = 1e-9


def random_states(rng, n):
    """Half inside the joint range, half anywhere in [-2 pi, 2 pi]^3 (nearly all outside)."""
    inside = rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (n // 2, 3))
    anywhere = rng.uniform(-2 * math.pi, 2 * math.pi, (n - n // 2, 3))
    q = np.vstack([inside, anywhere])
    v = rng.uniform(-30.0, 30.0, (n, 3))
    tau = rng.uniform(-0.1, 0.1, (n, 3))
    return q, v, tau


def zero_gravity(dyn: dy.FingerDynamics) -> dy.FingerDynamics:
    """Give `dyn` its own copy of the (cached, shared) model with gravity off."""
    model = pin.Model(dyn.model)
    model.gravity.linear = np.zeros(3)
    dyn.set_model(model)
    return dyn


def model_at_scale(finger, inertia):
    """A Pinocchio model built directly from the URDF generated at the finger's scale."""
    model = pin.buildModelFromXML(urdf.urdf_string(finger, inertia, mesh_prefix=None))
    model.gravity.linear = np.array([0.0, -SPEC_G, 0.0])
    return model


# -- Pinocchio against the closed-form equations and their derivation ------------------------------
@pytest.mark.parametrize("source", SOURCES)
@pytest.mark.parametrize("s", SCALES)
def test_pinocchio_matches_lagrange(source, s, rng):
    finger = fg.paper_finger(s)
    dyn = dy.FingerDynamics(finger, source)
    params = lg.ChainParameters.of(finger, source)
    # the chain parameters are the ones SPEC states, for the paper source
    if source == "paper":
        np.testing.assert_allclose(params.l, SPEC_L * s, rtol=1e-15)
    q, v, tau = random_states(rng, 1000)
    worst = {"M": 0.0, "bias": 0.0, "qdd": 0.0, "g": 0.0}
    for qi, vi, ti in zip(q, v, tau, strict=True):
        m_ref = lg.mass_matrix(qi, params)
        worst["M"] = max(worst["M"], rel_err(dyn.mass_matrix(qi), m_ref))
        worst["bias"] = max(worst["bias"], rel_err(dyn.bias(qi, vi), lg.bias(qi, vi, params)))
        worst["qdd"] = max(
            worst["qdd"], rel_err(dyn.aba(qi, vi, ti), lg.forward_dynamics(qi, vi, ti, params))
        )
        worst["g"] = max(worst["g"], rel_err(dyn.gravity(qi), lg.gravity_vector(qi, params)))
    assert max(worst.values()) < REL, worst


def test_christoffel_symbols_are_consistent(rng):
    """The partials differentiated from equations.mass_entries equal finite differences of
    Pinocchio's D, and dD/dt - 2C is skew-symmetric (the Christoffel form's defining property)."""
    finger = fg.paper_finger(1.1)
    dyn = dy.FingerDynamics(finger, "mesh")
    params = lg.ChainParameters.of(finger, "mesh")
    h = 1e-6
    for _ in range(50):
        q = rng.uniform(-3, 3, 3)
        v = rng.uniform(-10, 10, 3)
        dd = lg.mass_matrix_partials(q, params)
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            fd = (dyn.mass_matrix(q + e) - dyn.mass_matrix(q - e)) / (2 * h)
            np.testing.assert_allclose(dd[k], fd, rtol=0, atol=1e-7 * np.abs(dyn.mass_matrix(q)).max())
        d_dot = np.einsum("kij,k->ij", dd, v)
        n = d_dot - 2 * lg.coriolis_matrix(q, v, params)
        np.testing.assert_allclose(n, -n.T, rtol=0, atol=1e-12 * np.abs(d_dot).max())
        # g = dP/dq, P from the COM heights (energy at zero velocity)
        g_fd = np.array(
            [
                (dyn.energy(q + e, np.zeros(3)) - dyn.energy(q - e, np.zeros(3))) / (2 * h)
                for e in np.eye(3) * h
            ]
        )
        np.testing.assert_allclose(
            lg.gravity_vector(q, params),
            g_fd,
            rtol=0,
            atol=1e-7 * np.abs(lg.gravity_vector(q, params)).max() + 1e-12,
        )


@pytest.mark.parametrize("source", SOURCES)
def test_aba_matches_crba_and_rnea(source, rng):
    for s in (0.5, 1.0, 1.7):
        dyn = dy.FingerDynamics(fg.paper_finger(s), source)
        q, v, tau = random_states(rng, 200)
        for qi, vi, ti in zip(q, v, tau, strict=True):
            qdd = dyn.aba(qi, vi, ti)
            expected = np.linalg.solve(dyn.mass_matrix(qi), ti - dyn.bias(qi, vi))
            assert rel_err(qdd, expected) < REL
            assert rel_err(dyn.rnea(qi, vi, qdd), ti) < REL
            # rnea is linear in qdd with slope D
            a = rng.normal(size=3)
            assert rel_err(dyn.rnea(qi, vi, a) - dyn.bias(qi, vi), dyn.mass_matrix(qi) @ a) < REL


# -- the scaling law against URDFs generated at scale s --------------------------------------------
@pytest.mark.parametrize("source", SOURCES)
@pytest.mark.parametrize("s", [0.5, 0.9, 1.1, 1.25, 2.0])
def test_scaling_law_matches_urdf_at_scale(source, s, rng):
    finger = fg.paper_finger(s)
    dyn = dy.FingerDynamics(finger, source)
    model = model_at_scale(finger, source)
    data = model.createData()
    tip = model.getFrameId(urdf.FINGERTIP_FRAME)
    q, v, tau = random_states(rng, 200)
    for qi, vi, ti in zip(q, v, tau, strict=True):
        assert rel_err(dyn.mass_matrix(qi), pin.crba(model, data, qi)) < REL
        assert rel_err(dyn.bias(qi, vi), pin.rnea(model, data, qi, vi, np.zeros(3))) < REL
        assert rel_err(dyn.aba(qi, vi, ti), pin.aba(model, data, qi, vi, ti)) < REL
        assert rel_err(dyn.gravity(qi), pin.computeGeneralizedGravity(model, data, qi)) < REL
        pin.framesForwardKinematics(model, data, qi)
        np.testing.assert_allclose(dyn.fingertip(qi), data.oMf[tip].translation[:2], rtol=0, atol=1e-12 * s)
    # and a full control step of the scaled unit model equals integrating the scale-s model
    q0, v0, t0 = q[0], v[0] * 0.1, tau[0]
    k = 5
    h = CONTROL_DT / k
    qq, vv = q0.copy(), v0.copy()
    for _ in range(k):  # classical RK4 on the direct model

        def f(x, y):
            return pin.aba(model, data, x, y, t0)

        a1 = f(qq, vv)
        a2 = f(qq + h / 2 * vv, vv + h / 2 * a1)
        a3 = f(qq + h / 2 * (vv + h / 2 * a1), vv + h / 2 * a2)
        a4 = f(qq + h * (vv + h / 2 * a2), vv + h * a3)
        qq, vv = (
            qq + h / 6 * (vv + 2 * (vv + h / 2 * a1) + 2 * (vv + h / 2 * a2) + (vv + h * a3)),
            vv + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4),
        )
    q1, v1 = dy.FingerDynamics(finger, source, integrator="rk4-5").step(q0, v0, t0)
    np.testing.assert_allclose(q1, qq, rtol=0, atol=1e-12)
    assert rel_err(v1, vv) < REL


# -- kinematics ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("s", SCALES)
def test_fingertip_rest_end_and_closed_form(s, rng):
    dyn = dy.FingerDynamics(fg.paper_finger(s))
    np.testing.assert_allclose(dyn.fingertip([math.pi / 2, 0, 0]), np.array([0.0, 95.4e-3]) * s, atol=1e-12)
    np.testing.assert_allclose(
        dyn.fingertip([math.pi, math.pi / 2, math.pi / 2]), np.array([-20.8e-3, -25.6e-3]) * s, atol=1e-12
    )
    for q in rng.uniform(-2 * math.pi, 2 * math.pi, (100, 3)):
        np.testing.assert_allclose(dyn.fingertip(q), spec_fingertip(q, SPEC_L * s), rtol=0, atol=1e-14)
        np.testing.assert_allclose(dyn.fingertip(q), fg.fingertip(q, dyn.lengths), rtol=0, atol=1e-14)


# -- physics: falling, energy ------------------------------------------------------------------------------
@pytest.mark.parametrize("tilt", [0.1, -0.1])
def test_released_tilted_finger_falls_with_gravity(tilt):
    """Released at rest tilted past vertical, the chain falls to the side it leans to: tilted
    toward -x (theta1 = pi/2 + 0.1) theta1 grows; toward +x it shrinks. Its potential energy
    (COM height) drops, and the initial acceleration is -D^-1 g."""
    finger = fg.paper_finger(1.0)
    dyn = dy.FingerDynamics(finger)
    params = lg.ChainParameters.of(finger, "paper")
    q = np.array([math.pi / 2 + tilt, 0.0, 0.0])
    v = np.zeros(3)
    qdd0 = dyn.aba(q, v, np.zeros(3))
    assert rel_err(qdd0, -np.linalg.solve(lg.mass_matrix(q, params), lg.gravity_vector(q, params))) < REL
    assert np.sign(qdd0[0]) == np.sign(tilt)
    e0 = dyn.energy(q, v)
    y0 = dyn.fingertip(q)[1]
    for _ in range(50):  # 50 ms
        q, v = dyn.step(q, v, np.zeros(3))
    assert np.sign(q[0] - (math.pi / 2 + tilt)) == np.sign(tilt)
    assert abs(q[0] - (math.pi / 2 + tilt)) > 1e-3
    assert dyn.fingertip(q)[1] < y0
    kinetic = dyn.energy(q, v, gravity=False)
    assert kinetic > 0
    assert dyn.energy(q, v) == pytest.approx(e0, rel=1e-8)  # it converted height into speed


def test_rest_is_an_equilibrium():
    dyn = dy.FingerDynamics()
    qdd = dyn.aba(fg.REST, np.zeros(3), np.zeros(3))
    # g(rest) = 9.81 * cos(pi/2) * ... ~ 1e-17 N m; qdd is that over D
    assert np.abs(qdd).max() < 1e-9


@pytest.mark.parametrize("s", [1.0, 1.25])
def test_energy_conserved_without_gravity(s):
    dyn = zero_gravity(dy.FingerDynamics(fg.paper_finger(s)))
    assert dyn.integrator == DEFAULT_INTEGRATOR
    assert np.all(dyn.gravity(np.array([2.0, 0.3, 0.2])) == 0)
    q, v = np.array([2.0, 0.4, 0.3]), np.array([3.0, -5.0, 8.0])
    e0 = dyn.energy(q, v, gravity=False)
    energies = []
    for _ in range(1000):  # 1 s
        q, v = dyn.step(q, v, np.zeros(3))
        energies.append(dyn.energy(q, v, gravity=False))
    drift = np.abs(np.array(energies) / e0 - 1).max()
    assert drift < 1e-8
    assert np.abs(q - [2.0, 0.4, 0.3]).max() > 1.0  # it did move a lot


def test_energy_conserved_with_gravity():
    """With gravity on the chain falls and whirls (up to ~300 rad/s at the distal joint); the
    total energy still drifts by less than 1e-6 of the largest kinetic energy reached. This
    checks the dynamics, so it uses rk4-5; the default's energy test is the gravity-free one."""
    dyn = dy.FingerDynamics(integrator="rk4-5")
    q, v = np.array([2.0, 0.4, 0.3]), np.array([3.0, -5.0, 8.0])
    e0 = dyn.energy(q, v)
    worst, kinetic = 0.0, 0.0
    for _ in range(1000):
        q, v = dyn.step(q, v, np.zeros(3))
        worst = max(worst, abs(dyn.energy(q, v) - e0))
        kinetic = max(kinetic, dyn.energy(q, v, gravity=False))
    assert kinetic > 1e-2  # it fell: ~0.02 J of 0.027 kg falling by ~8 cm
    assert worst < 1e-6 * kinetic


def test_damping_dissipates_and_stiffness_stores():
    """With damping b, dE/dt = -v^T b v <= 0 (gravity off); with stiffness k alone, the kinetic
    energy plus the spring energy k (q - rest)^2 / 2 is conserved."""
    q0, v0 = np.array([2.0, 0.4, 0.3]), np.array([3.0, -5.0, 8.0])
    damped = zero_gravity(dy.FingerDynamics(damping=(1e-5, 5e-6, 2e-6)))
    q, v = q0, v0
    e_prev = damped.energy(q, v, gravity=False)
    for _ in range(200):
        q, v = damped.step(q, v, np.zeros(3))
        e = damped.energy(q, v, gravity=False)
        assert e < e_prev
        e_prev = e
    assert e_prev < 0.9 * damped.energy(q0, v0, gravity=False)

    k = np.array([2e-3, 1e-3, 5e-4])
    spring = zero_gravity(dy.FingerDynamics(stiffness=k))
    q, v = q0, v0

    def total(q, v):
        return spring.energy(q, v, gravity=False) + 0.5 * k @ (q - fg.REST) ** 2

    e0 = total(q, v)
    for _ in range(300):
        q, v = spring.step(q, v, np.zeros(3))
    assert total(q, v) == pytest.approx(e0, rel=1e-8)


# -- the integrators against an independent ODE solver -------------------------------------------------------
@pytest.mark.parametrize("integrator", ["paper", DEFAULT_INTEGRATOR])
@pytest.mark.parametrize("passive", [False, True])
def test_control_step_matches_scipy_on_lagrange(integrator, passive):
    """5 control steps (torque held per step) against scipy's DOP853 at rtol 1e-12 on the
    closed-form equations at scale 1.25, with the passive torque -b v - k (q - rest)."""
    s = 1.25
    finger = fg.paper_finger(s)
    b = np.array([2e-5, 1e-5, 5e-6]) if passive else np.zeros(3)
    k = np.array([3e-3, 2e-3, 1e-3]) if passive else np.zeros(3)
    dyn = dy.FingerDynamics(finger, "paper", integrator=integrator, damping=b, stiffness=k)
    params = lg.ChainParameters.of(finger, "paper")
    q, v = np.array([1.9, 0.2, 0.5]), np.array([2.0, -1.0, 4.0])
    taus = [
        np.array([0.05, -0.02, 0.01]),
        np.array([-0.1, 0.1, -0.03]),
        np.array([0.0, 0.0, 0.0]),
        np.array([0.08, 0.05, -0.1]),
        np.array([0.02, -0.04, 0.06]),
    ]
    x = np.concatenate([q, v])
    for tau in taus:

        def f(_, y, tau=tau):
            qq, vv = y[:3], y[3:]
            return np.concatenate(
                [vv, lg.forward_dynamics(qq, vv, tau - b * vv - k * (qq - fg.REST), params)]
            )

        x = solve_ivp(f, (0, CONTROL_DT), x, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
        q, v = dyn.step(q, v, tau)
    # `paper` is converged; the default's (rk4-2) truncation error here (torques jumping by up
    # to 0.2 N m between steps, thousands of rad/s^2 at the distal joint) is ~1.7e-6 rad, ~40 nm
    # at the tip
    q_tol, v_tol = (1e-10, 1e-7) if integrator == "paper" else (5e-6, 5e-3)
    np.testing.assert_allclose(q, x[:3], rtol=0, atol=q_tol)
    np.testing.assert_allclose(v, x[3:], rtol=0, atol=v_tol)


def test_default_integrator_within_1um_of_paper_on_smooth_sequence():
    """100 steps of the computed-torque controller on the sinusoidal path, closed loop with each
    integrator: the fingertips stay within 1 um."""
    paths = {}
    for integrator in ("paper", DEFAULT_INTEGRATOR):
        dyn = dy.FingerDynamics(integrator=integrator)
        ctrl = ComputedTorqueController("sinusoidal")
        q, v = fg.REST.copy(), np.zeros(3)
        tips = []
        for _ in range(100):
            obs = np.concatenate([[1.0, 0.0], q, v])
            tau = np.clip(ctrl(obs), -1, 1) * fg.EFFORT_LIMIT
            q, v = dyn.step(q, v, tau)
            tips.append(fg.fingertip(q, dyn.lengths))
        paths[integrator] = np.array(tips)
    moved = np.linalg.norm(paths["paper"][-1] - paths["paper"][0])
    assert moved > 1e-3  # the sequence does something
    deviation = np.linalg.norm(paths["paper"] - paths[DEFAULT_INTEGRATOR], axis=1).max()
    assert deviation <= 1e-6


def test_integrator_names():
    assert parse_integrator("paper") == ("dopri5", 100)
    assert parse_integrator("rk4-5") == ("rk4", 5)
    for bad in ("rk4", "rk4-0", "rk2-3", "paper2", "", "rk4--1"):
        with pytest.raises(IntegratorError, match="unknown integrator"):
            parse_integrator(bad)
    with pytest.raises(ValueError):
        dy.FingerDynamics(integrator="bogus")


def test_passive_parameters_validated():
    for bad in ((-1.0, 0, 0), (np.nan, 0, 0), (1.0, 2.0)):
        with pytest.raises(FingerRLError, match="damping"):
            dy.FingerDynamics(damping=bad)
    with pytest.raises(FingerRLError, match="stiffness"):
        BatchedDynamics(2, stiffness=(0, -1, 0))


# -- the batched step ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("passive", [False, True])
@pytest.mark.parametrize("threads", [1, 2])
def test_batched_step_equals_single(passive, threads, rng):
    scales = np.array([0.5, 0.9, 1.0, 1.1, 1.25, 1.6, 2.0, 0.75])
    n = len(scales)
    damping = (2e-5, 1e-5, 5e-6) if passive else (0.0, 0.0, 0.0)
    stiffness = (3e-3, 2e-3, 1e-3) if passive else (0.0, 0.0, 0.0)
    batch = BatchedDynamics(n, scales=scales, damping=damping, stiffness=stiffness, threads=threads)
    singles = [dy.FingerDynamics(fg.paper_finger(s), damping=damping, stiffness=stiffness) for s in scales]
    q, v, _ = random_states(rng, n)
    v *= 0.1
    for _ in range(20):
        # torque authority scaled with the finger (s^4, as the dynamics scale): unscaled full
        # random torques spin the 0.5 finger to ~1e5 rad/s within 20 ms, past any integrator
        tau = rng.uniform(-0.1, 0.1, (n, 3)) * scales[:, None] ** 4
        np.testing.assert_allclose(
            batch.aba(q, v, tau),
            np.array([d.aba(q[i], v[i], tau[i]) for i, d in enumerate(singles)]),
            rtol=1e-12,
            atol=1e-12,
        )
        qb, vb = batch.step(q, v, tau)
        expected = [d.step(q[i], v[i], tau[i]) for i, d in enumerate(singles)]
        qs, vs = np.array([e[0] for e in expected]), np.array([e[1] for e in expected])
        assert np.abs(qb - qs).max() <= 1e-12
        assert np.abs(vb - vs).max() <= 1e-12 * max(1.0, np.abs(vs).max())
        # random full torques can spin the small fingers to huge angles, where forward kinematics
        # itself is ill-conditioned (rounding ~ 1e-16 |q|); scale the tolerance with the angles
        np.testing.assert_allclose(
            batch.fingertip(qb),
            [d.fingertip(qi) for d, qi in zip(singles, qb, strict=True)],
            rtol=0,
            atol=1e-12 * max(1.0, np.abs(qb).max()),
        )
        q, v = qb, vb
    np.testing.assert_allclose(batch.lengths, SPEC_L[None, :] * scales[:, None], rtol=1e-15)


def test_batched_paper_integrator_equals_single(rng):
    scales = np.array([0.9, 1.25])
    batch = BatchedDynamics(2, scales=scales, integrator="paper")
    singles = [dy.FingerDynamics(fg.paper_finger(s), integrator="paper") for s in scales]
    q, v, tau = random_states(rng, 2)
    qb, vb = batch.step(q, v, tau)
    for i, d in enumerate(singles):
        qs, vs = d.step(q[i], v[i], tau[i])
        assert np.abs(qb[i] - qs).max() <= 1e-12
        assert np.abs(vb[i] - vs).max() <= 1e-12 * max(1.0, np.abs(vs).max())


def test_batched_rejects_bad_scales():
    with pytest.raises(ValueError, match="scale"):
        BatchedDynamics(3, scales=[1.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="scale"):
        BatchedDynamics(2, scales=[1.0, float("nan")])


def test_set_scale_is_equivalent_to_a_new_model(rng):
    dyn = dy.FingerDynamics()
    dyn.set_scale(1.25)
    fresh = dy.FingerDynamics(fg.paper_finger(1.25))
    q, v, tau = random_states(rng, 10)
    for qi, vi, ti in zip(q, v, tau, strict=True):
        np.testing.assert_array_equal(dyn.aba(qi, vi, ti), fresh.aba(qi, vi, ti))
    assert dyn.scale == 1.25


def test_batched_fingers_with_their_own_masses_equal_single_fingers(rng):
    """37 fingers: three forest models (16, 16, 5), some nominal, the rest with their own factors."""
    n = 37
    scales = rng.uniform(0.8, 1.4, n)
    mass, inertia = rng.uniform(0.8, 1.2, (n, 3)), rng.uniform(0.7, 1.3, (n, 3))
    mass[::5], inertia[::5] = 1.0, 1.0
    batch = BatchedDynamics(n, scales=scales, damping=(2e-5, 1e-5, 5e-6))
    for i in range(n):
        batch.set_factors(i, mass[i], inertia[i])
    singles = [
        dy.FingerDynamics(fg.paper_finger(s), damping=(2e-5, 1e-5, 5e-6), mass_factors=m, inertia_factors=j)
        for s, m, j in zip(scales, mass, inertia, strict=True)
    ]
    q, v, _ = random_states(rng, n)
    v *= 0.1
    for _ in range(5):
        tau = rng.uniform(-0.05, 0.05, (n, 3)) * scales[:, None] ** 4
        qb, vb = batch.step(q, v, tau)
        expected = [d.step(q[i], v[i], tau[i]) for i, d in enumerate(singles)]
        np.testing.assert_allclose(qb, [e[0] for e in expected], rtol=0, atol=1e-12)
        np.testing.assert_allclose(vb, [e[1] for e in expected], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            batch.gravity(q), [d.gravity(q[i]) for i, d in enumerate(singles)], rtol=1e-12, atol=1e-15
        )
        q, v = qb, vb
    for i in range(n):  # back to nominal: abaInParallel again, still equal
        batch.set_factors(i, 1.0, 1.0)
    nominal = dy.FingerDynamics(fg.paper_finger(scales[3]), damping=(2e-5, 1e-5, 5e-6))
    np.testing.assert_allclose(
        batch.step(q, v, tau)[1][3], nominal.step(q[3], v[3], tau[3])[1], rtol=1e-12, atol=1e-12
    )


@pytest.mark.parametrize("integrator", ["rk4-2", "rk4-3"])
@pytest.mark.parametrize("passive", [False, True])
def test_lean_step_equals_the_generic_numpy_step(integrator, passive, rng):
    """The plain-float step against control_step on arrays: the same numbers."""
    kwargs = dict(damping="physiological", stiffness="physiological") if passive else {}
    for s in (0.5, 1.0, 1.37):
        dyn = dy.FingerDynamics(
            fg.paper_finger(s), integrator=integrator, mass_factors=(1, 1.1, 0.9), **kwargs
        )
        q, v, _ = random_states(rng, 20)
        for qi, vi, tau in zip(q, v, rng.uniform(-0.1, 0.1, (20, 3)), strict=True):
            lean, generic = dyn.step(qi, vi, tau), dyn.generic_step(qi, vi, tau)
            np.testing.assert_allclose(lean[0], generic[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(lean[1], generic[1], rtol=1e-12, atol=1e-12)
