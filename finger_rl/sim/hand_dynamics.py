"""The hand's dynamics: the whole tree in one Pinocchio model, one ABA over all 16 joints.

The model is built once, at hand scale 1. The palm is fixed, so the five chains do not
interact: the mass matrix is block diagonal and each chain's acceleration depends only on its
own state and torque. The single finger's scaling law (finger_rl.sim.dynamics) therefore holds
chain by chain, with each digit's own scale s:

    qdd = aba_1(q, sqrt(s) v, tau / s^4) / s        (s per joint, its digit's scale)

Where a digit sits on the palm does not enter the dynamics (uniform gravity, fixed base), so
the palm's scale only moves the fingertips. The 1 ms step integrates every chain in its own
slowed time t' = t / sqrt(s) (classical RK4, the project's default "rk4-2"), the per-joint step
sizes h / sqrt(s) in one vector: because the chains are independent this is, chain by chain,
exactly the single finger's step. One ABA over the tree per RK stage, never five.

Joint vectors are in the hand's order (anthropometry.JOINT_NAMES, DIGITS order); Pinocchio
orders the URDF's joints by name, so states are permuted once in and once out per step.
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.model import hand as an
from finger_rl.model import hand_urdf
from finger_rl.sim.integrators import CONTROL_DT, DEFAULT_INTEGRATOR, parse_integrator

_WORLD = pin.Convention.WORLD


class HandIntegratorError(FingerRLError, ValueError):
    """An integrator the hand does not support."""


def _rk4_substeps(integrator) -> int:
    method, substeps = parse_integrator(integrator)
    if method != "rk4":
        raise HandIntegratorError(
            "the hand integrates with classical RK4 only ('rk4-N', "
            f"default {DEFAULT_INTEGRATOR}), got {integrator!r}"
        )
    return substeps


@functools.lru_cache(maxsize=4)
def unit_model(inertia: str = "paper"):
    """(model, permutation): the hand at scale 1 and pin_index[hand joint i]."""
    model = pin.buildModelFromXML(hand_urdf.urdf_string(an.Hand(), inertia, mesh_prefix=None))
    model.gravity.linear = np.array([0.0, -fg.GRAVITY, 0.0])
    perm = np.array([model.joints[model.getJointId(n)].idx_q for n in an.JOINT_NAMES])
    return model, perm


_THUMB, _LONG = an.DOF_SLICES["thumb"], slice(an.DOF_SLICES["index"].start, an.NQ)
assert _THUMB == slice(0, 4) and all(
    an.DOF_SLICES[d] == slice(4 + 3 * i, 7 + 3 * i) for i, d in enumerate(an.LONG_FINGERS)
)


def fingertips(q, bases, lengths):
    """Every fingertip (..., 5, 3) in m, hand frame, from the joint angles (..., 16), the digits'
    bases (..., 5, 3) and segment lengths (..., 5, 3), in DIGITS order. Long fingers: the
    single finger's planar kinematics (SPEC §2, p = sum l_i (cos phi_i, sin phi_i)) on their
    base, all four in one array; the thumb: MCP and IP flexion in the metacarpal's plane, then
    the CMC's abduction (about -y) and flexion (about z) turns, then its base frame (urdf.py)."""
    q = np.asarray(q, float)
    lead = q.shape[:-1]
    out = np.empty(lead + (len(an.DIGITS), 3))
    phi = np.cumsum(q[..., _LONG].reshape(lead + (4, 3)), axis=-1)
    fingers = lengths[..., 1:, :]
    out[..., 1:, 0] = (fingers * np.cos(phi)).sum(-1)
    out[..., 1:, 1] = (fingers * np.sin(phi)).sum(-1)
    out[..., 1:, 2] = 0.0
    flex, abd, mcp, ip = (q[..., i] for i in range(4))
    l1, l2, l3 = (lengths[..., 0, i] for i in range(3))
    px = l1 + l2 * np.cos(mcp) + l3 * np.cos(mcp + ip)
    py = l2 * np.sin(mcp) + l3 * np.sin(mcp + ip)
    x, z = px * np.cos(abd), px * np.sin(abd)
    local = np.stack([np.cos(flex) * x - np.sin(flex) * py, np.sin(flex) * x + np.cos(flex) * py, z], axis=-1)
    out[..., 0, :] = local @ an.THUMB_ROTATION.T
    return out + bases


class _HandScaling:
    """Per-joint constants of the scaling law (Pinocchio's joint order), for one hand or N."""

    def __init__(self, joint_scales, perm):
        s = np.empty_like(joint_scales)
        s[..., perm] = joint_scales
        self.s, self.sqrt_s, self.inv_s = s, np.sqrt(s), 1.0 / s
        self.inv_s4 = self.inv_s**4
        self.s4 = s**4


