"""The paper's reward and range rule (SPEC §5), on a scalar or on a batch.

The single env (finger_rl.env) writes the same formulas out on floats in its step, with these
constants; the batched env, the generalist's simulator, the hand and the tests call these.
"""

from __future__ import annotations

import math

import numpy as np

from finger_rl import finger as fg
from finger_rl import trajectory as tr

FAILURE_REWARD_RANGE = (-20.0, -10.0)
TRACK_RATE = math.log(0.001) / 0.2  # 1/m, Eq. 14
FAIL_RATE = math.log(0.001) / 0.5  # 1/rad, Eq. 11
WORST_TRACKING_REWARD = -5.0  # the in-range reward's infimum (Eq. 14)


def tracking_reward(error_norm):
    """Eq. 14, in range: R = 5 exp(ln(0.001)/0.2 |e|) - 5, |e| in m. In (-5, 0]."""
    return 5.0 * np.exp(TRACK_RATE * np.asarray(error_norm, float)) - 5.0


def failure_reward(excess_norm):
    """Eq. 11, out of range: R = 10 exp(ln(0.001)/0.5 |E|) - 20, |E| in rad. In [-20, -10]."""
    return 10.0 * np.exp(FAIL_RATE * np.asarray(excess_norm, float)) - 20.0


def range_excess(q):
    """E (SPEC §5): how far each joint is beyond its range, 0 inside; shape of q."""
    q = np.asarray(q, float)
    return np.maximum(fg.JOINT_LOWER - q, 0.0) + np.maximum(q - fg.JOINT_UPPER, 0.0)


def failure_charge(step_count, gamma):
    """What steps_left adds to a failure's reward: the worst in-range reward for every step the
    failure cut off, discounted, WORST_TRACKING_REWARD (1 - gamma^left) / (1 - gamma)."""
    left = tr.EPISODE_STEPS - np.asarray(step_count)
    return WORST_TRACKING_REWARD * (1.0 - gamma**left) / (1.0 - gamma)
