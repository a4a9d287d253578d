"""The registered gymnasium environment, single and batched: API conformance, reward, schedule,
termination, determinism, the vector env against N single envs, and bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import (
    SPEC_L,
    spec_desired_joints,
    spec_excess,
    spec_failure_reward,
    spec_fingertip,
    spec_tracking_reward,
)
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import finger_rl
from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import ActionError, FingerRLError, InertiaSourceError, ScaleError, SelectorError
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR, IntegratorError
from finger_rl.tasks import env as fenv
from finger_rl.tasks.env_checks import TORQUE_SCALE
from finger_rl.tasks.reward import failure_reward, range_excess, tracking_reward
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

WEIGHTS = {
    "sinusoidal": (1.0, 0.0),
    "linear": (0.0, 1.0),
    "M2575": (0.25, 0.75),
    "M5050": (0.5, 0.5),
    "M7525": (0.75, 0.25),
}


def expected_target(ws, wl, k, scale):
    """SPEC §4: the target during step k is the desired fingertip at 40 ms ceil(k / 40)."""
    t = 0.04 * math.ceil(k / 40)
    return spec_fingertip(spec_desired_joints(ws, wl, t)[0], SPEC_L * scale)


def run_checker(env):
    """check_env, failing on any warning but the note that an env built without gymnasium.make
    has no spec to test other render modes with."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    unexpected = [str(w.message) for w in caught if "not having a spec" not in str(w.message)]
    assert not unexpected, unexpected


# -- API conformance ------------------------------------------------------------------------------
def test_check_env_single():
    run_checker(fenv.FingerTrajectoryEnv())
    run_checker(fenv.FingerTrajectoryEnv(selector="M2575", scale=1.25, inertia="mesh", init_noise=0.05))
    run_checker(gym.make(finger_rl.ENV_ID, disable_env_checker=True).unwrapped)


def test_check_env_vector_sub_envs():
    venv = gym.make_vec(
        finger_rl.ENV_ID,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        scales=[0.9, 1.1, 2.0],
        selectors=["linear", "M7525", (0.4, 0.6)],
    )
    for i in range(3):
        sub = venv.sub_env(i)
        np.testing.assert_array_equal(sub.selector, venv.selectors[i])
        assert sub.scale == venv.scales[i]
        run_checker(sub)


