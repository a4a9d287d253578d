"""The generalist's lean single-finger path (generalist_step.FingerMemory: plain floats and math) against the
batch arrays it stands in for: ChainBatch.mass_matrix_1 / bias_1, demonstrator.warped_reference_1,
and whole episodes of GeneralistPolicy (lean) against lean = False, to 1e-12."""

import numpy as np
import pytest
import torch

import finger_rl
from finger_rl.agents import generalist as gen
from finger_rl.agents.generalist_step import FingerMemory
from finger_rl.control.demonstrator import Demonstrator, warped_reference, warped_reference_1
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim.chain import ChainBatch
from finger_rl.tasks import fleet

TOL = 1e-12


def _random_finger(rng):
    """A one-finger ChainBatch of random size (of four: building a size meshes it), factors and
    passive torques."""
    return ChainBatch(
        [rng.choice([0.8, 1.0, 1.1, 1.3])],
        rng.uniform(0.7, 1.3, (1, 3)),
        rng.uniform(0.7, 1.3, (1, 3)),
        rng.uniform(0, 2e-3, (1, 3)),
        rng.uniform(0, 0.2, (1, 3)),
    )


def test_single_finger_dynamics_are_the_batch_arrays():
    rng = np.random.default_rng(0)
    for _ in range(100):
        model = _random_finger(rng)
        q = fg.JOINT_LOWER + rng.uniform(-0.1, 1.1, 3) * (fg.JOINT_UPPER - fg.JOINT_LOWER)
        v = rng.normal(0, 20, 3)
        m, b = model.mass_matrix(q[None])[0], model.bias(q[None], v[None])[0]
        np.testing.assert_allclose(
            np.array(model.mass_matrix_1(q.tolist())), m, rtol=TOL, atol=TOL * np.abs(m).max()
        )
        np.testing.assert_allclose(
            np.array(model.bias_1(q.tolist(), v.tolist())), b, rtol=TOL, atol=TOL * np.abs(b).max()
        )
    assert np.abs(b).max() > 1e-3  # real torques, not zeros
    with pytest.raises(FingerRLError, match="batch of one"):
        ChainBatch([1.0, 1.1]).bias_1([2.0, 0.1, 0.1], [0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"launch": (0.0, 0.0, 0.0), "margin": 1e-3, "lower_margin": (1e-3, 2e-3, 1e-3)},
        {"launch": (0.03, 0.01, 0.0025), "margin": (5e-3, 5e-3, 1e-2), "beta": 500.0},
    ],
)
def test_single_finger_reference_is_the_batch_arrays(options):
    rng = np.random.default_rng(1)
    times = np.concatenate(
        [rng.uniform(0, 0.06, 60), rng.uniform(0, 1, 40), [0.0, 0.0005, 0.005, 0.02, 0.05]]
    )
    braked = 0
    for t in times:
        w = (
            rng.uniform(0, 1, 2) if rng.random() < 0.5 else rng.choice([0.0, 1.0], 2)
        )  # the edges too: the brakes act
        dw = rng.normal(0, 3, 2)
        want = warped_reference(w[None], dw[None], float(t), **options)
        got = warped_reference_1(w.tolist(), dw.tolist(), float(t), **options)
        for g, x in zip(got, want, strict=True):
            np.testing.assert_allclose(np.array(g), x[0], rtol=TOL, atol=TOL * max(1.0, np.abs(x).max()))
        margin = np.broadcast_to(options.get("margin", 1e-2), 3)
        braked += np.any(fg.JOINT_UPPER - want[0][0] < 2 * margin)
    assert braked > 10  # the upper-edge brake was exercised, not only the free path


def _watch(policies, case):
    """The actions (1000, 3) and inputs of each GeneralistPolicy watching one finger of the vector
    env (finger_rl.tasks.fleet) that the privileged teacher drives (it stays in range whatever the
    policies say)."""
    ep = fleet.episodes([case])
    teacher = Demonstrator("true")
    teacher.start(ep)
    for p in policies:
        p.reset(scale=case.get("scale", 1.0))
    seen = [([], []) for _ in policies]
    while not ep.done:
        obs = ep.obs
        for p, (actions, inputs) in zip(policies, seen, strict=True):
            actions.append(p(obs[0]))
            inputs.append(p.last_input.copy())
        ep.step(teacher.act(ep, obs))
    return [(np.array(a), np.array(x)) for a, x in seen]


def _drive(policy, case, seed=0):
    """The actions (1000, 3) and inputs of a GeneralistPolicy driving one finger of the vector env."""
    ep = fleet.episodes([case], seed=seed)
    policy.reset(scale=case.get("scale", 1.0))
    actions, inputs = [], []
    while not ep.done:
        actions.append(policy(ep.obs[0]))
        inputs.append(policy.last_input.copy())
        ep.step(actions[-1][None])
    return np.array(actions), np.array(inputs)


def _tiny_residual_actor():
    """A small residual actor: a random correction of at most ~0.05 to its computed-torque base."""
    torch.manual_seed(0)
    x = np.random.default_rng(0).normal(size=(64, len(gen.INPUTS)))
    actor = gen.Actor.fitted((16, 16), x, base="computed-torque+disturbance")
    with torch.no_grad():
        actor.net[-1].weight.mul_(0.05)
        actor.net[-1].bias.zero_()
    return actor


CASES = [
    {
        "selector": "swing",
        "scale": 1.1,
        "mass_factors": (1.0, 1.0, 1.2),
        "inertia_factors": (1.0, 1.0, 1.2),
        "damping": "physiological",
        "stiffness": "physiological",
    },  # a stream
    {"selector": "step", "scale": 0.9, "angle_noise": 1e-3, "velocity_noise": 0.02, "observation_delay": 2},
]  # a jumping stream, noisy and late


@pytest.mark.parametrize("case", CASES, ids=["swing-physiological", "step-noisy-delayed"])
def test_a_lean_episode_is_the_arrays_episode(case):
    actor = _tiny_residual_actor()
    lean, arrays = gen.GeneralistPolicy(actor), gen.GeneralistPolicy(actor)
    arrays.lean = False
    (a1, x1), (a2, x2) = _watch([lean, arrays], case)
    assert isinstance(lean.memory, FingerMemory) and not isinstance(arrays.memory, FingerMemory)
    assert len(a1) == 1000 and np.abs(a1).max() > 0.1  # the whole episode ran, with real actions
    np.testing.assert_allclose(a1, a2, rtol=0, atol=TOL)
    np.testing.assert_allclose(x1, x2, rtol=TOL, atol=TOL)
    np.testing.assert_allclose(lean.memory.disturbance, arrays.memory.disturbance, atol=TOL)
    np.testing.assert_allclose(lean.previous_action, arrays.previous_action, rtol=0, atol=TOL)
    assert np.abs(x1[:, 25:28]).max() > 0.01  # the disturbance estimate was at work


def test_the_shipped_generalist_lean_equals_arrays_over_an_episode():
    lean, arrays = finger_rl.load_policy("pretrained"), finger_rl.load_policy("pretrained")
    arrays.lean = False
    case = {
        "selector": "swing@0.25",
        "scale": 1.1,
        "damping": "physiological",
        "stiffness": "physiological",
        "angle_noise": 1e-3,
        "observation_delay": 1,
    }
    (a1, x1), (a2, x2) = _drive(lean, case, seed=4), _drive(arrays, case, seed=4)
    assert len(a1) == 1000  # it kept the finger in range
    np.testing.assert_allclose(a1, a2, rtol=0, atol=TOL)
    np.testing.assert_allclose(x1, x2, rtol=TOL, atol=TOL)
