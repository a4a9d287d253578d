"""The batched env's closed-form backend (backend="lagrange", lagrange.BatchedChain) against
Pinocchio's ABA: per call on random states and on fingers with their own masses, over closed-loop
episodes of the vector env, and its refusals."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim import lagrange as lg
from finger_rl.sim.batched import BatchedDynamics
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

N = 200


def _states(rng, n):
    q = np.vstack(
        [
            rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (n // 2, 3)),
            rng.uniform(-2 * math.pi, 2 * math.pi, (n - n // 2, 3)),
        ]
    )
    return q, rng.uniform(-30.0, 30.0, (n, 3)), rng.uniform(-0.1, 0.1, (n, 3))


def _pin_rows(model, q, v, tau):
    data = model.createData()
    return np.array([pin.aba(model, data, *row) for row in zip(q, v, tau, strict=True)])


def _rel(a, b):
    return np.max(np.abs(a - b) / (np.abs(b) + 1e-6 * np.max(np.abs(b))))


@pytest.mark.parametrize("inertia", ["paper", "mesh"])
def test_one_call_equals_aba_on_random_states(inertia, rng):
    model, _ = dy.load_model(fg.PAPER_FINGER, inertia)
    chain = lg.BatchedChain.from_model(model, N)
    q, v, tau = _states(rng, N)
    assert _rel(chain.forward_dynamics(q, v, tau), _pin_rows(model, q, v, tau)) < 1e-12
    data = model.createData()
    gravity = np.array([pin.computeGeneralizedGravity(model, data, row) for row in q])
    np.testing.assert_allclose(chain.gravity_vector(q), gravity, rtol=1e-12, atol=1e-15)


def test_own_masses_equal_aba_on_the_varied_models(rng):
    """Each finger's factors as dynamics.varied_model applies them, one Pinocchio model per finger."""
    model, _ = dy.load_model(fg.PAPER_FINGER, None)
    n = 12
    chain = lg.BatchedChain.from_model(model, n)
    mass, inertia = rng.uniform(0.5, 2.0, (n, 3)), rng.uniform(0.5, 2.0, (n, 3))
    for i in range(n):
        chain.set_factors(mass[i], inertia[i], rows=i)
    q, v, tau = _states(rng, n)
    expected = np.array(
        [
            _pin_rows(
                dy.varied_model(model, mass[i], inertia[i]), q[i : i + 1], v[i : i + 1], tau[i : i + 1]
            )[0]
            for i in range(n)
        ]
    )
    assert _rel(chain.forward_dynamics(q, v, tau), expected) < 1e-12
    chain.set_factors(np.ones(3), np.ones(3), rows=3)  # back to nominal: the nominal numbers again
    nominal = _pin_rows(model, q[3:4], v[3:4], tau[3:4])
    assert _rel(chain.forward_dynamics(q, v, tau)[3:4], nominal) < 1e-12


def test_the_batched_step_equals_aba_at_every_scale_with_passive_joints(rng):
    scales = np.linspace(0.9, 1.25, 8)
    kw = dict(scales=scales, damping="physiological", stiffness="physiological")
    aba, closed = BatchedDynamics(8, **kw), BatchedDynamics(8, backend="lagrange", **kw)
    q = rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (8, 3))
    v, tau = rng.uniform(-5, 5, (8, 3)), rng.uniform(-0.1, 0.1, (8, 3))
    for a, b in zip(aba.step(q, v, tau), closed.step(q, v, tau), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(closed.gravity(q), aba.gravity(q), rtol=1e-12, atol=1e-16)


def test_closed_loop_episodes_agree_with_aba():
    """Computed torque on every finger, each with its own selector, scale, passive joints and masses
    (drawn per finger at reset): the two backends' whole episodes stay within 1e-10."""
    n = 10
    selectors = ["sinusoidal", "linear", "M2575", "M5050", "M7525"] * 2
    scales = list(np.linspace(0.9, 1.25, n))
    kw = dict(
        selectors=selectors,
        scales=scales,
        damping="physiological",
        stiffness="physiological",
        mass_factors=(0.8, 1.2),
        inertia_factors=(0.8, 1.2),
    )
    envs = {b: FingerTrajectoryVectorEnv(n, backend=b, **kw) for b in ("aba", "lagrange")}
    obs = {b: env.reset(seed=5)[0] for b, env in envs.items()}
    np.testing.assert_array_equal(envs["aba"].dynamics.mass_factors, envs["lagrange"].dynamics.mass_factors)
    assert np.any(envs["lagrange"].dynamics.mass_factors != 1.0)
    controllers = [ComputedTorqueController(s, c) for s, c in zip(selectors, scales, strict=True)]
    worst, rewards = 0.0, 0.0
    for _ in range(1000):
        action = np.array([ctl(o) for ctl, o in zip(controllers, obs["aba"], strict=True)])
        out = {b: env.step(action) for b, env in envs.items()}
        obs = {b: o[0] for b, o in out.items()}
        worst = max(worst, float(np.max(np.abs(obs["aba"] - obs["lagrange"]))))
        rewards = max(rewards, float(np.max(np.abs(out["aba"][1] - out["lagrange"][1]))))
        np.testing.assert_array_equal(out["aba"][2], out["lagrange"][2])  # the same terminations
    assert worst < 1e-10 and rewards < 1e-10, (worst, rewards)
    assert worst > 0.0  # another rounding: not the ABA path under another name


def test_bad_backend_and_a_model_that_is_not_the_planar_chain():
    with pytest.raises(FingerRLError, match="backend must be one of aba, lagrange, got 'rk'"):
        BatchedDynamics(2, backend="rk")
    model, _ = dy.load_model(fg.PAPER_FINGER, None)
    bent = model.copy()
    bent.jointPlacements[2] = pin.SE3(np.eye(3), np.array([0.045, 0.002, 0.0]))
    with pytest.raises(FingerRLError, match="joints placed along x"):
        lg.BatchedChain.from_model(bent, 2)