def test_make_and_make_vec():
    env = gym.make(finger_rl.ENV_ID, selector="linear", scale=1.1)
    obs, info = env.reset(seed=0)
    assert isinstance(env.unwrapped, fenv.FingerTrajectoryEnv)
    np.testing.assert_array_equal(obs, [0.0, 1.0, math.pi / 2, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(info["fingertip"], [0.0, 95.4e-3 * 1.1], atol=1e-15)
    assert env.observation_space.shape == (8,) and env.action_space.shape == (3,)
    assert env.observation_space.contains(obs)

    scales = [0.9, 1.0, 1.1, 1.25]
    selectors = ["sinusoidal", "linear", "M5050", (0.3, 0.7)]
    venv = gym.make_vec(
        finger_rl.ENV_ID,
        num_envs=4,
        vectorization_mode="vector_entry_point",
        scales=scales,
        selectors=selectors,
    )
    assert isinstance(venv, FingerTrajectoryVectorEnv)
    assert venv.num_envs == 4
    np.testing.assert_array_equal(venv.scales, scales)
    np.testing.assert_array_equal(venv.selectors, [(1, 0), (0, 1), (0.5, 0.5), (0.3, 0.7)])
    obs, _ = venv.reset(seed=1)
    assert obs.shape == (4, 8) and venv.observation_space.contains(obs)
    obs, reward, term, trunc, info = venv.step(np.zeros((4, 3), np.float32))
    assert obs.shape == (4, 8) and reward.shape == (4,) and term.shape == trunc.shape == (4,)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP


def test_docstrings_are_manuals():
    doc = fenv.FingerTrajectoryEnv.__doc__
    for section in (
        "## Action space",
        "## Observation space",
        "## Rewards",
        "## Starting state",
        "## Episode end",
        "## Arguments",
        "## Version history",
        "clipped",
        "NaN",
    ):
        assert section in doc, section
    vdoc = FingerTrajectoryVectorEnv.__doc__
    assert "NEXT_STEP" in vdoc and "SAME_STEP" in vdoc


# -- reward ---------------------------------------------------------------------------------------------
def test_reward_formulas():
    assert spec_tracking_reward(0.0) == 0.0
    assert spec_tracking_reward(0.2) == pytest.approx(-4.995, abs=1e-12)
    assert spec_failure_reward(0.0) == -10.0
    assert float(tracking_reward(0.0)) == pytest.approx(spec_tracking_reward(0.0), abs=1e-15)
    assert float(tracking_reward(0.2)) == pytest.approx(spec_tracking_reward(0.2), abs=1e-12)
    assert float(failure_reward(0.0)) == pytest.approx(spec_failure_reward(0.0), abs=1e-12)
    for e in np.linspace(0, 0.3, 31):
        assert float(tracking_reward(e)) == pytest.approx(spec_tracking_reward(e), abs=1e-12)
        assert -5 < float(tracking_reward(e)) <= 0
    for x in np.linspace(0, 5, 51):
        assert float(failure_reward(x)) == pytest.approx(spec_failure_reward(x), abs=1e-12)
        assert -20 <= float(failure_reward(x)) <= -10
    rng = np.random.default_rng(5)
    for q in rng.uniform(-4, 4, (200, 3)):
        np.testing.assert_allclose(range_excess(q), spec_excess(q), rtol=0, atol=1e-15)


def test_reward_zero_at_zero_error():
    """Place the finger exactly on the step-1 target (the desired position at 40 ms) at rest and
    hold it with the gravity torque: the error is ~0 and so is the reward."""
    env = fenv.FingerTrajectoryEnv(selector="sinusoidal")
    env.reset()
    q = spec_desired_joints(1.0, 0.0, 0.04)[0]
    env.unwrapped.set_state(q, np.zeros(3))
    action = env.dynamics.gravity(q) / TORQUE_SCALE
    assert np.abs(action).max() < 1
    _, reward, term, trunc, info = env.step(action)
    assert not term and not trunc
    assert info["error"] < 1e-12
    assert reward == pytest.approx(0.0, abs=1e-10)
    np.testing.assert_allclose(info["target"], expected_target(1.0, 0.0, 1, 1.0), atol=1e-15)


# -- a full episode: schedule, rewards, info, truncation -----------------------------------------------------
@pytest.mark.parametrize("selector, scale", [("sinusoidal", 1.0), ("M5050", 1.25)])
def test_full_episode_schedule_reward_and_truncation(selector, scale):
    ws, wl = WEIGHTS[selector]
    env = fenv.FingerTrajectoryEnv(selector=selector, scale=scale)
    ctrl = ComputedTorqueController(selector, scale=scale)
    obs, _ = env.reset(seed=0)
    targets = []
    for k in range(1, 1001):
        action = ctrl(obs)
        obs, reward, term, trunc, info = env.step(action)
        q = obs[2:5]
        assert not term, f"failed at step {k}"
        assert trunc == (k == 1000)
        np.testing.assert_array_equal(obs[:2], [ws, wl])
        np.testing.assert_array_equal(obs[2:], np.concatenate(env.unwrapped.get_state()))
        tip = spec_fingertip(q, SPEC_L * scale)
        np.testing.assert_allclose(info["fingertip"], tip, rtol=0, atol=1e-14)
        target = expected_target(ws, wl, k, scale)
        np.testing.assert_allclose(info["target"], target, rtol=0, atol=1e-14)
        error = float(np.linalg.norm(target - tip))
        assert info["error"] == pytest.approx(error, abs=1e-14)
        assert reward == pytest.approx(spec_tracking_reward(error), abs=1e-12)
        assert info["time"] == pytest.approx(k * 1e-3, abs=1e-15)
        np.testing.assert_allclose(
            info["desired_angles"], spec_desired_joints(ws, wl, k * 1e-3)[0], atol=1e-14
        )
        np.testing.assert_allclose(info["torque"], 0.1 * np.clip(action, -1, 1), atol=1e-15)
        assert info["failure"] is False and info["reward_failure"] == 0.0
        targets.append(info["target"].copy())
    targets = np.array(targets)
    changed = 1 + np.flatnonzero(np.any(targets[1:] != targets[:-1], axis=1)) + 1  # 1-based step numbers
    np.testing.assert_array_equal(changed, np.arange(41, 962, 40))
    with pytest.raises(FingerRLError, match="reset"):
        env.step(np.zeros(3))


# -- termination ---------------------------------------------------------------------------------------------
def test_leaving_range_at_the_start_terminates():
    env = fenv.FingerTrajectoryEnv()
    env.reset()
    obs, reward, term, trunc, info = env.step(np.array([-1.0, 0.0, 0.0]))  # push joint 1 below pi/2
    assert term and not trunc and info["failure"] is True
    excess = spec_excess(obs[2:5])
    assert excess[0] > 0
    assert -20 <= reward <= -10
    assert reward == pytest.approx(spec_failure_reward(np.linalg.norm(excess)), abs=1e-12)
    assert info["reward_failure"] == reward and info["reward_tracking"] == 0.0


@pytest.mark.parametrize("joint, action", [(2, (0, 0, 1.0)), (2, (0, 0, -1.0))])
def test_driving_a_joint_past_its_range_terminates_with_penalty(joint, action):
    env = fenv.FingerTrajectoryEnv()
    env.reset()
    env.unwrapped.set_state(np.array([2.6, 0.9, 0.8]), np.zeros(3))
    for _ in range(1000):
        obs, reward, term, trunc, info = env.step(np.array(action))
        if term:
            break
        assert reward > -5
    assert term and not trunc and info["failure"]
    excess = spec_excess(obs[2:5])
    assert excess[joint] > 0
    assert -20 <= reward <= -10
    assert reward == pytest.approx(spec_failure_reward(np.linalg.norm(excess)), abs=1e-12)
    assert info["range_excess"] == pytest.approx(np.linalg.norm(excess), abs=1e-15)


@pytest.mark.parametrize("joint, side", [(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)])
def test_each_edge_of_each_range_terminates(joint, side):
    """Start 5 mrad inside one edge, moving toward it at 5 rad/s with zero torque."""
    lower, upper = np.array([math.pi / 2, 0, 0]), np.array([math.pi, math.pi / 2, math.pi / 2])
    q = np.array([2.3, 0.8, 0.8])
    v = np.zeros(3)
    q[joint] = (upper if side > 0 else lower)[joint] - side * 5e-3
    v[joint] = 5.0 * side
    env = fenv.FingerTrajectoryEnv()
    env.reset()
    env.set_state(q, v)
    for _ in range(4):
        obs, reward, term, trunc, info = env.step(np.zeros(3))
        excess = spec_excess(obs[2:5])
        assert term == bool(excess.any()) == info["failure"]
        if term:
            break
    assert term and not trunc
    assert excess[joint] > 0 and np.count_nonzero(excess) == 1
    assert reward == pytest.approx(spec_failure_reward(np.linalg.norm(excess)), abs=1e-12)
    assert -10.1 < reward <= -10  # just over the edge


def test_far_out_of_range_penalty_tends_to_minus_20():
    env = fenv.FingerTrajectoryEnv()
    env.reset()
    env.unwrapped.set_state(np.array([0.0, 3.0, -2.0]), np.zeros(3))
    obs, reward, term, _, _ = env.step(np.zeros(3))
    assert term
    expected = spec_failure_reward(np.linalg.norm(spec_excess(obs[2:5])))
    assert reward == pytest.approx(expected, abs=1e-12)
    assert -20 <= reward < -19.9


# -- determinism, resets, state access -----------------------------------------------------------------------
def test_same_seed_same_actions_same_observations():
    actions = np.random.default_rng(9).uniform(-0.3, 0.3, (200, 3))

    def rollout(seed):
        env = gym.make(finger_rl.ENV_ID, selector="M7525", init_noise=0.05)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for a in actions:
            obs, _, term, _, _ = env.step(a)
            out.append(obs)
            if term:
                break
        return np.array(out)

    a, b, c = rollout(7), rollout(7), rollout(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], c[0])
    assert np.all(a[0, 2:5] >= [math.pi / 2, 0, 0]) and np.all(
        a[0, 2:5] <= np.array([math.pi / 2, 0, 0]) + 0.05
    )


def test_start_state_is_rest():
    env = fenv.FingerTrajectoryEnv(selector="linear")
    obs, info = env.reset(seed=123)
    np.testing.assert_array_equal(obs, [0, 1, math.pi / 2, 0, 0, 0, 0, 0])
    assert info["time"] == 0.0


def test_reset_options_change_path_and_finger():
    env = fenv.FingerTrajectoryEnv()
    obs, _ = env.reset(options={"selector": "M2575", "scale": 1.25})
    np.testing.assert_array_equal(obs[:2], [0.25, 0.75])
    assert env.scale == 1.25
    _, _, _, _, info = env.step(np.zeros(3))
    np.testing.assert_allclose(info["target"], expected_target(0.25, 0.75, 1, 1.25), atol=1e-15)
    np.testing.assert_allclose(info["fingertip"], [0.0, 95.4e-3 * 1.25], atol=1e-9)
    with pytest.raises(FingerRLError, match="unknown reset options"):
        env.reset(options={"colour": 1})
    with pytest.raises(ScaleError):
        env.reset(options={"scale": 3.0})
    with pytest.raises(SelectorError):
        env.reset(options={"selector": "nope"})


def test_set_state_get_state():
    env = fenv.FingerTrajectoryEnv()
    env.reset()
    q, v = np.array([2.0, 0.5, 0.4]), np.array([1.0, -2.0, 3.0])
    env.set_state(q, v)
    q2, v2 = env.get_state()
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(v2, v)
    q2[0] = 0  # a copy
    assert env.get_state()[0][0] == 2.0
    with pytest.raises(FingerRLError):
        env.set_state([np.nan, 0, 0], np.zeros(3))


def test_actions_are_clipped():
    a, b = fenv.FingerTrajectoryEnv(), fenv.FingerTrajectoryEnv()
    a.reset()
    b.reset()
    a.set_state(np.array([2.0, 0.5, 0.4]), np.zeros(3))
    b.set_state(np.array([2.0, 0.5, 0.4]), np.zeros(3))
    oa, _, _, _, ia = a.step(np.array([5.0, -7.0, 0.3]))
    ob, _, _, _, ib = b.step(np.array([1.0, -1.0, 0.3]))
    np.testing.assert_array_equal(oa, ob)
    np.testing.assert_allclose(ia["torque"], [0.1, -0.1, 0.03], atol=1e-15)


def test_paper_integrator_env_agrees_with_default():
    paper = fenv.FingerTrajectoryEnv(integrator="paper")
    fast = fenv.FingerTrajectoryEnv()
    op, _ = paper.reset()
    of, _ = fast.reset()
    ctrl = ComputedTorqueController()
    for _ in range(20):
        action = ctrl(op)
        op, rp, *_ = paper.step(action)
        of, rf, *_ = fast.step(action)
    assert np.abs(op[2:5] - of[2:5]).max() < 1e-7
    assert abs(rp - rf) < 1e-6
    assert paper.dynamics.integrator == "paper" and fast.dynamics.integrator == DEFAULT_INTEGRATOR


# -- bad input -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"selector": "zigzag"}, SelectorError, "unknown selector"),
        ({"selector": (-0.5, 1.5)}, SelectorError, ">= 0"),
        ({"selector": (0.5, 0.6)}, SelectorError, "sum to 1"),
        ({"selector": (float("nan"), 1.0)}, SelectorError, "finite"),
        ({"scale": 0.0}, ScaleError, "scale"),
        ({"scale": 2.5}, ScaleError, "scale"),
        ({"scale": float("nan")}, ScaleError, "scale"),
        ({"inertia": "table"}, InertiaSourceError, "inertia"),
        ({"integrator": "rk9"}, IntegratorError, "integrator"),
    ],
)
def test_bad_constructor_arguments(kwargs, error, match):
    assert issubclass(error, ValueError)
    with pytest.raises(error, match=match):
        fenv.FingerTrajectoryEnv(**kwargs)
    with pytest.raises(error, match=match):
        gym.make(finger_rl.ENV_ID, **kwargs)
    vkwargs = {
        ("selectors" if k == "selector" else "scales" if k == "scale" else k): v for k, v in kwargs.items()
    }
    with pytest.raises(error, match=match):
        FingerTrajectoryVectorEnv(num_envs=2, **vkwargs)


