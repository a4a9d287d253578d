"""The hardware options of the envs: action_lag (a first-order actuator), joint_friction
(stick-slip Coulomb friction), gravity_angle (gravity turned in the plane) and the bounded
observation_delay; their validation, their draws, and the vector env equal to single envs."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.model import finger as fg
from finger_rl.sim import actuator as ac
from finger_rl.sim import dynamics as dy
from finger_rl.sim import variations as va
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

MID = (fg.JOINT_LOWER + fg.JOINT_UPPER) / 2


# -- action_lag ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lag_ms", [5.0, 20.0])
def test_lag_follows_the_first_order_formula_on_a_known_command_sequence(lag_ms):
    env = FingerTrajectoryEnv(action_lag=lag_ms)
    env.reset()
    env.set_state(MID, np.zeros(3))
    commands = np.array(
        [[0.3, 0.1, 0.05], [0.3, 0.1, 0.05], [-0.2, 0.0, 0.1], [0.0, 0.0, 0.0], [0.5, -0.1, 0.0]]
    )
    gain = 1.0 - math.exp(-1.0 / lag_ms)
    applied = np.zeros(3)  # the lag starts at zero torque
    for a in commands:
        applied = applied + gain * (0.1 * a - applied)
        _, _, term, _, info = env.step(a)
        np.testing.assert_allclose(info["torque"], applied, rtol=0, atol=1e-15)
        assert not term


def test_lag_acts_before_the_gravity_compensation_and_zero_means_none():
    env = FingerTrajectoryEnv(action_lag=10.0, gravity_compensation=True)
    env.reset()
    env.set_state(MID, np.zeros(3))
    q, _ = env.get_state()
    _, _, _, _, info = env.step(np.array([0.2, 0.0, 0.0]))
    expected = np.clip((1 - math.exp(-0.1)) * np.array([0.02, 0.0, 0.0]) + env.dynamics.gravity(q), -0.1, 0.1)
    np.testing.assert_allclose(info["torque"], expected, rtol=0, atol=1e-15)
    # tau = 0: no lag, the very numbers of the env without the option
    plain, zero = FingerTrajectoryEnv(), FingerTrajectoryEnv(action_lag=0.0)
    ctrl = ComputedTorqueController()
    obs, _ = plain.reset()
    zero.reset()
    for _ in range(50):
        a = ctrl(obs)
        obs, *_ = plain.step(a)
        np.testing.assert_array_equal(zero.step(a)[0], obs)


def test_the_lag_restarts_from_zero_torque_at_reset():
    env = FingerTrajectoryEnv(action_lag=10.0)
    for _ in range(2):
        env.reset()
        env.set_state(MID, np.zeros(3))
        _, _, _, _, info = env.step(np.ones(3))
        np.testing.assert_allclose(info["torque"], 0.1 * (1 - math.exp(-0.1)) * np.ones(3), rtol=1e-15)


# -- joint_friction ------------------------------------------------------------------------------------------
def test_friction_holds_a_finger_the_other_torques_cannot_move():
    env = FingerTrajectoryEnv(joint_friction=1e-3, gravity_compensation=True)
    env.reset()
    env.set_state(MID, np.zeros(3))
    for _ in range(50):  # 0.5 mN m on every joint, under the 1 mN m of friction
        env.step(np.full(3, 0.005))
    q, v = env.get_state()
    np.testing.assert_array_equal(q, MID)
    np.testing.assert_array_equal(v, np.zeros(3))


def test_friction_lets_a_stronger_torque_slide_the_joint_against_it():
    free, rough = (FingerTrajectoryEnv(joint_friction=f, gravity_compensation=True) for f in (0.0, 2e-3))
    for env in (free, rough):
        env.reset()
        env.set_state(MID, np.zeros(3))
        for _ in range(20):
            env.step(np.array([0.05, 0.0, 0.0]))  # 5 mN m on joint 1
    (_, v_free), (_, v_rough) = free.get_state(), rough.get_state()
    assert 0 < v_rough[0] < v_free[0]


def test_friction_stops_a_coasting_joint_without_reversing_it():
    env = FingerTrajectoryEnv(joint_friction=1e-4, gravity_compensation=True)
    env.reset()
    env.set_state(MID, np.array([0.0, 0.0, 5.0]))
    velocities = []
    for _ in range(300):
        env.step(np.zeros(3))
        velocities.append(env.get_state()[1][2])
    velocities = np.array(velocities)
    assert np.all(velocities >= 0.0)  # friction never pushes it back
    stopped = int(np.argmax(velocities == 0.0))
    assert 10 < stopped < 100 and np.all(velocities[stopped:] == 0.0)  # at rest it stays, no chatter
    assert np.all(np.diff(velocities[: stopped + 1]) <= 0)


def test_stick_slip_solution_meets_its_conditions():
    rng = np.random.default_rng(3)
    d = dy.FingerDynamics()
    for _ in range(20):
        q = rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER)
        v = rng.normal(0.0, 0.01, 3) * rng.integers(0, 2, 3)
        minv = np.linalg.inv(d.mass_matrix(q))
        a_free = d.aba(q, v, rng.normal(0.0, 3e-3, 3))
        f = rng.uniform(0.0, 5e-3, 3)
        tau, stuck = ac.coulomb_friction(a_free[None], minv[None], v[None], f[None])
        tau, stuck = tau[0], stuck[0]
        v_end = v + 1e-3 * (a_free + minv @ tau)
        assert np.all(np.abs(tau) <= f + 1e-12)
        np.testing.assert_allclose(v_end[stuck], 0.0, atol=1e-12)
        slide = ~stuck & (f > 0)
        np.testing.assert_allclose(tau[slide], -f[slide] * np.sign(v_end[slide]), rtol=1e-9)


# -- gravity_angle -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("angle", [math.pi / 2, math.pi, -0.7])
def test_turned_gravity_equals_a_model_with_gravity_turned(angle):
    """The env's theta1 shift (with the joint-1 spring's correction) is Pinocchio with the gravity
    vector R(phi) (0, -g): counterclockwise, pi/2 along +x0."""
    env = FingerTrajectoryEnv(gravity_angle=angle, stiffness="physiological", damping="physiological")
    env.reset()
    q0, v0 = MID + 0.1, np.array([0.3, -0.2, 0.5])
    env.set_state(q0, v0)
    a = np.array([0.1, -0.05, 0.02])
    env.step(a)
    turned = pin.Model(env.dynamics.nominal_model)
    turned.gravity.linear = np.array([fg.GRAVITY * math.sin(angle), -fg.GRAVITY * math.cos(angle), 0.0])
    ref = dy.FingerDynamics(damping="physiological", stiffness="physiological")
    ref.set_model(turned)
    q, v = ref.generic_step(q0, v0, 0.1 * a)
    np.testing.assert_allclose(env.get_state()[0], q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env.get_state()[1], v, rtol=0, atol=1e-9)


def test_gravity_angle_zero_is_the_model_itself():
    plain, zero = FingerTrajectoryEnv(), FingerTrajectoryEnv(gravity_angle=0.0)
    ctrl = ComputedTorqueController()
    obs, _ = plain.reset()
    zero.reset()
    for _ in range(30):
        a = ctrl(obs)
        obs, *_ = plain.step(a)
        np.testing.assert_array_equal(zero.step(a)[0], obs)


# -- the errors at the waypoints use the true state ------------------------------------------------------
def test_reward_and_errors_use_the_true_state_under_delay():
    env, twin = FingerTrajectoryEnv(observation_delay=5), FingerTrajectoryEnv()
    env.reset()
    twin.reset()
    ctrl = ComputedTorqueController()
    obs = twin.reset()[0]
    for _ in range(40):
        a = ctrl(obs)
        obs, r, *_, info = twin.step(a)
        _, r_delayed, *_, info_delayed = env.step(a)
        assert r_delayed == r and info_delayed["error"] == info["error"]


# -- ranges and validation -----------------------------------------------------------------------------------
def test_ranges_draw_per_episode_within_bounds():
    env = FingerTrajectoryEnv(action_lag=(5.0, 20.0), joint_friction=(0.0, 3e-3), gravity_angle=(-0.5, 0.5))
    draws = [env.reset(seed=s)[1]["variation"] for s in range(6)]
    lags = [d["action_lag"] for d in draws]
    assert all(5.0 <= x <= 20.0 for x in lags) and len(set(lags)) == 6
    assert all(0 <= f <= 3e-3 for d in draws for f in d["joint_friction"])
    assert all(-0.5 <= d["gravity_angle"] <= 0.5 for d in draws)
    assert env.reset(seed=2)[1]["variation"] == draws[2]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"action_lag": -1.0}, "action_lag"),
        ({"action_lag": math.nan}, "action_lag"),
        ({"action_lag": 31.0}, "action_lag"),
        ({"action_lag": (20.0, 5.0)}, "lo <= hi"),
        ({"action_lag": (1.0, 2.0, 3.0)}, "action_lag"),
        ({"joint_friction": -1e-3}, "joint_friction"),
        ({"joint_friction": 6e-3}, "joint_friction"),
        ({"joint_friction": (1e-3, 1e-3, 1e-3, 1e-3)}, "joint_friction.*shape"),
        ({"joint_friction": math.nan}, "joint_friction"),
        ({"gravity_angle": 4.0}, "gravity_angle"),
        ({"gravity_angle": math.inf}, "gravity_angle"),
        ({"observation_delay": 11}, "observation_delay"),
    ],
)
def test_bad_hardware_values_are_one_line_errors(kwargs, match):
    for make in (
        lambda: FingerTrajectoryEnv(**kwargs),
        lambda: FingerTrajectoryEnv().reset(options=kwargs),
        lambda: FingerTrajectoryVectorEnv(num_envs=2, **kwargs),
        lambda: FingerTrajectoryVectorEnv(num_envs=2, finger_options=[{}, kwargs]),
    ):
        with pytest.raises(va.VariationError, match=match) as err:
            make()
        assert "\n" not in str(err.value)


# -- batched == single ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("gravity_compensation", [False, True])
def test_vector_env_with_hardware_options_equals_single_envs(gravity_compensation):
    own = [
        {"action_lag": 10.0, "observation_delay": 3},
        {"joint_friction": (1e-3, 3e-3, 5e-3), "mass_factors": (1.2, 0.9, 1.1)},
        {"gravity_angle": (-math.pi, math.pi), "stiffness": "physiological", "scale": 1.2},
        {"action_lag": (5.0, 20.0), "joint_friction": 2e-3, "gravity_angle": 0.4, "action_delay": 1},
        {},
    ]
    n = len(own)
    venv = FingerTrajectoryVectorEnv(
        num_envs=n,
        selectors=["sinusoidal", "linear", "M5050", "linear", "sinusoidal"],
        finger_options=own,
        gravity_compensation=gravity_compensation,
    )
    singles = [venv.sub_env(i) for i in range(n)]
    vobs, vinfo = venv.reset(seed=5)
    obs = [env.reset(seed=5 + i) for i, env in enumerate(singles)]
    assert vinfo["variation"] == [o[1]["variation"] for o in obs]
    obs = np.array([o[0] for o in obs])
    ctrls = [ComputedTorqueController() for _ in range(n)]
    for c, env in zip(ctrls, singles, strict=True):
        c.reset(selector=env.selector, variation=env.variation)
    alive = np.ones(n, bool)
    for _ in range(120):
        actions = np.array([c(o) for c, o in zip(ctrls, obs, strict=True)])
        if gravity_compensation:
            actions *= 0.2
        rows = [env.step(a) if ok else None for env, a, ok in zip(singles, actions, alive, strict=True)]
        vobs, vreward, vterm, vtrunc, vinfo = venv.step(actions)
        for i, row in enumerate(rows):
            if row is None:
                continue
            np.testing.assert_allclose(vobs[i], row[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(vreward[i], row[1], rtol=0, atol=1e-12)
            np.testing.assert_allclose(vinfo["torque"][i], row[4]["torque"], rtol=0, atol=1e-15)
            alive[i] = not (row[2] or row[3])
        obs = vobs
    assert alive[[0, 1, 4]].all()  # the comparison ran through their episodes' start


# -- the single env's float step == the batched numpy rule (Joints) --------------------------------------
class _JointsEnv(FingerTrajectoryEnv):
    """The single env's step through ac.Joints as a batch of one (numpy): the general path the
    float one (ac.Joint) must give the same numbers as."""

    def reset(self, **kwargs):
        out = super().reset(**kwargs)
        self._general = ac.Joints(1)
        self._general.set(0, self.variation)
        return out

    def step(self, action):
        joints, d = self._general, self.dynamics
        t = 0.1 * np.clip(np.asarray(action, float), -1.0, 1.0)
        t = joints.lagged(t[None], 0)[0]
        if self.gravity_compensation:
            t = np.clip(t + joints.gravity(lambda q: d.gravity(q[0])[None], self._q[None])[0], -0.1, 0.1)

        def step(q, v, tau):
            q, v = d.step_floats(q[0].tolist(), v[0].tolist(), tau[0].tolist())
            return np.array([q]), np.array([v])

        def aba(q, v, tau):
            return d.aba(q[0], v[0], tau[0])[None]

        q, v = joints.step(
            step, aba, d.damping[None], d.stiffness[None], self._q[None], self._v[None], t[None]
        )
        self._q, self._v = q[0], v[0]
        self._k += 1
        return t


@pytest.mark.parametrize(
    "kwargs",
    [
        {"action_lag": 10.0},
        {"action_lag": 25.0, "gravity_compensation": True},
        {"joint_friction": 3e-3},
        {"joint_friction": (1e-3, 3e-3, 5e-3), "damping": "physiological", "gravity_compensation": True},
        {"gravity_angle": math.pi / 2},
        {"gravity_angle": -0.7, "stiffness": "physiological", "gravity_compensation": True},
        {
            "action_lag": 10.0,
            "joint_friction": 3e-3,
            "gravity_angle": 0.4,
            "scale": 1.2,
            "gravity_compensation": True,
        },
    ],
)
def test_single_env_float_step_equals_the_joints_step_bit_for_bit(kwargs):
    """Over a whole episode (or until the finger leaves its range) of a computed-torque controller's
    actions, scaled so the hardware options matter: the same state and torque, bit for bit."""
    fast, general = FingerTrajectoryEnv(**kwargs), _JointsEnv(**kwargs)
    obs, _ = fast.reset(seed=1)
    general.reset(seed=1)
    ctrl = ComputedTorqueController()
    ctrl.reset(selector=fast.selector, variation=fast.variation)
    steps = stuck = 0
    for _ in range(1000):
        a = 0.5 * ctrl(obs)
        obs, _, term, trunc, info = fast.step(a)
        torque = general.step(a)
        steps += 1
        stuck += int((fast.get_state()[1] == 0.0).any())
        np.testing.assert_array_equal(info["torque"], torque)
        np.testing.assert_array_equal(fast.get_state()[0], general.get_state()[0])
        np.testing.assert_array_equal(fast.get_state()[1], general.get_state()[1])
        if term or trunc:
            break
    assert steps >= 300
    assert (stuck > 50) == ("joint_friction" in kwargs)  # friction's cases stick at times, the others never
