"""The hand's model-based reference: computed torque (RNEA over the whole tree) plus PD.

    tau = RNEA(theta, theta_dot, a_ref),
    a_ref = theta_ddot_ref + Kd (theta_dot_ref - theta_dot) + Kp (theta_ref - theta)

with the single finger's gains (omega_n = 150 rad/s, critically damped) and its saturation
(finger_rl.control.controllers): within each digit, tau(alpha) = bias + alpha D a_ref with the largest
alpha in [0, 1] that keeps that digit's joints inside the torque limit, so the coupling terms
survive. The palm is fixed, so D is block diagonal and one alpha per digit is exact. D a_ref
comes from RNEA too (RNEA(q, 0, a_ref) - RNEA(q, 0, 0)), which lets N hands share one
pin.rneaInParallel call.

The long fingers' paths start and end on the range edges (SPEC §4), so their reference is the
single finger's braked_reference, aimed DEFAULT_MARGIN inside the edges. The thumb's path lies
well inside its ranges (task.py) and is used as it is. A selector stream is followed as
finger_rl.tasks.trajectory defines it (weights linear between steps, the reference's velocity and
acceleration including their change), through task.desired_joints and braked_reference.
"""

from __future__ import annotations

import numpy as np

from finger_rl.control.controllers import braked_reference
from finger_rl.model import hand as an
from finger_rl.sim.hand_dynamics import BatchedHandDynamics, HandDynamics
from finger_rl.tasks import hand_task as task
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.hand_env import TORQUE_SCALE

# rad inside the long fingers' range edges. The finger's controller uses 1e-3; at hand scale
# 1.25 the middle and ring fingers (effectively 1.4 and 1.3 times the paper's finger) reach the
# upper edge of the linear path faster than 0.1 N m can brake from 1 mrad (measured: they left
# the range at step 1000), and 2 mrad gives them room.
DEFAULT_MARGIN = 2e-3
_STEP_MIDPOINTS = (np.arange(tr.EPISODE_STEPS) + 0.5) * tr.CONTROL_DT  # each torque is held around these


def reference(selectors, t, margin=DEFAULT_MARGIN, beta=2000.0):
    """The hand's reference (theta, theta_dot, theta_ddot), each t.shape + (16,).

    margin (rad): one number for every edge, (lower, upper), or (lower, (upper MCP, PIP, DIP))
    for a long finger's upper edges joint by joint."""
    lower, upper = (margin, margin) if np.isscalar(margin) else margin
    uppers = np.broadcast_to(np.asarray(upper, float), (3,))
    q, v, a = task.desired_joints(selectors, t)
    for i, d in enumerate(an.DIGITS):
        if d == "thumb":
            continue
        s = an.DOF_SLICES[d]
        for m in np.unique(uppers):
            joints = np.flatnonzero(uppers == m) + s.start
            braked = braked_reference(selectors[i], t, (float(lower), float(m)), beta)
            for out, x in zip((q, v, a), braked, strict=True):
                out[..., joints] = x[..., joints - s.start]
    return q, v, a


def _digit_alpha(room):
    """The largest alpha in [0, 1] per digit (the smallest room over its joints), per joint."""
    alpha = np.empty_like(room)
    for d in an.DIGITS:
        s = an.DOF_SLICES[d]
        alpha[..., s] = np.clip(room[..., s].min(axis=-1, keepdims=True), 0.0, 1.0)
    return alpha


class HandComputedTorqueController:
    """Observation (43,) in, action (16,) in [-1, 1] out; or N hands: (N, 43) in, (N, 16) out.

    The reference of the whole episode is computed at reset, for the selectors and hands given;
    the step comes from the observation's time. `reset(selector=, scale=, finger_scales=)`
    follows the env's reset. For N hands pass `hands` (a list of anthropometry.Hand) and a
    selector per hand, or use reset_batch."""

    def __init__(
        self,
        selector="sinusoidal",
        scale=1.0,
        finger_scales=None,
        inertia=None,
        omega_n: float = 150.0,
        margin=DEFAULT_MARGIN,
        beta: float = 2000.0,
        torque_limit: float = TORQUE_SCALE,
        hands=None,
    ):
        self.inertia = inertia
        self.kp, self.kd = omega_n**2, 2.0 * omega_n
        self.margin, self.beta = margin, beta
        self.limit = float(torque_limit)
        self._batched = hands is not None
        if hands is None:
            self.dynamics = HandDynamics(an.Hand(scale, finger_scales), inertia)
            self._set_selectors(task.selector_table(selector))
        else:
            self.dynamics = BatchedHandDynamics(list(hands), inertia)
            sel = selector if isinstance(selector, list) else [selector] * len(hands)
            self._set_selectors([task.selector_table(s) for s in sel])

    def _set_selectors(self, selectors):
        """One hand's selector_table, or (batched) a list of them."""
        self.selectors = selectors
        if not self._batched:
            self._ref = reference(selectors, _STEP_MIDPOINTS, self.margin, self.beta)
        else:
            refs = [reference(s, _STEP_MIDPOINTS, self.margin, self.beta) for s in selectors]
            self._ref = tuple(np.stack([r[i] for r in refs]) for i in range(3))

    def reset(self, selector=None, scale=None, finger_scales=None):
        if scale is not None or finger_scales is not None:
            hand = self.dynamics.hand
            self.dynamics.set_hand(
                hand.at_scales(
                    scale, finger_scales if finger_scales is not None else ({} if scale is not None else None)
                )
            )
        if selector is not None:
            self._set_selectors(task.selector_table(selector))

    def reset_batch(self, hands, selectors):
        """N hands: their anthropometry.Hand and selector each."""
        self.dynamics.set_hands(list(hands))
        self._set_selectors([task.selector_table(s) for s in selectors])

    def torque(self, q, v, k):
        """The torque (N m) to hold during step k + 1 (k steps done), for the state (q, v)."""
        k = np.minimum(np.asarray(k), tr.EPISODE_STEPS - 1)
        if not self._batched:
            qr, vr, ar = (r[k] for r in self._ref)
        else:
            rows = np.arange(len(k))
            qr, vr, ar = (r[rows, k] for r in self._ref)
        a_ref = ar + self.kd * (vr - v) + self.kp * (qr - q)
        d = self.dynamics
        zero = np.zeros_like(v)
        bias = d.bias(q, v)
        push = d.rnea(q, zero, a_ref) - d.rnea(q, zero, zero)  # D a_ref
        limit = self.limit
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(
                push > 0, (limit - bias) / push, np.where(push < 0, (-limit - bias) / push, np.inf)
            )
        return np.clip(bias + _digit_alpha(room) * push, -limit, limit)

    def __call__(self, obs):
        obs = np.asarray(obs, float)
        k = np.rint(obs[..., 0] / tr.CONTROL_DT).astype(int)
        q, v = obs[..., 11 : 11 + an.NQ], obs[..., 11 + an.NQ :]
        return self.torque(q, v, k) / TORQUE_SCALE
