"""The desired trajectories (SPEC §4), the selectors, and the 40 ms waypoint schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import SPEC_L, spec_desired_joints, spec_fingertip
from finger_rl import trajectory as tr
from finger_rl.errors import SelectorError

NAMED = {"sinusoidal": (1.0, 0.0), "linear": (0.0, 1.0), "M2575": (0.25, 0.75), "M5050": (0.5, 0.5), "M7525": (0.75, 0.25)}
T = np.linspace(0.0, 1.0, 1001)


@pytest.mark.parametrize("name", NAMED)
def test_named_selectors(name):
    np.testing.assert_array_equal(tr.selector_weights(name), NAMED[name])
    assert tr.selector_name(NAMED[name]) == name


@pytest.mark.parametrize("selector", ["sinusoidal", "linear"])
def test_end_points(selector):
    theta0, _, _ = tr.desired_joints(selector, 0.0)
    theta1, _, _ = tr.desired_joints(selector, 1.0)
    np.testing.assert_allclose(theta0, [math.pi / 2, 0, 0], atol=1e-15)
    np.testing.assert_allclose(theta1, [math.pi, math.pi / 2, math.pi / 2], atol=1e-15)
    np.testing.assert_allclose(tr.desired_fingertip(selector, 0.0, SPEC_L), [0.0, 95.4e-3], atol=1e-15)
    np.testing.assert_allclose(tr.desired_fingertip(selector, 1.0, SPEC_L), [-20.8e-3, -25.6e-3], atol=1e-15)


def test_end_velocities():
    # linear: pi/2 rad/s throughout, still moving at the end
    _, v0, _ = tr.desired_joints("linear", 0.0)
    _, v1, _ = tr.desired_joints("linear", 1.0)
    np.testing.assert_allclose(v0, [math.pi / 2] * 3, atol=1e-15)
    np.testing.assert_allclose(v1, [math.pi / 2] * 3, atol=1e-15)
    # sinusoidal: pi^2/4 at the start, at rest at the end
    _, v0, _ = tr.desired_joints("sinusoidal", 0.0)
    _, v1, _ = tr.desired_joints("sinusoidal", 1.0)
    np.testing.assert_allclose(v0, [math.pi**2 / 4] * 3, atol=1e-15)
    np.testing.assert_allclose(v1, [0.0] * 3, atol=1e-15)


@pytest.mark.parametrize("weights", list(NAMED.values()) + [(0.3, 0.7), (0.9, 0.1)])
def test_paths_match_spec_and_mix_as_blends(weights):
    ws, wl = weights
    theta, theta_dot, theta_ddot = tr.desired_joints(weights, T)
    assert theta.shape == theta_dot.shape == theta_ddot.shape == (len(T), 3)
    ref_theta, ref_dot = spec_desired_joints(ws, wl, T)
    np.testing.assert_allclose(theta, ref_theta, rtol=0, atol=1e-14)
    np.testing.assert_allclose(theta_dot, ref_dot, rtol=0, atol=1e-13)
    # a mixture is the blend of the two pure paths, angle by angle
    sin_path = tr.desired_joints("sinusoidal", T)[0]
    lin_path = tr.desired_joints("linear", T)[0]
    np.testing.assert_allclose(theta, ws * sin_path + wl * lin_path, rtol=0, atol=1e-14)
    # derivatives are consistent: central differences of theta and theta_dot
    h = 1e-6
    tt = np.linspace(0.05, 0.95, 19)
    fd_v = (tr.desired_joints(weights, tt + h)[0] - tr.desired_joints(weights, tt - h)[0]) / (2 * h)
    fd_a = (tr.desired_joints(weights, tt + h)[1] - tr.desired_joints(weights, tt - h)[1]) / (2 * h)
    np.testing.assert_allclose(tr.desired_joints(weights, tt)[1], fd_v, rtol=0, atol=1e-7)
    np.testing.assert_allclose(tr.desired_joints(weights, tt)[2], fd_a, rtol=0, atol=1e-6)
    # the whole path stays in the joint range
    assert np.all(theta >= np.array([math.pi / 2, 0, 0]) - 1e-15)
    assert np.all(theta <= np.array([math.pi, math.pi / 2, math.pi / 2]) + 1e-15)
    np.testing.assert_allclose(tr.desired_fingertip(weights, T, SPEC_L), spec_fingertip(ref_theta, SPEC_L), atol=1e-15)


def test_waypoint_time_schedule():
    steps = np.arange(1, 1001)
    t = tr.waypoint_time(steps)
    # SPEC §4: target during step k is the desired position at 40 ms * ceil(k / 40)
    expected = np.array([0.04 * math.ceil(k / 40) for k in steps])
    np.testing.assert_allclose(t, expected, rtol=0, atol=1e-15)
    changes = steps[1:][np.diff(t) != 0]
    np.testing.assert_array_equal(changes, np.arange(41, 1000, 40))
    assert t[0] == pytest.approx(0.04) and t[39] == pytest.approx(0.04) and t[40] == pytest.approx(0.08)
    assert t[-1] == pytest.approx(1.0)
    np.testing.assert_array_equal(tr.WAYPOINT_STEPS, np.arange(40, 1001, 40))
    assert len(tr.WAYPOINT_STEPS) == 25


@pytest.mark.parametrize("selector", ["sinusoidal", "M5050"])
def test_waypoints(selector):
    w = tr.waypoints(selector, SPEC_L * 1.1)
    assert w.shape == (25, 2)
    ws, wl = NAMED[selector]
    ref = spec_fingertip(spec_desired_joints(ws, wl, np.arange(1, 26) * 0.04)[0], SPEC_L * 1.1)
    np.testing.assert_allclose(w, ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(w[-1], np.array([-20.8e-3, -25.6e-3]) * 1.1, atol=1e-15)


@pytest.mark.parametrize(
    "bad, match",
    [
        ("diagonal", "unknown selector"),
        ("Sinusoidal", "unknown selector"),
        ((-0.5, 1.5), ">= 0"),
        ((0.5, 0.6), "sum to 1"),
        ((0.2, 0.2), "sum to 1"),
        ((float("nan"), 1.0), "finite"),
        ((float("inf"), 0.0), "finite"),
        ((1.0,), "two"),
        ((0.3, 0.3, 0.4), "two"),
        (None, "selector"),
        ((("a", "b")), "selector"),
    ],
)
def test_bad_selectors(bad, match):
    with pytest.raises(SelectorError, match=match):
        tr.selector_weights(bad)
    with pytest.raises(ValueError):
        tr.desired_joints(bad, 0.5)


def test_parse_selector():
    np.testing.assert_allclose(tr.parse_selector("0.3,0.7"), [0.3, 0.7])
    np.testing.assert_array_equal(tr.parse_selector("linear"), [0, 1])
    with pytest.raises(SelectorError, match="numbers"):
        tr.parse_selector("a,b")
    with pytest.raises(SelectorError, match="sum to 1"):
        tr.parse_selector("0.3,0.3")