@pytest.mark.parametrize("action", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]])
def test_nan_actions_raise(action):
    env = gym.make(finger_rl.ENV_ID)
    env.reset()
    with pytest.raises(ActionError, match="finite"):
        env.step(np.array(action, dtype=np.float32))
    assert env.unwrapped.step_count == 0  # nothing happened
    venv = FingerTrajectoryVectorEnv(num_envs=2)
    venv.reset()
    with pytest.raises(ActionError, match="finite"):
        venv.step(np.array([[0, 0, 0], action]))


def test_wrong_action_shape_raises():
    env = fenv.FingerTrajectoryEnv()
    env.reset()
    with pytest.raises(ActionError, match="shape"):
        env.step(np.zeros(2))
    venv = FingerTrajectoryVectorEnv(num_envs=3)
    venv.reset()
    with pytest.raises(ActionError, match="shape"):
        venv.step(np.zeros((2, 3)))


def test_vector_env_bad_lists():
    with pytest.raises(FingerRLError, match="3 values"):
        FingerTrajectoryVectorEnv(num_envs=3, scales=[1.0, 1.1])
    with pytest.raises(SelectorError):
        FingerTrajectoryVectorEnv(num_envs=2, selectors=["linear", "nope"])
    with pytest.raises(ScaleError):
        FingerTrajectoryVectorEnv(num_envs=2, scales=[1.0, 0.1])


