"""The desired trajectories (SPEC §4), the selectors, and the 40 ms waypoint schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SPEC_L, spec_desired_joints, spec_fingertip

from finger_rl.errors import SelectorError
from finger_rl.tasks import trajectory as tr

NAMED = {
    "sinusoidal": (1.0, 0.0),
    "linear": (0.0, 1.0),
    "M2575": (0.25, 0.75),
    "M5050": (0.5, 0.5),
    "M7525": (0.75, 0.25),
}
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
    np.testing.assert_allclose(
        tr.desired_fingertip(weights, T, SPEC_L), spec_fingertip(ref_theta, SPEC_L), atol=1e-15
    )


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


# -- selector streams (SPEC §4, moving selectors) -----------------------------------------------------------
STEPS = np.arange(1, 1001)
TK = STEPS * 1e-3


def hand_stream(name):
    """The named streams' definitions restated (trajectory.STREAMS), sinusoidal -> linear."""
    if name == "ramp":
        c = TK.copy()  # from A at 0 to B at 1 s
    elif name == "swing":
        c = (1 - np.cos(2 * math.pi * TK / 0.5)) / 2
    elif name == "step":
        c = (STEPS >= 500).astype(float)
    return np.stack([1 - c, c], axis=1)


@pytest.mark.parametrize("name", ["ramp", "swing", "step"])
def test_named_streams_and_their_desired_angles(name):
    w = tr.selector_weights(name)
    assert w.shape == (1000, 2)
    np.testing.assert_allclose(w, hand_stream(name), rtol=0, atol=1e-15)
    # SPEC: theta_d(t_k) = w_s(k) theta_sin(t_k) + w_l(k) theta_lin(t_k), at every step
    theta = tr.desired_joints(w, TK)[0]
    ws, wl = w[:, :1], w[:, 1:]
    hand = ws * spec_desired_joints(1, 0, TK)[0] + wl * spec_desired_joints(0, 1, TK)[0]
    np.testing.assert_allclose(theta, hand, rtol=0, atol=1e-14)
    # the waypoints use the weights of their own instant t_j
    j = np.arange(40, 1001, 40)
    hand_points = spec_fingertip(hand[j - 1], SPEC_L)
    np.testing.assert_allclose(tr.waypoints(name, SPEC_L), hand_points, rtol=0, atol=1e-15)


def test_stream_ends_and_time_parameter():
    w = tr.selector_weights("ramp:linear->M5050@0.25")
    c = np.minimum(TK / 0.25, 1.0)
    np.testing.assert_allclose(w, np.stack([0.5 * c, 1 - 0.5 * c], axis=1), atol=1e-15)
    w = tr.selector_weights("step:0.3,0.7->sinusoidal@0.2")
    np.testing.assert_array_equal(w[:199], np.tile([0.3, 0.7], (199, 1)))
    np.testing.assert_array_equal(w[199:], np.tile([1.0, 0.0], (801, 1)))
    assert tr.selector_name(w) == "stream" and tr.selector_name(tr.selector_stream("M2575")) == "M2575"


def test_stream_between_steps_is_linear_and_derivatives_include_the_weights_change():
    w = tr.selector_weights("swing@0.3")
    t = np.array([0.1004, 0.5507, 0.9001])  # between knots
    k = np.floor(t / 1e-3).astype(int)
    frac = t / 1e-3 - k
    wt = w[k - 1] + frac[:, None] * (w[k] - w[k - 1])
    hand = wt[:, :1] * spec_desired_joints(1, 0, t)[0] + wt[:, 1:] * spec_desired_joints(0, 1, t)[0]
    np.testing.assert_allclose(tr.desired_joints(w, t)[0], hand, rtol=0, atol=1e-14)
    h = 1e-7  # central differences inside a segment
    q, v, a = tr.desired_joints(w, t)
    np.testing.assert_allclose(
        v, (tr.desired_joints(w, t + h)[0] - tr.desired_joints(w, t - h)[0]) / (2 * h), atol=1e-6
    )
    np.testing.assert_allclose(
        a, (tr.desired_joints(w, t + h)[1] - tr.desired_joints(w, t - h)[1]) / (2 * h), atol=1e-5
    )


@pytest.mark.parametrize("name", ["sinusoidal", "M2575", (0.3, 0.7)])
def test_constant_stream_equals_constant_selector(name):
    t = np.linspace(0, 1, 777)
    for a, b in zip(tr.desired_joints(tr.selector_stream(name), t), tr.desired_joints(name, t), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_stream_csv(tmp_path):
    w = hand_stream("swing")
    path = tmp_path / "stream.csv"
    path.write_text("w_s,w_l\n# a swing\n" + "".join(f"{float(a)!r},{float(b)!r}\n" for a, b in w))
    np.testing.assert_array_equal(tr.selector_weights(str(path)), w)
    np.testing.assert_array_equal(tr.selector_weights(path), w)
    (tmp_path / "short.csv").write_text("0.5,0.5\n" * 999)
    with pytest.raises(SelectorError, match="1000 rows"):
        tr.selector_weights(tmp_path / "short.csv")
    (tmp_path / "bad.csv").write_text("0.5,0.5\n" * 10 + "0.5,x\n" + "0.5,0.5\n" * 989)
    with pytest.raises(SelectorError, match="line 11"):
        tr.selector_weights(tmp_path / "bad.csv")
    (tmp_path / "neg.csv").write_text("0.5,0.5\n" * 10 + "-0.5,1.5\n" + "0.5,0.5\n" * 989)
    with pytest.raises(SelectorError, match=">= 0.*step 11"):
        tr.selector_weights(tmp_path / "neg.csv")
    with pytest.raises(SelectorError, match="not found"):
        tr.selector_weights(tmp_path / "missing.csv")


def _with(row, value):
    w = np.tile([0.5, 0.5], (1000, 1))
    w[row] = value
    return w


@pytest.mark.parametrize(
    "bad, match",
    [
        (_with(10, (-1e-3, 1.001)), ">= 0.*step 11"),
        (_with(999, (0.5, 0.5 + 2e-6)), "sum to 1.*step 1000"),
        (_with(3, (np.nan, 0.5)), "finite.*step 4"),
        (_with(3, (np.inf, 0.5)), "finite"),
        (np.full((999, 2), 0.5), "1000 rows"),
        (np.full((1000, 3), 1 / 3), "shape"),
        ("ramp:linear", "A->B"),
        ("ramp:linear->nope", "unknown selector"),
        ("swing@-1", "T must be"),
        ("step@1.5", "T must be"),
        ("ramp@x", "number of seconds"),
        ("ramp:ramp->linear", "constant"),
        ("zigzag", "unknown selector"),
    ],
)
def test_bad_streams(bad, match):
    with pytest.raises(SelectorError, match=match):
        tr.selector_weights(bad)
    assert issubclass(SelectorError, ValueError)


def test_stream_sum_tolerance():
    tr.selector_weights(_with(5, (0.5, 0.5 + 5e-7)))  # within 1e-6: accepted
