"""What the single and the batched env share: checks of what they are given (actions, states,
step counts, options), the state bounds they accept and emit (observation_space), and the start
state."""

from __future__ import annotations

import functools
import math

import numpy as np
from gymnasium import spaces

from finger_rl.errors import ActionError, FingerRLError
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr

TORQUE_SCALE = fg.EFFORT_LIMIT  # N m per unit action
# Observation bounds. No finger within the effort limit came near VELOCITY_BOUND: bang-bang
# torques from random in-range states at the lightest finger (scale 0.5) reached 8.9e3 rad/s
# (README, Task). One 1 ms step then moves an angle by less than ANGLE_MARGIN, which bounds how
# far beyond its range the failing step's observed angle can be.
VELOCITY_BOUND = 2e4  # rad/s
ANGLE_MARGIN = VELOCITY_BOUND * tr.CONTROL_DT  # rad
FAILURE_COSTS = ("paper", "steps_left")


def action_floats(action):
    """One finger's action as three floats clipped to [-1, 1] (check_action's rules)."""
    a = action if type(action) is np.ndarray else np.asarray(action, dtype=float)
    if a.shape != (3,) or a.dtype.kind not in "fiu":
        a = np.asarray(action, dtype=float)  # (an ActionError below if the shape is wrong)
        if a.shape != (3,):
            raise ActionError(f"action must have shape (3,), got {a.shape}")
    a0, a1, a2 = a.tolist()  # exact: float32 values are float64 values
    if (a0 - a0) + (a1 - a1) + (a2 - a2) != 0.0:  # NaN or inf in any of them (x - x is NaN then)
        raise ActionError(f"action must be finite, got {np.array2string(a, precision=4)} (NaN or inf)")
    return (
        -1.0 if a0 < -1.0 else 1.0 if a0 > 1.0 else float(a0),
        -1.0 if a1 < -1.0 else 1.0 if a1 > 1.0 else float(a1),
        -1.0 if a2 < -1.0 else 1.0 if a2 > 1.0 else float(a2),
    )


def clip_torque(tau):
    return min(max(tau, -TORQUE_SCALE), TORQUE_SCALE)


def check_action(action, shape):
    """The action clipped to [-1, 1]; ActionError if of the wrong shape or not finite."""
    a = np.asarray(action, dtype=float)
    if a.shape != shape:
        raise ActionError(f"action must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ActionError(f"action must be finite, got {np.array2string(a, precision=4)} (NaN or inf)")
    return np.clip(a, -1.0, 1.0)


def check_learnable(failure_cost, discount):
    if failure_cost not in FAILURE_COSTS:
        raise FingerRLError(f"failure_cost must be one of {', '.join(FAILURE_COSTS)}, got {failure_cost!r}")
    gamma = nonnegative(discount, "discount")
    if not gamma < 1:
        raise FingerRLError(f"discount must be in [0, 1), got {discount!r}")
    return failure_cost, gamma


def nonnegative(value, what):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise FingerRLError(f"{what} must be a number >= 0, got {value!r}") from None
    if not math.isfinite(x) or x < 0:
        raise FingerRLError(f"{what} must be a finite number >= 0, got {value!r}")
    return x


def check_state(q, v, shape):
    q, v = np.array(q, float), np.array(v, float)
    if q.shape != shape or v.shape != shape or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
        raise FingerRLError(f"set_state needs finite q and v of shape {shape}")
    if (
        np.any(np.abs(v) > VELOCITY_BOUND)
        or np.any(q < fg.JOINT_LOWER - ANGLE_MARGIN)
        or np.any(q > fg.JOINT_UPPER + ANGLE_MARGIN)
    ):
        raise FingerRLError(
            f"set_state: q must be within {ANGLE_MARGIN:g} rad of "
            f"the joint range and |v| <= {VELOCITY_BOUND:g} rad/s"
        )
    return q, v


def check_step_count(k):
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k <= tr.EPISODE_STEPS:
        raise FingerRLError(f"step_count must be a whole number in [0, {tr.EPISODE_STEPS}], got {k!r}")
    return int(k)


def observation_space(observe_scale=False):
    """The envs' observation Box (the manual's table, finger_rl.tasks.env): the weights in [0, 1], the
    joint ranges widened by ANGLE_MARGIN, |theta_dot| <= VELOCITY_BOUND, and the scale range."""
    low = np.concatenate([[0.0, 0.0], fg.JOINT_LOWER - ANGLE_MARGIN, np.full(3, -VELOCITY_BOUND)])
    high = np.concatenate([[1.0, 1.0], fg.JOINT_UPPER + ANGLE_MARGIN, np.full(3, VELOCITY_BOUND)])
    if observe_scale:
        low, high = np.append(low, fg.SCALE_MIN), np.append(high, fg.SCALE_MAX)
    return spaces.Box(low, high, dtype=np.float64)


@functools.cache
def input_bounds(width):
    """(low, high) of an observation of `width` entries: env.observation_space's bounds (built
    once per width: the policies clip every call's input to them)."""
    space = observation_space(observe_scale=width == 9)
    return space.low, space.high


def start_state(rng, noise):
    """The start: rest, each angle raised by U(0, min(noise, its range's width)) rad when
    noise > 0, so it stays in range (on the upper edge at most)."""
    if noise <= 0:
        return fg.REST.copy()
    return fg.REST + rng.uniform(0.0, np.minimum(noise, fg.JOINT_UPPER - fg.JOINT_LOWER), 3)
