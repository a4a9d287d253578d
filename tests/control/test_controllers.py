"""The computed-torque reference controller, acting through the env's public step."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SPEC_L, spec_desired_joints, spec_fingertip

from finger_rl.control import controllers as ct
from finger_rl.tasks import env as fenv
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE

WEIGHTS = {"sinusoidal": (1.0, 0.0), "linear": (0.0, 1.0), "M5050": (0.5, 0.5)}
WAYPOINT_MS = np.arange(40, 1001, 40)


def run_episode(selector, scale):
    env = fenv.FingerTrajectoryEnv(selector=selector, scale=scale)
    ctrl = ct.ComputedTorqueController(selector, scale=scale)
    obs, _ = env.reset(seed=0)
    ctrl.reset()
    tips, actions, failed, steps = [], [], False, 0
    for _ in range(1000):
        action = ctrl(obs)
        actions.append(action)
        obs, _, term, trunc, info = env.step(action)
        steps += 1
        tips.append(spec_fingertip(obs[2:5], SPEC_L * scale))  # computed here, not taken from info
        if term:
            failed = True
            break
        if trunc:
            break
    return np.array(tips), np.array(actions), failed, steps


@pytest.mark.parametrize(
    "selector, scale", [("sinusoidal", 1.0), ("linear", 1.0), ("M5050", 0.9), ("linear", 1.25)]
)
def test_waypoint_error_under_half_a_millimetre(selector, scale):
    tips, actions, failed, steps = run_episode(selector, scale)
    assert not failed and steps == 1000
    ws, wl = WEIGHTS[selector]
    desired = spec_fingertip(spec_desired_joints(ws, wl, WAYPOINT_MS * 1e-3)[0], SPEC_L * scale)
    np.testing.assert_allclose(
        desired, tr.desired_fingertip(selector, WAYPOINT_MS * 1e-3, SPEC_L * scale), atol=1e-15
    )
    errors = np.linalg.norm(tips[WAYPOINT_MS - 1] - desired, axis=1)
    assert errors.max() < 0.5e-3, f"max waypoint error {errors.max() * 1e3:.3f} mm"
    # torques within the 0.1 N m limit, i.e. actions within [-1, 1], and finite
    assert np.all(np.isfinite(actions))
    assert np.abs(actions).max() <= 1.0 + 1e-12
    # the end point is within 0.5 mm of (-20.8, -25.6) mm x scale
    assert np.linalg.norm(tips[-1] - np.array([-20.8e-3, -25.6e-3]) * scale) < 0.5e-3


@pytest.mark.parametrize("selector", ["sinusoidal", "linear"])
def test_braked_reference_stays_inside_and_follows_path(selector):
    t = np.linspace(0, 1, 2001)
    q, v, a = ct.braked_reference(selector, t)
    qd = tr.desired_joints(selector, t)[0]
    lower, upper = np.array([math.pi / 2, 0, 0]), np.array([math.pi, math.pi / 2, math.pi / 2])
    assert np.all(q > lower) and np.all(q < upper)
    # equal to the desired path away from both edges (within 1e-6 rad)
    middle = (t > 0.05) & (t < 0.95)
    np.testing.assert_allclose(q[middle], qd[middle], rtol=0, atol=1e-6)
    # and the derivatives are those of q (central differences)
    h = 1e-7
    tt = np.linspace(0.001, 0.999, 200)
    qp, vp, _ = ct.braked_reference(selector, tt + h)
    qm, vm, _ = ct.braked_reference(selector, tt - h)
    _, v0, a0 = ct.braked_reference(selector, tt)
    np.testing.assert_allclose(v0, (qp - qm) / (2 * h), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(a0, (vp - vm) / (2 * h), rtol=1e-4, atol=1e-2)


def test_controller_reset_restarts_its_clock():
    ctrl = ct.ComputedTorqueController("linear")
    obs = np.array([0, 1, math.pi / 2, 0, 0, 0, 0, 0])
    first = ctrl(obs)
    for _ in range(5):
        ctrl(obs)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl(obs), first)
    ctrl.reset(selector="sinusoidal", scale=1.25)
    assert ctrl.dynamics.scale == 1.25
    np.testing.assert_array_equal(ctrl.selector, [1.0, 0.0])


@pytest.mark.parametrize("stream", ["ramp", "swing:linear->sinusoidal@0.4"])
def test_controller_follows_a_stream(stream):
    """The desired fingertip restated from SPEC §4 with the stream's weights at each waypoint."""
    w = tr.selector_stream(stream)
    env = fenv.FingerTrajectoryEnv(selector=stream)
    ctrl = ct.ComputedTorqueController(w)
    obs, _ = env.reset()
    tips = []
    for _ in range(1000):
        obs, _, term, trunc, _ = env.step(ctrl(obs))
        assert not term
        tips.append(spec_fingertip(obs[2:5], SPEC_L))
    t = WAYPOINT_MS * 1e-3
    ws, wl = w[WAYPOINT_MS - 1, :1], w[WAYPOINT_MS - 1, 1:]
    desired = spec_fingertip(
        ws * spec_desired_joints(1, 0, t)[0] + wl * spec_desired_joints(0, 1, t)[0], SPEC_L
    )
    errors = np.linalg.norm(np.array(tips)[WAYPOINT_MS - 1] - desired, axis=1)
    assert errors.max() < 0.5e-3, f"max waypoint error {errors.max() * 1e3:.3f} mm"


def test_controllers_of_the_same_settings_share_each_steps_reference_and_act_as_if_alone():
    """The reference at each step is computed once per (selector, margin, beta) and shared; what
    a controller does is what torque(q, v, t) computes afresh, whatever changed in between."""
    rng = np.random.default_rng(3)
    margin = (1.2e-3, 1.3e-3)  # settings of this test's own: their table starts empty
    first, second = (ct.ComputedTorqueController("sinusoidal", scale=s, margin=margin) for s in (1.0, 1.2))
    computed = ct.step_references(first.selector, margin, first.beta)[1]
    assert not computed.any()
    for controller, changes in (
        (first, {}),
        (second, {}),
        (first, {"selector": "linear"}),
        (first, {"margin": 0.01}),
    ):
        controller.reset(selector=changes.get("selector"))
        controller.margin = changes.get("margin", controller.margin)
        for k in range(60):
            obs = np.r_[0.5, 0.5, rng.uniform(0.0, 1.5, 3), rng.normal(0, 2, 3)]
            expected = controller.torque(obs[2:5], obs[5:8], (k + 0.5) * tr.CONTROL_DT) / TORQUE_SCALE
            assert np.array_equal(controller(obs), expected), (changes, k)
    assert computed[:60].all() and not computed[60:].any()  # the sinusoidal rows: filled once, by the first
    with pytest.raises(ValueError):  # in place, an edit would change what others sharing the table read
        second.selector[0] = 0.5
    mine = np.array([0.5, 0.5])
    second.selector = mine  # assigned: the controller follows a read-only copy of it
    second.reset()
    expected = second.torque(np.full(3, 0.4), np.zeros(3), 0.5 * tr.CONTROL_DT) / TORQUE_SCALE
    mine[:] = (0.0, 1.0)
    assert np.array_equal(second(np.r_[0.5, 0.5, np.full(3, 0.4), np.zeros(3)]), expected)
    for i in range(ct.SHARED_REFERENCES + 1):  # only the most recent settings are kept
        ct.step_references(first.selector, first.margin, 1000.0 + i)
    assert not ct.step_references(first.selector, margin, first.beta)[1].any()
    assert len(ct._shared) == ct.SHARED_REFERENCES
