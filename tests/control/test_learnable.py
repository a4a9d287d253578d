"""The learnable variant (finger_rl.control.learnable, finger_rl/FingerTrajectoryLearnable-v1): joint-target
actions through the computed-torque servo, a start inside the range, an alive bonus. Exploration
survives, the zero action completes the paper's paths, bad arguments say so in one line, and the
paper's own task is untouched."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import SPEC_LOWER, SPEC_UPPER

import finger_rl
from finger_rl.control import learnable as lr
from finger_rl.errors import ActionError, FingerRLError
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv


def test_uniform_random_actions_survive():
    lengths = []
    for seed in range(5):
        env = gym.make(finger_rl.LEARNABLE_V1_ENV_ID, selector=("sinusoidal", "linear")[seed % 2])
        env.reset(seed=seed)
        env.action_space.seed(seed)
        for k in range(1, 201):  # noqa: B007 (k after the loop is the episode's length)
            _, _, terminated, _, _ = env.step(env.action_space.sample())
            if terminated:
                break
        lengths.append(k)
    assert np.median(lengths) >= 200, lengths  # the raw-torque variant (v0) ends at step 1 in 50 of 50


@pytest.mark.parametrize("selector", ["sinusoidal", "linear"])
def test_zero_action_completes_the_episode_on_the_path(selector):
    env = gym.make(finger_rl.LEARNABLE_V1_ENV_ID, selector=selector)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[2:5], SPEC_LOWER + lr.MARGIN, atol=1e-15)  # the start, inside the range
    tips, rewards = [], []
    for _ in range(tr.EPISODE_STEPS):
        obs, reward, terminated, truncated, info = env.step(np.zeros(3))
        assert not terminated
        tips.append(info["fingertip"])
        rewards.append(reward)
    assert truncated
    assert np.all(obs[2:5] <= SPEC_UPPER - lr.MARGIN + 1e-3)  # braked inside the upper edges
    lengths = env.unwrapped.dynamics.lengths
    desired = tr.desired_fingertip(selector, tr.WAYPOINT_STEPS * tr.CONTROL_DT, lengths)
    assert np.linalg.norm(np.array(tips)[tr.WAYPOINT_STEPS - 1] - desired, axis=1).mean() < 0.5e-3  # m
    assert min(rewards) > 0 and max(rewards) <= lr.ALIVE_BONUS  # Eq. 14 + the bonus: staying always pays
    assert sum(rewards) > 0.99 * lr.ALIVE_BONUS * tr.EPISODE_STEPS  # scored against the path it tracks


def test_failure_forfeits_the_bonus_and_costs_eq_11():
    env = gym.make(finger_rl.LEARNABLE_V1_ENV_ID, target_scale=math.pi / 2, margin=0.0).unwrapped
    env.reset(seed=0)
    env.set_state([math.pi / 2, 1e-6, 0.0], [-50.0, 0.0, 0.0])  # falling through the lower edge of joint 1
    _, reward, terminated, _, info = env.step(-np.ones(3))
    assert terminated and info["failure"] and info["reward_alive"] == 0.0
    assert -20 <= reward <= -10


def test_the_servo_tracks_the_offset_target():
    env = gym.make(finger_rl.LEARNABLE_V1_ENV_ID).unwrapped
    env.reset(seed=0)
    action = np.array([0.4, -0.2, 0.2])  # held: theta* = theta_d + 0.5 a, inside the range from step ~150
    for _ in range(400):
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
    np.testing.assert_allclose(obs[2:5], info["joint_target"], atol=5e-3)  # within ~1 ms of lag
    middle = tr.desired_joints("sinusoidal", np.array(399.5e-3))[0]  # the desired angles mid-step 400
    np.testing.assert_allclose(info["joint_target"], middle + lr.TARGET_SCALE * action, atol=1e-9)
    assert np.all(np.abs(info["torque"]) <= 0.1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"target_scale": 0.0}, "target_scale"),
        ({"target_scale": float("nan")}, "target_scale"),
        ({"target_scale": "wide"}, "target_scale"),
        ({"margin": 0.5}, "margin"),
        ({"margin": -1e-3}, "margin"),
        ({"alive_bonus": -1.0}, "alive_bonus"),
        ({"omega_n": 0.0}, "omega_n"),
        ({"gravity_compensation": True}, "gravity"),
        ({"failure_cost": "free"}, "failure_cost"),
        ({"tracking": "target"}, "tracking"),
    ],
)
def test_bad_arguments_raise_one_line(kwargs, match):
    with pytest.raises(FingerRLError, match=match) as caught:
        gym.make(finger_rl.LEARNABLE_V1_ENV_ID, **kwargs)
    assert "\n" not in str(caught.value)
    env = gym.make(finger_rl.LEARNABLE_V1_ENV_ID)
    env.reset()
    with pytest.raises(ActionError):
        env.step(np.array([np.nan, 0.0, 0.0]))


def test_the_paper_task_is_unchanged():
    spec = gym.spec(finger_rl.ENV_ID)
    assert spec.id == "finger_rl/FingerTrajectory-v0"
    assert spec.entry_point == "finger_rl.tasks.env:FingerTrajectoryEnv"
    assert spec.kwargs == {} and spec.max_episode_steps == 1000 and spec.reward_threshold == -650.0
    env = gym.make(finger_rl.ENV_ID)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[2:5], SPEC_LOWER)  # the paper's start, on the lower edge
    assert env.step(-np.ones(3))[2]  # a raw torque away from the range leaves it at step 1
    direct = FingerTrajectoryEnv()
    for e in (env, direct):
        e.reset(seed=0)
        e.unwrapped.set_state([2.2, 0.6, 0.5], np.zeros(3))
    for action in ([0.3, 0.1, 0.05], [0.0, 0.0, 0.0], [1.0, -0.2, 0.1]):
        a, b = env.step(np.array(action)), direct.step(np.array(action))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1:4] == b[1:4] and np.array_equal(a[4]["torque"], 0.1 * np.array(action))  # raw torques
    v0 = gym.spec(finger_rl.LEARNABLE_V0_ENV_ID)
    assert v0.kwargs == {"failure_cost": "steps_left", "gravity_compensation": True}  # as it was