class _HandDynamicsBase:
    def __init__(self, inertia, integrator):
        self.inertia = "paper" if inertia is None else inertia
        self.model, self.perm = unit_model(self.inertia)
        self.integrator = integrator
        self._substeps = _rk4_substeps(integrator)

    def _set_hands(self, hands):
        """hands: an.Hand or a list of them. Sets the per-joint scales, bases and lengths."""
        hands = [hands] if isinstance(hands, an.Hand) else list(hands)
        self.hands = hands
        joint_scales = np.array(
            [
                [
                    h.finger_scales[d]
                    for d in an.DIGITS
                    for _ in range(an.DOF_SLICES[d].stop - an.DOF_SLICES[d].start)
                ]
                for h in hands
            ]
        )
        self.bases = np.array([[h.base(d) for d in an.DIGITS] for h in hands])
        self.lengths = np.array([[h.lengths(d) for d in an.DIGITS] for h in hands])
        if self._single:
            joint_scales, self.bases, self.lengths = joint_scales[0], self.bases[0], self.lengths[0]
        self._k = _HandScaling(joint_scales, self.perm)

    def fingertips(self, q):
        return fingertips(q, self.bases, self.lengths)

    def _to_pin(self, x):
        out = np.empty_like(x)
        out[..., self.perm] = x
        return out

    def aba(self, q, v, tau):
        """Forward dynamics of every joint, hand order, at the digits' scales."""
        k = self._k
        qp, vp, tp = (
            self._to_pin(np.asarray(q, float)),
            self._to_pin(np.asarray(v, float)),
            self._to_pin(np.asarray(tau, float)),
        )
        return (self._unit_aba(qp, k.sqrt_s * vp, tp * k.inv_s4) * k.inv_s)[..., self.perm]

    def rnea(self, q, v, a):
        """Inverse dynamics tau = D a + C v + g, hand order, at the digits' scales."""
        k = self._k
        qp, vp, ap = (
            self._to_pin(np.asarray(q, float)),
            self._to_pin(np.asarray(v, float)),
            self._to_pin(np.asarray(a, float)),
        )
        return (self._unit_rnea(qp, k.sqrt_s * vp, k.s * ap) * k.s4)[..., self.perm]

    def bias(self, q, v):
        """C(q, v) v + g(q)."""
        return self.rnea(q, v, np.zeros_like(np.asarray(v, float)))

    def step(self, q, v, tau):
        """Hold tau (N m) for one 1 ms control step; returns the new (q, v), hand order."""
        k, n = self._k, self._substeps
        q = self._to_pin(np.asarray(q, float))
        vs = self._to_pin(np.asarray(v, float)) * k.sqrt_s  # unit-time velocity
        drive = self._to_pin(np.asarray(tau, float)) * k.inv_s4
        h = (CONTROL_DT / n) * k.inv_s * k.sqrt_s  # dt / (n sqrt(s)), per joint
        half, sixth = 0.5 * h, h / 6.0
        accel = self._unit_aba
        for _ in range(n):  # classical RK4 in each chain's slowed time
            a1 = accel(q, vs, drive)
            q2, v2 = q + half * vs, vs + half * a1
            a2 = accel(q2, v2, drive)
            q3, v3 = q + half * v2, vs + half * a2
            a3 = accel(q3, v3, drive)
            q4, v4 = q + h * v3, vs + h * a3
            a4 = accel(q4, v4, drive)
            q = q + sixth * (vs + 2.0 * (v2 + v3) + v4)
            vs = vs + sixth * (a1 + 2.0 * (a2 + a3) + a4)
        return q[..., self.perm], (vs * k.inv_s * k.sqrt_s)[..., self.perm]


class HandDynamics(_HandDynamicsBase):
    """One hand: ABA, RNEA, CRBA and the control step over the whole tree."""

    _single = True

    def __init__(
        self, hand: an.Hand | None = None, inertia: str | None = None, integrator: str = DEFAULT_INTEGRATOR
    ):
        super().__init__(inertia, integrator)
        self.data = self.model.createData()
        self.set_hand(an.Hand() if hand is None else hand)

    def set_hand(self, hand: an.Hand):
        self._set_hands(hand)
        self.hand = hand

    def _unit_aba(self, q, v, tau):
        return pin.aba(self.model, self.data, q, v, tau, _WORLD)

    def _unit_rnea(self, q, v, a):
        return pin.rnea(self.model, self.data, q, v, a)

    def mass_matrix(self, q):
        """D(q), hand order: block diagonal, each chain's block s^5 times the unit one."""
        pin.crba(self.model, self.data, self._to_pin(np.asarray(q, float)))
        unit = np.triu(self.data.M) + np.triu(self.data.M, 1).T
        w = self._k.s**2.5
        return (unit * np.outer(w, w))[np.ix_(self.perm, self.perm)]


class BatchedHandDynamics(_HandDynamicsBase):
    """N hands stepped together: pin.abaInParallel over a pin.ModelPool of the hand model.
    States are (N, 16) arrays; the numbers equal N single steps (tests check 1e-12).

    One thread by default: on this shared 2-core machine, 2 OpenMP threads made a step of 32
    hands 5.7x slower (13.7 ms against 2.4 ms), as the second core was busy with other jobs."""

    _single = False

    def __init__(
        self,
        hands,
        inertia: str | None = None,
        integrator: str = DEFAULT_INTEGRATOR,
        threads: int | None = None,
    ):
        super().__init__(inertia, integrator)
        self.n = len(hands)
        self.threads = 1 if threads is None else int(threads)
        self.pool = pin.ModelPool(self.model, self.threads)
        self._set_hands(hands)

    def set_hands(self, hands):
        if len(hands) != self.n:
            raise FingerRLError(f"expected {self.n} hands, got {len(hands)}")
        self._set_hands(hands)

    def _unit_aba(self, q, v, tau):
        return pin.abaInParallel(
            self.threads, self.pool, np.asfortranarray(q.T), np.asfortranarray(v.T), np.asfortranarray(tau.T)
        ).T

    def _unit_rnea(self, q, v, a):
        return pin.rneaInParallel(
            self.threads, self.pool, np.asfortranarray(q.T), np.asfortranarray(v.T), np.asfortranarray(a.T)
        ).T