# -- the vector env against N single envs --------------------------------------------------------------------
FINGERS = [  # (selector, scale, policy)
    ("sinusoidal", 0.9, "ct"),  # full 1000-step episodes
    ("linear", 1.25, "ct"),
    ("M5050", 1.1, "ct-then-fail"),  # tracks for 300 steps, then drives joint 3 out
    ((0.3, 0.7), 0.5, "fail"),  # leaves the range at step 1 of every episode
]


class _Driver:
    def __init__(self, selector, scale, policy):
        self.policy = policy
        self.ctrl = ComputedTorqueController(selector, scale=scale)
        self.k = 0

    def reset(self):
        self.ctrl.reset()
        self.k = 0

    def __call__(self, obs):
        self.k += 1
        if self.policy == "fail" or (self.policy == "ct-then-fail" and self.k > 300):
            return np.array([-1.0, 0.0, 1.0]) if self.policy == "fail" else np.array([0.0, 0.0, 1.0])
        return self.ctrl(obs)


def _close(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), what


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs(mode):
    n = len(FINGERS)
    venv = gym.make_vec(
        finger_rl.ENV_ID,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        selectors=[f[0] for f in FINGERS],
        scales=[f[1] for f in FINGERS],
        autoreset_mode=mode,
    )
    assert venv.metadata["autoreset_mode"] == mode
    singles = [fenv.FingerTrajectoryEnv(selector=f[0], scale=f[1]) for f in FINGERS]
    drivers = [_Driver(*f) for f in FINGERS]
    vobs, _ = venv.reset(seed=0)
    obs = [env.reset(seed=i)[0] for i, env in enumerate(singles)]
    _close(vobs, np.array(obs), "reset obs")
    needs_reset = [False] * n
    ends = {"truncated": 0, "terminated": 0}
    for t in range(1, 1101):
        actions = np.zeros((n, 3))
        expected = []
        for i, (env, drv) in enumerate(zip(singles, drivers, strict=True)):
            if mode == AutoresetMode.NEXT_STEP and needs_reset[i]:
                drv.reset()
                o, _ = env.reset()
                expected.append((o, 0.0, False, False, None, None))
                needs_reset[i] = False
                actions[i] = np.array([0.3, -0.2, 0.1])  # ignored by the vector env
                continue
            actions[i] = drv(obs[i])
            o, r, term, trunc, info = env.step(actions[i])
            final = None
            if term or trunc:
                ends["terminated" if term else "truncated"] += 1
                if mode == AutoresetMode.NEXT_STEP:
                    needs_reset[i] = True
                else:
                    final = o
                    drv.reset()
                    o, _ = env.reset()
            expected.append((o, r, term, trunc, info, final))
        obs = [e[0] for e in expected]
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, (o, r, term, trunc, info, final) in enumerate(expected):
            where = f"step {t} finger {i}"
            _close(vobs[i], o, f"obs at {where}")
            _close(vrew[i], r, f"reward at {where}")
            assert bool(vterm[i]) == term and bool(vtrunc[i]) == trunc, where
            if info is not None:
                _close(vinfo["fingertip"][i], info["fingertip"], f"fingertip at {where}")
                _close(vinfo["target"][i], info["target"], f"target at {where}")
                _close(vinfo["error"][i], info["error"], f"error at {where}")
                assert bool(vinfo["failure"][i]) == info["failure"], where
            if final is not None:
                assert vinfo["_final_obs"][i], where
                _close(vinfo["final_obs"][i], final, f"final obs at {where}")
            elif mode == AutoresetMode.SAME_STEP and "_final_obs" in vinfo:
                assert not vinfo["_final_obs"][i], where
    assert ends["truncated"] >= 2  # fingers 0 and 1 completed full episodes
    assert ends["terminated"] >= 3 + 100  # finger 2 failed at least 3 times, finger 3 hundreds of times


