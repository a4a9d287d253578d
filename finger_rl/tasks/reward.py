"""The paper's reward and range rule (SPEC §5), on a scalar or on a batch.

A joint fails when it is beyond its range by more than RANGE_TOLERANCE (1e-9 rad). Rest and both
paths' ends lie exactly on the range edges, so without it a finger held still at rest leaves the
range through floating-point round-off alone (q about -4e-21 after one zero-action step). Every env,
the batched path, the hand and the robustness table judge the range through this rule.

The single env (finger_rl.tasks.env) calls reward_1, the same formulas written out on one finger's
floats, and the batched env batch_reward; the generalist's simulator, the hand and the tests
call the others.
"""

from __future__ import annotations

import math

import numpy as np

from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr

FAILURE_REWARD_RANGE = (-20.0, -10.0)
TRACK_RATE = math.log(0.001) / 0.2  # 1/m, Eq. 14
FAIL_RATE = math.log(0.001) / 0.5  # 1/rad, Eq. 11
WORST_TRACKING_REWARD = -5.0  # the in-range reward's infimum (Eq. 14)
RANGE_TOLERANCE = 1e-9  # rad: how far beyond an edge a joint may be before it fails (round-off)
_LOWER = tuple((fg.JOINT_LOWER - RANGE_TOLERANCE).tolist())
_UPPER = tuple((fg.JOINT_UPPER + RANGE_TOLERANCE).tolist())
_EDGE_LOWER, _EDGE_UPPER = tuple(fg.JOINT_LOWER.tolist()), tuple(fg.JOINT_UPPER.tolist())


def tracking_reward(error_norm):
    """Eq. 14, in range: R = 5 exp(ln(0.001)/0.2 |e|) - 5, |e| in m. In (-5, 0]."""
    return 5.0 * np.exp(TRACK_RATE * np.asarray(error_norm, float)) - 5.0


def failure_reward(excess_norm):
    """Eq. 11, out of range: R = 10 exp(ln(0.001)/0.5 |E|) - 20, |E| in rad. In [-20, -10]."""
    return 10.0 * np.exp(FAIL_RATE * np.asarray(excess_norm, float)) - 20.0


def range_excess(q, lower=fg.JOINT_LOWER, upper=fg.JOINT_UPPER):
    """E (SPEC §5): how far each joint is beyond its range [lower, upper], 0 inside; shape of q."""
    q = np.asarray(q, float)
    return np.maximum(lower - q, 0.0) + np.maximum(q - upper, 0.0)


def in_range_1(q0, q1, q2) -> bool:
    """The range rule on one finger's three angles as plain floats: no joint beyond its range by
    more than RANGE_TOLERANCE."""
    (lo0, lo1, lo2), (hi0, hi1, hi2) = _LOWER, _UPPER
    return lo0 <= q0 <= hi0 and lo1 <= q1 <= hi1 and lo2 <= q2 <= hi2


def beyond_tolerance(excess):
    """Which joints fail: those whose range_excess is over RANGE_TOLERANCE; shape of excess."""
    return np.asarray(excess) > RANGE_TOLERANCE


def failure_charge(step_count, gamma):
    """What steps_left adds to a failure's reward: the worst in-range reward for every step the
    failure cut off, discounted, WORST_TRACKING_REWARD (1 - gamma^left) / (1 - gamma)."""
    left = tr.EPISODE_STEPS - np.asarray(step_count)
    return WORST_TRACKING_REWARD * (1.0 - gamma**left) / (1.0 - gamma)


def batch_reward(q, error_norm, active, step_counts, failure_cost, gamma):
    """N fingers' range rule and reward after a step, for the batched env: (failure, |E|,
    reward), each (N,). q (N, 3) rad, error_norm (N,) m; a finger not `active` (resetting) does
    not fail. With failure_cost "steps_left" a failure also pays failure_charge(step_counts)."""
    excess = range_excess(q)
    excess_norm = np.linalg.norm(excess, axis=1)
    failure = beyond_tolerance(excess).any(axis=1) & active
    reward = np.where(failure, failure_reward(excess_norm), tracking_reward(error_norm))
    if failure_cost == "steps_left":
        reward = np.where(failure, reward + failure_charge(step_counts, gamma), reward)
    return failure, excess_norm, reward


def reward_1(q0, q1, q2, error_norm):
    """One finger's range rule and reward on plain floats, for the single env's step (at three
    components numpy's per-call cost is most of a step): (failure, |E|, reward), the reward
    Eq. 14 of error_norm (m) in range, else Eq. 11 of |E| (rad, E as range_excess), without
    steps_left's failure_charge. A joint fails only beyond RANGE_TOLERANCE."""
    if in_range_1(q0, q1, q2):
        return False, 0.0, 5.0 * math.exp(TRACK_RATE * error_norm) - 5.0  # Eq. 14
    (lo0, lo1, lo2), (hi0, hi1, hi2) = _EDGE_LOWER, _EDGE_UPPER
    e0 = lo0 - q0 if q0 < lo0 else (q0 - hi0 if q0 > hi0 else 0.0)
    e1 = lo1 - q1 if q1 < lo1 else (q1 - hi1 if q1 > hi1 else 0.0)
    e2 = lo2 - q2 if q2 < lo2 else (q2 - hi2 if q2 > hi2 else 0.0)
    excess_norm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    return True, excess_norm, 10.0 * math.exp(FAIL_RATE * excess_norm) - 20.0  # Eq. 11
