"""The hand's task: each digit's desired path, its 40 ms waypoint targets, the reward per fingertip.

Long fingers (index, middle, ring, little): the paper's joint paths (SPEC §4) unchanged, each
blended by its own selector (w_s, w_l); they start and end on the edges of the paper's ranges.

The thumb (our design): an opposition sweep, from its neutral pose (straight, beside the palm)
toward opposition as Kapandji describes the motion (A. Kapandji, "Cotation clinique de
l'opposition et de la contre-opposition du pouce", Ann Chir Main 5(1):67-73, 1986): palmar
abduction and flexion at the CMC joint, flexion at MCP and IP. Its joints follow

    theta_thumb(t) = THUMB_PATH_END * u(t),   u(t) = w_s sin(pi t / 2) + w_l t,  t in [0, 1] s,

the long fingers' own time profile and selector blend, so one selector means the same timing for
every digit. A selector stream (finger_rl.tasks.trajectory) blends the thumb as it blends a long
finger: u(t) = w_s(t) sin(pi t / 2) + w_l(t) t with the weights in force at t (linear between
the steps), u' and u'' including the weights' change (w_s' sin(pi t / 2) + w_l' t + ...), so a
digit's stream means the same thing on every digit. Computed as the long fingers' theta2 /
(pi/2) from trajectory.desired_joints, not re-derived here. THUMB_PATH_END = (25, 25, 35, 55)
deg (CMC flexion, CMC abduction, MCP, IP) lies inside the thumb's ranges
(anthropometry.THUMB_LOWER/UPPER: -20..33, -10..32, -10..50, -20..80 deg) by 7-25 deg at the end
and 10-20 deg at the start, so unlike the long fingers the thumb's path never touches a range
edge. Where its tip ends is in the README (measured).

The reward is the paper's per fingertip (SPEC §5, finger_rl.tasks.env's functions): in range
5 exp(ln(0.001)/0.2 |e|) - 5 with e the digit's 3-D fingertip error (m); a digit with a joint
out of its range scores 10 exp(ln(0.001)/0.5 |E|) - 20 instead, E its joints' excess (rad),
and the episode ends. The env's reward is the sum over the five digits.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from finger_rl.errors import SelectorError
from finger_rl.model import hand as an
from finger_rl.sim.hand_dynamics import fingertips
from finger_rl.tasks import reward
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.reward import failure_reward, tracking_reward

THUMB_PATH_END = np.radians([25.0, 25.0, 35.0, 55.0])


def _digit_weights(digit, selector) -> np.ndarray:
    """One digit's weights, (2,) or a (1000, 2) stream, by trajectory.selector_weights; its
    errors name the digit."""
    try:
        return tr.selector_weights(selector)
    except SelectorError as exc:
        raise SelectorError(f"{digit} selector: {exc}") from None


def selector_table(selector):
    """Every digit's selector weights in DIGITS order, from one selector for all digits (any the
    finger takes: a name, (w_s, w_l), a (1000, 2) stream, a STREAMS name, a CSV path), a dict
    {digit: selector} (digits not named: sinusoidal), five (w_s, w_l) pairs or a (5, 1000, 2)
    array (a stream per digit).

    All constant: a (5, 2) array. Any stream: a list of five arrays,
    each (2,) or (1000, 2) as trajectory.selector_weights gives them (the finger vector env's
    `selectors` convention); selector_streams turns either into per-step weights."""
    if isinstance(selector, dict):
        unknown = set(selector) - set(an.DIGITS)
        if unknown:
            raise SelectorError(
                f"unknown digit(s) {sorted(unknown)} in the selector; use {', '.join(an.DIGITS)}"
            )
        rows = [_digit_weights(d, selector.get(d, "sinusoidal")) for d in an.DIGITS]
    else:
        w = np.asarray(selector, dtype=object) if not isinstance(selector, (str, Path)) else None
        if w is not None and w.shape == (len(an.DIGITS), 2):
            return np.array([tr.selector_weights(list(row)) for row in w.astype(float)])
        if w is not None and w.shape == (len(an.DIGITS), tr.EPISODE_STEPS, 2):  # one stream per digit
            return [_digit_weights(d, w[i].astype(float)) for i, d in enumerate(an.DIGITS)]
        if (
            w is not None and w.ndim == 2 and w.shape[0] < 2 * len(an.DIGITS)
        ):  # meant as a table, not a stream
            raise SelectorError(
                f"a selector table must be 5 pairs (w_s, w_l), one per digit, or one ({tr.EPISODE_STEPS}, 2) "
                f"stream, got shape {w.shape}"
            )
        rows = [tr.selector_weights(selector)] * len(an.DIGITS)
    if not any(tr.is_stream(w) for w in rows):
        return np.array(rows)
    return [w.copy() for w in rows]


def selector_streams(selectors) -> np.ndarray:
    """(5, 1000, 2): each digit's weights per step (row k-1 = w(k)), from selector_table's output;
    what the observation carries at each step."""
    return np.array([tr.selector_stream(w) for w in selectors])


def desired_joints(selectors, t):
    """Desired (theta, theta_dot, theta_ddot), each t.shape + (16,), hand joint order."""
    t = np.asarray(t, float)
    out = [np.empty(t.shape + (an.NQ,)) for _ in range(3)]
    for i, d in enumerate(an.DIGITS):
        q, v, a = tr.desired_joints(selectors[i], t)
        if d == "thumb":  # u(t) is the long fingers' theta2 / (pi/2)
            q, v, a = (x[..., 1:2] / (math.pi / 2) * THUMB_PATH_END for x in (q, v, a))
        for o, x in zip(out, (q, v, a), strict=True):
            o[..., an.DOF_SLICES[d]] = x
    return tuple(out)


def waypoint_targets(selectors, bases, lengths) -> np.ndarray:
    """The target of each step k = 1..1000, (1000, 5, 3): every digit's desired fingertip at
    t_j = 40 ms ceil(k / 40) (SPEC §4)."""
    t = tr.waypoint_time(np.arange(1, tr.EPISODE_STEPS + 1))
    return fingertips(desired_joints(selectors, t)[0], bases, lengths)


def range_excess(q):
    """How far each joint is beyond its range, 0 inside; shape of q (..., 16)."""
    return reward.range_excess(q, an.LOWER, an.UPPER)


def per_digit_norm(x):
    """(..., 16) per joint -> (..., 5) the Euclidean norm over each digit's joints (the thumb's
    four, then the long fingers' three each; anthropometry.DOF_SLICES)."""
    x = np.asarray(x, float)
    thumb = np.sqrt((x[..., :4] ** 2).sum(-1, keepdims=True))
    fingers = np.sqrt((x[..., 4:].reshape(x.shape[:-1] + (4, 3)) ** 2).sum(-1))
    return np.concatenate([thumb, fingers], axis=-1)


def digit_rewards(error_norm, excess):
    """(..., 5) rewards: the paper's per fingertip; a digit out of range gets the failure term.
    Returns (rewards, failed digits (..., 5) bool, excess norms (..., 5))."""
    excess_norm = per_digit_norm(excess)
    failed = per_digit_norm(reward.beyond_tolerance(excess)) > 0  # the finger's range rule
    return np.where(failed, failure_reward(excess_norm), tracking_reward(error_norm)), failed, excess_norm