def test_vector_reset_options_and_mask():
    venv = FingerTrajectoryVectorEnv(num_envs=3, selectors="linear", scales=1.0)
    venv.reset(seed=0)
    venv.step(np.zeros((3, 3)))
    obs, _ = venv.reset(
        options={
            "selector": ["sinusoidal", "M5050", "linear"],
            "scale": [0.9, 1.1, 1.25],
            "reset_mask": [True, True, False],
        }
    )
    np.testing.assert_array_equal(venv.selectors, [(1, 0), (0.5, 0.5), (0, 1)])
    np.testing.assert_array_equal(venv.scales, [0.9, 1.1, 1.0])  # the third was not reset
    np.testing.assert_array_equal(venv.step_counts, [0, 0, 1])
    _, _, _, _, info = venv.step(np.zeros((3, 3)))
    np.testing.assert_allclose(info["target"][0], expected_target(1.0, 0.0, 1, 0.9), atol=1e-15)
    np.testing.assert_allclose(info["target"][1], expected_target(0.5, 0.5, 1, 1.1), atol=1e-15)
    np.testing.assert_allclose(info["target"][2], expected_target(0.0, 1.0, 2, 1.0), atol=1e-15)


def test_vector_env_init_noise_matches_seeded_single_envs():
    """With init_noise, finger i of a vector env reset with seed s starts as a single env reset
    with seed s + i, and keeps matching through autoresets (each draws from its own generator)."""
    n = 3
    venv = FingerTrajectoryVectorEnv(num_envs=n, selectors=["linear", "M5050", "sinusoidal"], init_noise=0.05)
    singles = [
        fenv.FingerTrajectoryEnv(selector=s, init_noise=0.05) for s in ("linear", "M5050", "sinusoidal")
    ]
    vobs, _ = venv.reset(seed=10)
    obs = np.array([env.reset(seed=10 + i)[0] for i, env in enumerate(singles)])
    np.testing.assert_array_equal(vobs, obs)
    assert np.all(vobs[:, 2:5] > [math.pi / 2, 0, 0])  # the noise did something
    action = np.array([-1.0, 0.0, 0.0])  # fails within a few steps; NEXT_STEP autoreset follows
    needs_reset = [False] * n
    resets = 0
    for _ in range(30):
        expected = []
        for i, env in enumerate(singles):
            if needs_reset[i]:
                expected.append(env.reset()[0])
                needs_reset[i] = False
                resets += 1
            else:
                o, _, term, trunc, _ = env.step(action)
                expected.append(o)
                needs_reset[i] = term or trunc
        vobs, *_ = venv.step(np.tile(action, (n, 1)))
        _close(vobs, np.array(expected), "obs")
    assert resets >= 3


