"""`finger_rl/HandTrajectory-v0`: Gymnasium's checker, bad options, the reward per fingertip,
batched = single, and the controllers' goals (quick versions: fewer scales than the README's).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import (
    RunsAShell,
    assert_batched_equals_singles,
    run_cli,
    spec_desired_joints,
    spec_failure_reward,
    spec_tracking_reward,
)
from gymnasium.utils.env_checker import check_env

import finger_rl  # noqa: F401  (registers the envs)
from finger_rl.agents import hand_learned as learned
from finger_rl.control.hand_controllers import HandComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.eval import hand_evaluate as he
from finger_rl.model import hand as an
from finger_rl.tasks.hand_env import HandTrajectoryEnv, HandTrajectoryVectorEnv

HAND_ID = "finger_rl/HandTrajectory-v0"
THUMB_BOUND_MM = 0.5  # the learned thumb's goal, justified in README ("The whole hand")


def test_gymnasium_check_env():
    env = gym.make(HAND_ID)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (43,) and env.action_space.shape == (16,)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert set(info) >= {"rewards", "errors", "fingertips", "targets", "failed_digits", "failure"}
    assert reward == pytest.approx(info["rewards"].sum())


@pytest.mark.parametrize(
    "kwargs, options, message",
    [
        ({}, {"speed": 2}, "unknown reset options"),
        ({}, {"selector": "zigzag"}, "unknown selector"),
        ({}, {"selector": {"pinky": "linear"}}, "unknown digit"),
        ({}, {"scale": 7}, "scale"),
        ({}, {"finger_scales": {"ring": -1}}, "ring"),
        ({}, {"finger_scales": {"toe": 1.0}}, "unknown digit"),
        ({"selector": (0.7, 0.7)}, None, "sum to 1"),
    ],
)
def test_bad_options_one_line_error(kwargs, options, message):
    with pytest.raises(FingerRLError) as exc:
        env = HandTrajectoryEnv(**kwargs)
        env.reset(options=options)
    text = str(exc.value)
    assert message in text and "\n" not in text


def test_bad_actions_and_step_after_the_end():
    env = HandTrajectoryEnv()
    env.reset()
    for bad in (np.full(16, np.nan), np.zeros(3)):
        with pytest.raises(FingerRLError, match="action"):
            env.step(bad)
    env._k = 1000
    with pytest.raises(FingerRLError, match="reset"):
        env.step(np.zeros(16))


def test_reward_per_fingertip_and_targets():
    env = HandTrajectoryEnv(selector={"index": "linear", "thumb": "M5050"})
    env.reset()
    ct = HandComputedTorqueController(selector={"index": "linear", "thumb": "M5050"})
    obs, _ = env.reset()
    for _ in range(40):
        obs, reward, terminated, truncated, info = env.step(ct(obs))
    assert not terminated
    expected = [spec_tracking_reward(e) for e in info["errors"]]
    assert info["rewards"] == pytest.approx(expected, rel=1e-12)
    assert reward == pytest.approx(sum(expected), rel=1e-12)
    # the index target at step 40 is the SPEC linear path at t = 40 ms, on the index's base (the origin)
    theta, _ = spec_desired_joints(0.0, 1.0, 0.04)
    phi = np.cumsum(theta)
    lengths = np.array([45.30e-3, 25.60e-3, 24.50e-3])
    tip = [(lengths * np.cos(phi)).sum(), (lengths * np.sin(phi)).sum(), 0.0]
    assert info["targets"][1] == pytest.approx(tip, abs=1e-12)


def test_failure_terminates_with_the_failure_reward():
    env = HandTrajectoryEnv()
    env.reset()
    action = np.zeros(16)
    action[an.DOF_SLICES["ring"].start] = -1.0  # the ring MCP pushed below its lower edge
    obs, reward, terminated, truncated, info = env.step(action)
    assert terminated and info["failure"] and info["failed_digits"][3]
    excess = an.LOWER[an.DOF_SLICES["ring"]] - obs[11:27][an.DOF_SLICES["ring"]]
    assert info["rewards"][3] == pytest.approx(
        spec_failure_reward(float(np.linalg.norm(np.maximum(excess, 0)))), rel=1e-9
    )


def test_step_after_termination_raises_until_reset():
    env = HandTrajectoryEnv()
    env.reset()
    action = np.zeros(16)
    action[an.DOF_SLICES["ring"].start] = -1.0
    terminated = env.step(action)[2]
    assert terminated and env.step_count == 1
    q, v = env.get_state()
    with pytest.raises(FingerRLError, match=r"episode ended \(terminated or truncated\); call reset"):
        env.step(np.zeros(16))
    assert env.step_count == 1
    assert np.array_equal(env.get_state()[0], q) and np.array_equal(env.get_state()[1], v)
    obs, _ = env.reset()
    env.step(HandComputedTorqueController()(obs))
    assert env.step_count == 1
    assert env.step(action)[2]
    env.set_state((an.LOWER + an.UPPER) / 2, np.zeros(an.NQ))  # as the finger env: continues from there
    assert env.step(np.zeros(16))[2] is False and env.step_count == 3


def test_batched_equals_single():
    selectors = ["sinusoidal", {"thumb": "linear", "little": (0.3, 0.7)}, "M7525"]
    scales = [0.9, 1.25, 1.0]
    finger_scales = [{}, {"middle": 1.1}, {"thumb": 0.95}]
    vec = gym.make_vec(
        HAND_ID,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        selectors=selectors,
        scales=scales,
        finger_scales=finger_scales,
    )
    assert isinstance(vec.unwrapped, HandTrajectoryVectorEnv)
    singles = [HandTrajectoryEnv(s, c, f) for s, c, f in zip(selectors, scales, finger_scales, strict=True)]
    drivers = [
        HandComputedTorqueController(s, c, f)
        for s, c, f in zip(selectors, scales, finger_scales, strict=True)
    ]
    assert_batched_equals_singles(vec, singles, drivers, 60, "fingertips")


def _ct_act(pairs):
    hands = [an.Hand(s) for _, s in pairs]
    ct = HandComputedTorqueController(hands=hands, selector=[sel for sel, _ in pairs])
    return lambda obs, scales: ct(obs)


@pytest.mark.parametrize("selector", ["sinusoidal", "linear"])
def test_computed_torque_goal(selector):
    """Every fingertip <= 0.2 mm mean waypoint error, every episode complete (quick: 0.9 and 1.25)."""
    pairs = [(selector, 0.9), (selector, 1.25)]
    ros = he.batched_rollouts(_ct_act(pairs), [an.Hand(s) for _, s in pairs], [sel for sel, _ in pairs])
    for ro in ros:
        m = he.metrics(ro)
        assert m["completed"], m
        assert max(d["mean_mm"] for d in m["digits"].values()) <= 0.2, m


def test_shipped_policy_goal():
    """The shipped hand policy: every long finger <= 1 mm, the thumb <= THUMB_BOUND_MM, every
    episode complete, at hand scales 0.9, 1.1 and 1.25 (the README: all 8 + 7 held-out)."""
    policy = learned.load("shipped")
    check = he.grid_check(policy.act, scales=(0.9, 1.1, 1.25))
    assert check["completed"] == check["episodes"], he.table(check["rows"])
    assert check["worst_long_mm"] <= 1.0 and check["worst_thumb_mm"] <= THUMB_BOUND_MM, he.table(
        check["rows"]
    )


def test_batched_rollout_equals_single_rollout():
    single = he.rollout(HandComputedTorqueController(), "linear", 1.1)
    (batched,) = he.batched_rollouts(_ct_act([("linear", 1.1)]), [an.Hand(1.1)], ["linear"])
    assert single["steps"] == batched["steps"]
    assert np.abs(single["fingertips"] - batched["fingertips"]).max() < 1e-9


def test_bad_policy_file(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a policy")
    with pytest.raises(FingerRLError) as exc:
        learned.load(bad)
    assert "\n" not in str(exc.value)
    with pytest.raises(FingerRLError, match="no hand policy file"):
        learned.load(tmp_path / "missing.pt")


@pytest.mark.parametrize("command", ["load", "evaluate", "replay", "figures"])
def test_a_malicious_hand_policy_runs_nothing_and_gets_one_line(tmp_path, command):
    import torch

    marker, path = tmp_path / "created-by-the-pickle", tmp_path / "hand.pt"
    torch.save({"format": learned.POLICY_FORMAT, "hidden": [16], "payload": RunsAShell(marker)}, path)
    if command == "load":
        with pytest.raises(FingerRLError) as exc:
            learned.load(path)
        text = str(exc.value)
        assert "\n" not in text and str(path) in text and "would call posix.system" in text
    else:
        out = tmp_path / ("hand.html" if command == "replay" else "out")
        given = ["--controller", path] if command == "evaluate" else [path]  # replay, figures: PATH
        result = run_cli(command, "--hand", *given, "--out", out)
        assert result.returncode == 2, result.stderr
        err = result.stderr.strip()
        assert "\n" not in err and str(path) in err and "would call posix.system" in err
        assert "Traceback" not in result.stderr
        assert not out.exists()
    assert not marker.exists()


def test_cli_evaluate_computed_torque(tmp_path):
    result = run_cli(
        "evaluate",
        "--hand",
        "--controller",
        "computed-torque",
        "--scale",
        "1.0",
        "--selector",
        "linear",
        "--out",
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert "completed 1/1" in result.stdout
    import json

    data = json.loads((tmp_path / "hand_results.json").read_text())
    assert data["worst_long_finger_mm"] <= 0.2 and not math.isnan(data["worst_thumb_mm"])


def test_training_is_reproducible(tmp_path):
    """Same seed, same weights: a tiny training run twice (the shipped policy's command is the
    same code with the default config)."""
    import torch

    from finger_rl.learn import hand_training as training

    cfg = training.HandBCConfig(
        demo_hands=2,
        spread_hands=2,
        start_hands=2,
        updates=4,
        check_every=4,
        batch_size=64,
        hidden=(16,),
        check_scales=(1.0,),
        episode_steps=30,
    )
    states = []
    for name in ("a.pt", "b.pt"):
        training.train(cfg, tmp_path / name, log=lambda line: None)
        states.append(torch.load(tmp_path / name, weights_only=False))
    for net in ("long", "thumb"):
        for key, value in states[0][net].items():
            assert torch.equal(value, states[1][net][key]), (net, key)
    assert learned.load(tmp_path / "a.pt").info["config"]["seed"] == 0
    with pytest.raises(FingerRLError, match="demo_hands"):
        training.HandBCConfig(demo_hands=1).validate()
