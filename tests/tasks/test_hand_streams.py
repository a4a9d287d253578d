"""Selector streams on the hand: each digit's selector may move, with the finger's meaning
(finger_rl.tasks.trajectory): the definition against a hand computation, the computed-torque reference
on a ramp, bad streams refused, batched = single, the shipped policy on a stream, the CLI.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import SPEC_L, assert_batched_equals_singles, run_cli, spec_desired_joints, spec_fingertip

from finger_rl.agents import hand_learned as learned
from finger_rl.control.hand_controllers import HandComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.eval import hand_evaluate as he
from finger_rl.model import hand as an
from finger_rl.tasks import hand_task as task
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.hand_env import HandTrajectoryEnv, HandTrajectoryVectorEnv

# Measured (README, "The whole hand"): the computed-torque reference on "ramp" at the 8 hand
# scales 0.9-1.25, worst digit 0.121 mm mean waypoint error (middle finger; constant selectors
# 0.107 mm at scale 1).
CT_RAMP_BOUND_MM = 0.15
# Measured: the shipped policy (trained on constant selectors only) on "ramp" at hand scale 1,
# worst digit 7.96 mm (middle); on constant selectors it stays under 0.51 mm.
LEARNED_RAMP_BOUND_MM = 9.0
THUMB_END = np.radians([25.0, 25.0, 35.0, 55.0])  # task.THUMB_PATH_END, restated
PER_DIGIT = {"index": "ramp", "thumb": "swing:linear->M5050@0.25"}  # the rest: sinusoidal


def ramp_weights(t):
    """ "ramp" = sinusoidal -> linear over T = 1 s: w(t) = A + min(t / T, 1) (B - A) = (1 - t, t)."""
    return 1.0 - t, t


def swing_weights(t):
    """ "swing:linear->M5050@0.25": w = A + (1 - cos(2 pi t / 0.25)) / 2 (B - A),
    A = (0, 1), B = (0.5, 0.5)."""
    c = (1.0 - np.cos(2.0 * math.pi * t / 0.25)) / 2.0
    return 0.5 * c, 1.0 - 0.5 * c


def test_stream_definition_against_a_hand_computation():
    table = task.selector_table(PER_DIGIT)
    k = np.arange(1, tr.EPISODE_STEPS + 1)
    t = k * tr.CONTROL_DT
    q = task.desired_joints(table, t)[0]
    # index: theta_d(t_k) = w_s(k) theta_sin(t_k) + w_l(k) theta_lin(t_k), the weights in force at t_k
    ws, wl = ramp_weights(t)
    expected = spec_desired_joints(ws[:, None], wl[:, None], t[:, None])[0][:, 0]
    assert np.abs(q[:, an.DOF_SLICES["index"]] - expected).max() < 1e-12
    # thumb: THUMB_PATH_END (w_s(k) sin(pi t_k / 2) + w_l(k) t_k)
    ws, wl = swing_weights(t)
    assert (
        np.abs(
            q[:, an.DOF_SLICES["thumb"]] - THUMB_END * (ws * np.sin(math.pi * t / 2) + wl * t)[:, None]
        ).max()
        < 1e-12
    )
    # a digit without a stream: its constant path
    assert np.abs(q[:, an.DOF_SLICES["ring"]] - spec_desired_joints(1.0, 0.0, t)[0]).max() < 1e-12
    # between steps the weights are linear (the ramp's w' = (-1, 1) /s); the rate includes their change:
    # theta_d' = w_s' theta_sin + w_l' theta_lin + w_s theta_sin' + w_l theta_lin'
    mid = t[:-1] + 0.5e-3
    v = task.desired_joints(table, mid)[1][:, an.DOF_SLICES["index"]]
    (sin_q, sin_v), (lin_q, lin_v) = spec_desired_joints(1.0, 0.0, mid), spec_desired_joints(0.0, 1.0, mid)
    ws, wl = ramp_weights(mid)
    assert np.abs(v - (-sin_q + lin_q + ws[:, None] * sin_v + wl[:, None] * lin_v)).max() < 1e-9


def test_targets_and_observation_follow_the_stream():
    """The target during step k uses the weights of its own instant t_j = 40 ms ceil(k / 40); the
    observation after k steps carries each digit's w(k + 1)."""
    env = HandTrajectoryEnv(selector=PER_DIGIT)
    ct = HandComputedTorqueController(selector=PER_DIGIT)
    obs, _ = env.reset()
    for k in range(1, 81):
        assert obs[3:5] == pytest.approx(ramp_weights(k * 1e-3), abs=1e-12)  # index w(k), before step k
        assert obs[1:3] == pytest.approx(swing_weights(k * 1e-3), abs=1e-12)  # thumb
        assert tuple(obs[5:7]) == (1.0, 0.0)  # middle: sinusoidal
        obs, _, terminated, _, info = env.step(ct(obs))
        assert not terminated
        if k in (
            41,
            80,
        ):  # both target the index's desired fingertip at t_j = 80 ms with w(80) = (0.92, 0.08)
            theta = spec_desired_joints(*ramp_weights(0.08), 0.08)[0]  # index base at the origin, Table 1
            assert info["targets"][1] == pytest.approx([*spec_fingertip(theta, SPEC_L), 0.0], abs=1e-12)