# -- selector streams ----------------------------------------------------------------------------------------
def hand_swing():
    """trajectory.STREAMS "swing" restated: w_s = 1 - c, c = (1 - cos(2 pi t_k / 0.5)) / 2."""
    c = (1 - np.cos(2 * math.pi * np.arange(1, 1001) * 1e-3 / 0.5)) / 2
    return np.stack([1 - c, c], axis=1)


@pytest.mark.parametrize("selector, steps", [("swing", 1000), ("array", 81)])
def test_stream_env_targets_observation_and_desired_angles(selector, steps):
    w = hand_swing()
    env = gym.make(finger_rl.ENV_ID, selector=w if selector == "array" else selector, scale=1.1)
    ctrl = ComputedTorqueController("swing", scale=1.1)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[:2], w[0], atol=1e-15)  # at reset: the weights of step 1
    for k in range(1, steps + 1):
        obs, reward, term, trunc, info = env.step(ctrl(obs))
        assert not term, f"failed at step {k}"
        # the step the next action is held for
        np.testing.assert_allclose(obs[:2], w[min(k, 999)], atol=1e-15)
        j = 40 * math.ceil(k / 40)
        ws, wl = w[j - 1]  # the weights in force at t_j
        th = ws * spec_desired_joints(1, 0, j * 1e-3)[0] + wl * spec_desired_joints(0, 1, j * 1e-3)[0]
        np.testing.assert_allclose(info["target"], spec_fingertip(th, SPEC_L * 1.1), rtol=0, atol=1e-14)
        ws, wl = w[k - 1]
        th = ws * spec_desired_joints(1, 0, k * 1e-3)[0] + wl * spec_desired_joints(0, 1, k * 1e-3)[0]
        np.testing.assert_allclose(info["desired_angles"], th, rtol=0, atol=1e-14)
        if k % 40 == 0:
            assert info["error"] < 0.5e-3  # the computed-torque reference follows the stream
    assert trunc == (steps == 1000)


