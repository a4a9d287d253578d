"""The range rule's round-off tolerance: from rest, a zero action does not end any env's episode.

Rest lies on the lower edge of every joint, so one step with zero torque leaves q a round-off
beyond it (about -4e-21 rad); the rule fails a joint only beyond reward.RANGE_TOLERANCE.
"""

import gymnasium as gym
import numpy as np
import pytest

import finger_rl  # noqa: F401  (registers the env ids)
from finger_rl.model import finger as fg
from finger_rl.tasks import reward
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.hand_env import HandTrajectoryEnv
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv


def test_tolerance_is_the_documented_value_and_fails_just_beyond_it():
    assert reward.RANGE_TOLERANCE == 1e-9
    lo0 = float(fg.JOINT_LOWER[0])
    inside = reward.reward_1(lo0 - 0.5e-9, 0.0, 0.0, 0.0)
    beyond = reward.reward_1(lo0 - 2e-9, 0.0, 0.0, 0.0)
    assert inside[0] is False and inside[2] == 0.0
    assert beyond[0] is True and beyond[1] == pytest.approx(2e-9)  # E is measured from the edge
    q = np.array([[lo0 - 0.5e-9, 0.0, 0.0], [lo0 - 2e-9, 0.0, 0.0]])
    failure, excess, _ = reward.batch_reward(q, np.zeros(2), np.ones(2, bool), np.ones(2), "paper", 0.99)
    assert failure.tolist() == [False, True] and excess[1] == pytest.approx(2e-9)


@pytest.mark.parametrize(
    "make",
    [
        lambda: FingerTrajectoryEnv(),
        lambda: FingerTrajectoryEnv(gravity_compensation=True),
        lambda: gym.make("finger_rl/FingerTrajectory-v0"),
        lambda: gym.make("finger_rl/FingerTrajectoryLearnable-v0"),
    ],
    ids=["default", "gravity-compensation", "paper-id", "learnable-id"],
)
def test_zero_action_from_rest_does_not_fail_the_single_env(make):
    env = make()
    env.reset(seed=0)
    for _ in range(5):
        _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        assert not terminated and not truncated, info
    env.close()


@pytest.mark.parametrize("gravity_compensation", [False, True])
def test_zero_action_from_rest_does_not_fail_the_vector_env(gravity_compensation):
    env = FingerTrajectoryVectorEnv(num_envs=3, gravity_compensation=gravity_compensation)
    env.reset(seed=0)
    for _ in range(5):
        _, _, terminated, truncated, _ = env.step(np.zeros((3, 3), np.float32))
        assert not terminated.any() and not truncated.any()
    env.close()


def test_zero_action_from_rest_does_not_fail_the_hand_env():
    env = HandTrajectoryEnv()
    env.reset(seed=0)
    for _ in range(5):
        _, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, np.float32))
        assert not terminated and not truncated
        assert not np.any(info["failed_digits"])
    env.close()