def test_computed_torque_tracks_a_ramp_on_every_digit():
    hands = [an.Hand(0.9), an.Hand(1.25)]
    ct = HandComputedTorqueController(hands=hands, selector=["ramp"] * 2)
    for ro in he.batched_rollouts(lambda obs, scales: ct(obs), hands, ["ramp"] * 2):
        m = he.metrics(ro)
        assert m["completed"], he.table([("ramp", ro["hand"].scale, m)])
        assert max(d["mean_mm"] for d in m["digits"].values()) <= CT_RAMP_BOUND_MM, he.table(
            [("ramp", ro["hand"].scale, m)]
        )


def _broken(row, weights):
    w = tr.selector_stream("ramp")
    w[row] = weights
    return w


@pytest.mark.parametrize(
    "stream, message",
    [
        (_broken(10, (-0.1, 1.1)), "must be >= 0, got (-0.1, 1.1) at step 11"),
        (_broken(499, (0.5, 0.6)), "must sum to 1, got (0.5, 0.6) (sum 1.1) at step 500"),
        (np.full((999, 2), 0.5), "needs 1000 rows"),
        (np.full((1000, 3), 1 / 3), "shape (1000, 3)"),
        (np.full((5, 999, 2), 0.5), "shape (5, 999, 2)"),
        ("ramp:linear->nowhere", "unknown selector 'nowhere'"),
    ],
)
@pytest.mark.parametrize("where", ["all digits", "one digit", "reset", "batched"])
def test_bad_streams_one_line_error(stream, message, where):
    with pytest.raises(FingerRLError) as exc:
        if where == "all digits":
            HandTrajectoryEnv(selector=stream)
        elif where == "one digit":
            HandTrajectoryEnv(selector={"ring": stream})
        elif where == "reset":
            HandTrajectoryEnv().reset(options={"selector": stream})
        else:
            HandTrajectoryVectorEnv(2, selectors=["linear", stream])
    text = str(exc.value)
    assert message in text and "\n" not in text, text
    if where == "one digit" and np.ndim(stream) < 3:
        assert text.startswith("ring selector:"), text


def test_bad_stream_file(tmp_path):
    path = tmp_path / "short.csv"
    path.write_text("w_s,w_l\n" + "1,0\n" * 10)
    with pytest.raises(FingerRLError) as exc:
        HandComputedTorqueController(selector={"little": str(path)})
    assert "needs 1000 rows" in str(exc.value) and "\n" not in str(exc.value)


def test_batched_equals_single_with_streams():
    array = np.column_stack([np.linspace(0.2, 0.9, 1000), np.linspace(0.8, 0.1, 1000)])
    selectors = ["ramp", {"thumb": "step@0.05", "middle": array, "little": (0.3, 0.7)}, array]
    scales = [0.9, 1.25, 1.0]
    vec = HandTrajectoryVectorEnv(3, selectors=selectors, scales=scales)
    batched_ct = HandComputedTorqueController(hands=[an.Hand(s) for s in scales], selector=selectors)
    singles = [HandTrajectoryEnv(s, c) for s, c in zip(selectors, scales, strict=True)]
    drivers = [HandComputedTorqueController(s, c) for s, c in zip(selectors, scales, strict=True)]
    first, last = assert_batched_equals_singles(vec, singles, drivers, 90, "targets", batched_ct)
    moved = np.abs(last[:, 1:11] - first[:, 1:11]).max(axis=1)
    assert (moved > 0.05).all(), moved  # every hand's observed weights moved with its stream


def test_shipped_policy_on_a_ramp():
    """Trained on constant selectors only, the shipped policy reads the stream's current weights
    from the observation: it completes the ramp, less precisely (README: all 8 scales)."""
    ro = he.rollout(learned.load("shipped"), "ramp", 1.0)
    m = he.metrics(ro)
    assert m["completed"], he.table([("ramp", 1.0, m)])
    assert max(d["mean_mm"] for d in m["digits"].values()) <= LEARNED_RAMP_BOUND_MM, he.table(
        [("ramp", 1.0, m)]
    )


def test_cli_per_digit_streams(tmp_path):
    result = run_cli(
        "evaluate",
        "--hand",
        "--controller",
        "computed-torque",
        "--scale",
        "1.0",
        "--selector",
        "linear",
        "--finger-selector",
        "index=ramp",
        "--finger-selector",
        "thumb=swing:linear->M5050@0.25",
        "--out",
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    data = json.loads((tmp_path / "hand_results.json").read_text())
    assert data["finger_selectors"] == {"index": "ramp", "thumb": "swing:linear->M5050@0.25"}
    assert data["completed"] == 1 and data["worst_long_finger_mm"] <= CT_RAMP_BOUND_MM
    bad = run_cli(
        "evaluate",
        "--hand",
        "--controller",
        "computed-torque",
        "--finger-selector",
        "ring=ramp@2",
        "--out",
        tmp_path,
    )
    assert bad.returncode == 2 and "ring:" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