def test_constant_selector_as_stream_is_unchanged():
    a = fenv.FingerTrajectoryEnv(selector="M2575")
    b = fenv.FingerTrajectoryEnv(selector=np.tile([0.25, 0.75], (1000, 1)))
    ctrl = ComputedTorqueController("M2575")
    oa, _ = a.reset()
    ob, _ = b.reset()
    for _ in range(200):
        act = ctrl(oa)
        oa, ra, *_, ia = a.step(act)
        ob, rb, *_, ib = b.step(act)
        np.testing.assert_allclose(ob, oa, rtol=0, atol=1e-12)
        assert abs(ra - rb) <= 1e-12
        np.testing.assert_allclose(ib["target"], ia["target"], rtol=0, atol=1e-12)


def test_bad_streams_raise_at_make_and_reset():
    neg = np.tile([0.5, 0.5], (1000, 1))
    neg[7] = (-0.1, 1.1)
    off = np.tile([0.5, 0.5], (1000, 1))
    off[7] = (0.5, 0.6)
    for bad, match in ((neg, ">= 0"), (off, "sum to 1"), (np.full((10, 2), 0.5), "1000 rows")):
        with pytest.raises(ValueError, match=match):
            gym.make(finger_rl.ENV_ID, selector=bad)
        env = gym.make(finger_rl.ENV_ID)
        with pytest.raises(ValueError, match=match):
            env.reset(options={"selector": bad})
        with pytest.raises(ValueError, match=match):
            FingerTrajectoryVectorEnv(num_envs=2, selectors=["linear", bad])


def test_vector_env_streams_per_finger():
    sels = ["ramp", hand_swing(), "M5050"]
    venv = FingerTrajectoryVectorEnv(num_envs=3, selectors=sels, scales=[0.9, 1.0, 1.2])
    singles = [venv.sub_env(i) for i in range(3)]
    ctrls = [ComputedTorqueController(s, scale=sc) for s, sc in zip(sels, (0.9, 1.0, 1.2), strict=True)]
    vobs, _ = venv.reset(seed=0)
    obs = np.array([e.reset(seed=i)[0] for i, e in enumerate(singles)])
    for _ in range(120):
        act = np.array([c(o) for c, o in zip(ctrls, obs, strict=True)])
        obs = np.array([e.step(a)[0] for e, a in zip(singles, act, strict=True)])
        vobs, *_ = venv.step(act)
        _close(vobs, obs, "obs")
    assert isinstance(venv.selectors, list) and venv.selectors[0].shape == (1000, 2)
    one = FingerTrajectoryVectorEnv(num_envs=2, selectors=hand_swing())  # one stream for every finger
    np.testing.assert_array_equal(one.selectors[1], hand_swing())


def test_a_list_of_1000_weight_pairs_for_1000_fingers_is_theirs_not_one_stream():
    """A (1000, 2) list has a stream's shape; with 1000 fingers it is one pair per finger (the
    rule evaluate.rollouts relies on), while an array of that shape stays one stream."""
    pairs = [(1.0, 0.0)] * 500 + [(0.25, 0.75)] * 500
    venv = FingerTrajectoryVectorEnv(num_envs=1000, selectors=pairs)
    obs, _ = venv.reset(seed=0)
    np.testing.assert_array_equal(
        obs[[0, 499, 500, 999], :2], [[1.0, 0.0], [1.0, 0.0], [0.25, 0.75], [0.25, 0.75]]
    )
    assert all(np.all(venv.selectors[i] == pairs[i]) for i in (0, 999))
    # not 1000 fingers: the list is one stream
    stream = FingerTrajectoryVectorEnv(num_envs=3, selectors=pairs)
    np.testing.assert_array_equal(stream.selectors[2], np.array(pairs))
