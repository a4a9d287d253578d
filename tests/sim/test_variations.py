"""A finger that is not quite the model: mass and inertia factors, sensor noise, delays, ranges
drawn at reset (domain randomisation), observe_scale and set_state(step_count), single and
batched. Expected dynamics come from the Euler-Lagrange reference (sim/lagrange.py) with Table 1 restated."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import SPEC_I, SPEC_L, SPEC_LC, SPEC_M

import finger_rl
from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.sim import lagrange as lg
from finger_rl.sim import variations as va
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

RANDOM = dict(
    mass_factors=(0.8, 1.2),
    inertia_factors=((0.9, 1.1), (1.0, 1.0), (0.7, 1.3)),
    damping=("none", "physiological"),
    stiffness=(0.0, 0.01),
    angle_noise=(0.0, 2e-3),
    velocity_noise=(0.0, 0.05),
    observation_delay=(0, 2),
    action_delay=(0, 2),
    scale=(0.9, 1.25),
)


def spec_chain(scale, mass_factors=(1, 1, 1), inertia_factors=(1, 1, 1)):
    """Table 1 (SPEC §1) scaled (m s^3, I s^5), masses and COM inertias times the factors."""
    return lg.ChainParameters(
        l=SPEC_L * scale,
        lc=SPEC_LC * scale,
        m=SPEC_M * scale**3 * np.asarray(mass_factors),
        inertia=SPEC_I * scale**5 * np.asarray(inertia_factors),
    )


def ct_episode(env, ctrl, steps=1000, **reset):
    obs, info = env.reset(**reset)
    ctrl.reset(selector=env.selector, variation=env.variation)
    out = [obs]
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(ctrl(obs))
        out.append(obs)
        if term or trunc:
            break
    return np.array(out), term


# -- seeding ------------------------------------------------------------------------------------------------
def test_same_seed_same_draws_different_seeds_differ():
    env = FingerTrajectoryEnv(**RANDOM)
    draws = []
    for seed in (3, 3, 4):
        _, info = env.reset(seed=seed)
        draws.append(info["variation"])
        assert info["variation"] == env.variation.as_dict()
    assert draws[0] == draws[1] and draws[0] != draws[2]
    a, b = env.variation.mass_factors, env.reset()[1]["variation"]["mass_factors"]
    assert not np.array_equal(a, b)  # a new draw at every reset
    for d in draws:
        assert np.all((0.8 <= np.array(d["mass_factors"])) & (np.array(d["mass_factors"]) <= 1.2))
        assert d["inertia_factors"][1] == 1.0 and 0.9 <= d["scale"] <= 1.25 and d["action_delay"] in (0, 1, 2)
        assert 0 <= d["damping"][0] <= finger_rl.model.finger.PASSIVE_PRESETS["physiological"]["damping"][0]


def test_fixed_options_draw_nothing():
    """Without ranges the generator is untouched: init_noise starts as in the plain env."""
    plain, fixed = (
        FingerTrajectoryEnv(init_noise=0.05),
        FingerTrajectoryEnv(init_noise=0.05, mass_factors=(1, 1, 1.2), damping=1e-4),
    )
    np.testing.assert_array_equal(plain.reset(seed=5)[0], fixed.reset(seed=5)[0])


# -- the finger's inertia ------------------------------------------------------------------------------------
def test_unit_factors_equal_the_nominal_finger():
    a, b = (
        FingerTrajectoryEnv(selector="linear"),
        FingerTrajectoryEnv(selector="linear", mass_factors=1.0, inertia_factors=(1, 1, 1)),
    )
    ctrl = ComputedTorqueController("linear")
    oa, ob = ct_episode(a, ctrl, 300)[0], ct_episode(b, ctrl, 300)[0]
    np.testing.assert_allclose(ob, oa, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "scale, mass, inertia", [(1.0, (1, 1, 1.2), (1, 1, 1)), (1.1, (0.8, 1.1, 1.2), (1.3, 0.9, 0.7))]
)
def test_factors_change_qdd_as_lagrange_predicts(scale, mass, inertia, rng):
    env = FingerTrajectoryEnv(scale=scale, mass_factors=mass, inertia_factors=inertia)
    env.reset()
    nominal = FingerTrajectoryEnv(scale=scale)
    for _ in range(5):
        q = rng.uniform([math.pi / 2, 0, 0], [math.pi, math.pi / 2, math.pi / 2])
        v, tau = rng.normal(0, 3, 3), rng.uniform(-0.05, 0.05, 3)
        expected = lg.forward_dynamics(q, v, tau, spec_chain(scale, mass, inertia))
        got = env.dynamics.aba(q, v, tau)
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
        assert np.abs(nominal.dynamics.aba(q, v, tau) - expected).max() > 1e-3 * np.abs(expected).max()


def test_true_finger_demonstrator_tracks_a_heavier_distal_phalanx():
    env = FingerTrajectoryEnv(selector="sinusoidal", mass_factors=(1, 1, 1.2), inertia_factors=(1, 1, 1.2))
    obs, term = ct_episode(env, ComputedTorqueController("sinusoidal"))
    assert not term and len(obs) == 1001
    assert env.variation.mass_factors[2] == 1.2
    ctrl = ComputedTorqueController("sinusoidal")
    ctrl.reset(variation=env.variation)
    np.testing.assert_array_equal(ctrl.dynamics.mass_factors, [1, 1, 1.2])


# -- sensors -------------------------------------------------------------------------------------------------
def test_sensor_noise_is_gaussian_on_the_observation_only():
    actions = np.zeros((400, 3))  # held still by the gravity compensation
    noisy = FingerTrajectoryEnv(angle_noise=1e-3, velocity_noise=0.02, gravity_compensation=True)
    clean = FingerTrajectoryEnv(gravity_compensation=True)  # (so that small actions keep it in range)
    noisy.reset(seed=0)
    clean.reset(seed=0)
    clean.set_state([2.3, 0.8, 0.8], np.zeros(3))
    noisy.set_state([2.3, 0.8, 0.8], np.zeros(3))
    dq, dv = [], []
    for a in actions:
        o, r, *_ = noisy.step(a)
        c, rc, *_ = clean.step(a)
        np.testing.assert_array_equal(noisy.get_state()[0], clean.get_state()[0])  # the finger is the same
        assert r == rc  # the reward uses the true state
        dq.append(o[2:5] - c[2:5])
        dv.append(o[5:8] - c[5:8])
    dq, dv = np.array(dq), np.array(dv)
    assert abs(dq.std() - 1e-3) < 0.1e-3 and abs(dq.mean()) < 0.2e-3
    assert abs(dv.std() - 0.02) < 0.002 and abs(dv.mean()) < 0.004


@pytest.mark.parametrize("delay", [1, 3])
def test_observation_delay_shows_the_state_of_delay_steps_ago(delay):
    env, twin = FingerTrajectoryEnv(observation_delay=delay), FingerTrajectoryEnv()
    ctrl = ComputedTorqueController()
    obs, _ = env.reset()
    true = [twin.reset()[0]]
    for k in range(1, 30):
        a = ctrl(true[-1])
        obs, *_ = env.step(a)
        true.append(twin.step(a)[0])
        np.testing.assert_array_equal(obs[2:], true[max(0, k - delay)][2:])  # the start before the episode
        np.testing.assert_array_equal(obs[:2], true[k][:2])  # the selector is not delayed


@pytest.mark.parametrize("delay", [1, 2])
def test_action_delay_applies_each_action_delay_steps_later(delay):
    actions = np.random.default_rng(2).uniform(-0.3, 0.3, (40, 3))
    env, twin = FingerTrajectoryEnv(action_delay=delay), FingerTrajectoryEnv()
    env.reset()
    twin.reset()
    shifted = np.concatenate([np.tile(actions[0], (delay, 1)), actions])  # the first action holds until then
    for k, a in enumerate(actions):
        o, _, term, _, info = env.step(a)
        t, _, tterm, _, tinfo = twin.step(shifted[k])
        np.testing.assert_array_equal(o, t)
        np.testing.assert_array_equal(info["torque"], tinfo["torque"])  # info holds the torque applied
        if term:
            break


# -- observe_scale, set_state --------------------------------------------------------------------------------
def test_observe_scale_appends_the_scale():
    env = gym.make(finger_rl.ENV_ID, scale=1.2, observe_scale=True)
    obs, _ = env.reset()
    assert obs.shape == (9,) and obs[8] == 1.2 and env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros(3))
    assert obs[8] == 1.2
    venv = FingerTrajectoryVectorEnv(num_envs=2, scales=[0.9, 1.1], observe_scale=True)
    obs, _ = venv.reset()
    np.testing.assert_array_equal(obs[:, 8], [0.9, 1.1])
    assert venv.single_observation_space.shape == (9,)


def test_set_state_with_step_count():
    env = FingerTrajectoryEnv()
    env.reset()
    env.set_state([2.0, 0.5, 0.4], np.zeros(3), step_count=41)
    assert env.step_count == 41
    _, _, _, _, info = env.step(np.zeros(3))
    assert info["time"] == pytest.approx(0.042)
    ref = FingerTrajectoryEnv()
    np.testing.assert_array_equal(info["target"], ref._targets[41])  # step 42's target
    for bad in (-1, 1001, 2.5, True):
        with pytest.raises(FingerRLError, match="step_count"):
            env.set_state(np.zeros(3), np.zeros(3), step_count=bad)
    venv = FingerTrajectoryVectorEnv(num_envs=2)
    venv.reset()
    venv.set_state(np.tile([2.0, 0.5, 0.4], (2, 1)), np.zeros((2, 3)), step_count=[3, 999])
    np.testing.assert_array_equal(venv.step_counts, [3, 999])
    _, _, _, trunc, _ = venv.step(np.zeros((2, 3)))
    np.testing.assert_array_equal(trunc, [False, True])


# -- bad values ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"mass_factors": 0.0}, "mass_factors"),
        ({"mass_factors": (1, 1, -1)}, "mass_factors"),
        ({"mass_factors": (1.2, 0.8)}, "lo <= hi"),
        ({"inertia_factors": (1, 1, 1, 1)}, "inertia_factors.*shape"),
        ({"inertia_factors": np.nan}, "inertia_factors"),
        ({"mass_factors": "heavy"}, "mass_factors"),
        ({"angle_noise": -1e-3}, "angle_noise"),
        ({"velocity_noise": (0.1, 0.01)}, "lo <= hi"),
        ({"velocity_noise": math.inf}, "velocity_noise"),
        ({"observation_delay": 1.5}, "observation_delay.*whole"),
        ({"action_delay": -1}, "action_delay"),
        ({"action_delay": (0, 500)}, "action_delay"),
        ({"damping": ("physiological", "none")}, "lo <= hi"),
        ({"scale": (1.25, 0.9)}, "lo <= hi"),
    ],
)
def test_bad_variation_values(kwargs, match):
    assert issubclass(va.VariationError, ValueError)
    with pytest.raises(ValueError, match=match):
        FingerTrajectoryEnv(**kwargs)
    with pytest.raises(ValueError, match=match):
        FingerTrajectoryEnv().reset(options=kwargs)
    if "scale" not in kwargs:
        with pytest.raises(ValueError, match=match):
            FingerTrajectoryVectorEnv(num_envs=2, **kwargs)
    with pytest.raises(ValueError, match=match):
        FingerTrajectoryVectorEnv(num_envs=2, finger_options=[{}, kwargs])


def test_bad_finger_options():
    with pytest.raises(va.VariationError, match="finger_options"):
        FingerTrajectoryVectorEnv(num_envs=2, finger_options=[{}])
    with pytest.raises(va.VariationError, match="unknown"):
        FingerTrajectoryVectorEnv(num_envs=2, finger_options=[{}, {"colour": 1}])


# -- batched == single ---------------------------------------------------------------------------------------
def test_vector_env_with_variations_equals_single_envs():
    own = [
        {"mass_factors": (1, 1, 1.2), "observation_delay": 1},
        {"scale": (0.9, 1.25), "action_delay": 2},
        {"angle_noise": 1e-3, "velocity_noise": 0.01, "inertia_factors": (1.1, 0.9, 1.0)},
        {"mass_factors": (0.8, 1.2)},
    ]
    n = len(own)
    venv = FingerTrajectoryVectorEnv(
        num_envs=n,
        selectors=["sinusoidal", "linear", "swing", "M5050"],
        init_noise=0.01,
        finger_options=own,
        damping=("none", "physiological"),
        observe_scale=True,
    )
    singles = [venv.sub_env(i) for i in range(n)]
    vobs, vinfo = venv.reset(seed=20)
    obs = [env.reset(seed=20 + i) for i, env in enumerate(singles)]
    assert vinfo["variation"] == [o[1]["variation"] for o in obs]
    obs = np.array([o[0] for o in obs])
    np.testing.assert_allclose(vobs, obs, rtol=0, atol=1e-12)
    ctrls = [ComputedTorqueController() for _ in range(n)]
    for c, env in zip(ctrls, singles, strict=True):
        c.reset(selector=env.selector, variation=env.variation)
    needs_reset = [False] * n
    for _ in range(150):
        actions = np.array([c(o) for c, o in zip(ctrls, obs, strict=True)])
        actions[3] = (-1.0, 0.0, 0.0)  # finger 3 fails at once, again and again: autoresets draw anew
        expected = []
        for i, env in enumerate(singles):
            if needs_reset[i]:
                expected.append(env.reset()[0])
                ctrls[i].reset(selector=env.selector, variation=env.variation)
                needs_reset[i] = False
                continue
            o, _, term, trunc, _ = env.step(actions[i])
            expected.append(o)
            needs_reset[i] = term or trunc
        obs = np.array(expected)
        vobs, *_ = venv.step(actions)
        np.testing.assert_allclose(vobs, obs, rtol=0, atol=1e-12)
    assert [v.as_dict() for v in venv.variations] == [e.variation.as_dict() for e in singles]
