"""The chain's equations, written once (finger_rl.sim.equations): their closed-form C theta_dot
and g against the Euler-Lagrange derivation (lagrange.py differentiates D and V), the size
scaling law, the cofactor solve, and every form (floats, numpy, torch) giving the same numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import rel_err

from finger_rl.model import finger as fg
from finger_rl.sim import equations as eq
from finger_rl.sim import lagrange as lg
from finger_rl.sim.chain import ChainBatch, chain_parameters


def states(rng, n):
    q = rng.uniform(-2 * math.pi, 2 * math.pi, (n, 3))
    return q, rng.uniform(-30.0, 30.0, (n, 3))


@pytest.mark.parametrize("source", ["paper", "mesh"])
def test_closed_form_bias_equals_the_euler_lagrange_derivation(source, rng):
    """h + g of the closed form against Christoffel symbols of D's derivatives plus dV/dtheta."""
    params = lg.ChainParameters.of(fg.paper_finger(1.13), source)
    k = params.constants()
    for qi, vi in zip(*states(rng, 200), strict=True):
        closed = np.array(eq.bias_entries(k, qi.tolist(), vi.tolist(), math))
        assert rel_err(closed, lg.bias(qi, vi, params)) < 1e-12
        gravity = np.array(eq.gravity_entries(k, qi.tolist(), math))
        assert rel_err(gravity, lg.gravity_vector(qi, params)) < 1e-12


def test_the_derivation_sees_a_wrong_term(rng):
    """The check above can fail: a closed form with B's sign flipped in h3 is caught."""
    params = lg.ChainParameters.of(fg.paper_finger(1.0))
    k = params.constants()
    q, v = np.array([0.3, 0.7, 0.4]), np.array([2.0, -1.0, 3.0])
    h1, h2, h3 = eq.velocity_entries(k, q.tolist(), v.tolist(), math)
    wrong = h3 - 2 * k.b * math.sin(q[1] + q[2]) * v[0] ** 2
    reference = lg.coriolis_matrix(q, v, params) @ v
    assert abs(h3 - reference[2]) < 1e-12 * np.abs(reference).max()
    assert abs(wrong - reference[2]) > 1e-3 * np.abs(reference).max()


@pytest.mark.parametrize("s", [0.9, 1.07, 1.25])
def test_scaled_size_one_constants_are_the_chain_at_that_size(s):
    """Table 1's law: inertial constants x s^5, gravity's x s^4 (what the exports bake in)."""
    np.testing.assert_allclose(
        eq.scaled(chain_parameters(1.0).constants(), s), chain_parameters(s).constants(), rtol=1e-12
    )


def test_cofactor_solve_inverts_the_mass_matrix(rng):
    batch = ChainBatch(rng.uniform(0.9, 1.25, 50), rng.uniform(0.5, 2, (50, 3)), rng.uniform(0.5, 2, (50, 3)))
    q, r = states(rng, 50)
    m = batch.mass_matrix(q)
    x = np.stack(eq.solve(eq.mass_entries(batch.constants, q.T, np), r.T), axis=1)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", m, x), r, rtol=1e-10, atol=1e-12 * np.abs(r).max())


def test_floats_numpy_and_torch_give_the_same_terms(rng):
    """One definition on three kinds of numbers: math floats, (N,) arrays, float64 tensors."""
    batch = ChainBatch(rng.uniform(0.9, 1.25, 20))
    q, v = states(rng, 20)
    arrays = np.array(
        eq.bias_entries(batch.constants, q.T, v.T, np) + eq.mass_entries(batch.constants, q.T, np)
    )
    k_t = eq.ChainConstants(*(torch.from_numpy(c) for c in batch.constants))
    qt, vt = torch.from_numpy(q.T.copy()), torch.from_numpy(v.T.copy())
    tensors = torch.stack(eq.bias_entries(k_t, qt, vt, torch) + eq.mass_entries(k_t, qt, torch)).numpy()
    np.testing.assert_allclose(tensors, arrays, rtol=1e-13, atol=1e-18)
    for n in range(20):
        k = eq.ChainConstants(*(float(c[n]) for c in batch.constants))
        floats = eq.bias_entries(k, q[n].tolist(), v[n].tolist(), math) + eq.mass_entries(
            k, q[n].tolist(), math
        )
        np.testing.assert_allclose(floats, arrays[:, n], rtol=1e-13, atol=1e-18)


def test_the_one_finger_float_step_is_the_batch_step():
    """A one-finger ChainBatch's step (step_1: plain floats, a single policy's) against the array
    step of a two-finger batch of the same finger twice, with passive joints, over random states and
    torques: the same RK4, to 1e-12 of the state."""
    rng = np.random.default_rng(3)
    k = fg.PASSIVE_PRESETS["physiological"]
    for _ in range(20):
        scale = rng.uniform(0.9, 1.25)
        one = ChainBatch([scale], damping=[k["damping"]], stiffness=[k["stiffness"]])
        two = ChainBatch([scale] * 2, damping=[k["damping"]] * 2, stiffness=[k["stiffness"]] * 2)
        q = rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (1, 3))
        v, tau = rng.normal(0, 2, (1, 3)), rng.normal(0, 0.05, (1, 3))
        qa, va = two.step(np.repeat(q, 2, 0), np.repeat(v, 2, 0), np.repeat(tau, 2, 0))
        qb, vb = one.step(q, v, tau)
        assert qb.shape == vb.shape == (1, 3)
        np.testing.assert_allclose(qb[0], qa[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(vb[0], va[0], rtol=0, atol=1e-12)
