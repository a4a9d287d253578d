"""The closed-form dynamics of N planar 3R fingers, each with its own masses, inertias, damping and
stiffness: ChainBatch, (N, 3) arrays, and its single-finger float forms (mass_matrix_1, bias_1).

pin.abaInParallel serves one model for a whole batch, so per-finger masses cannot go through it;
the chain is written here in closed form (finger_rl.sim.lagrange's equations, vectorised over the
batch), which tests hold against Pinocchio with a patched model and against FingerTrajectoryEnv.
It integrates as the env does (RK4, two substeps per 1 ms step, the torque held), so a nominal
finger gives the env's numbers.

Factor semantics: mass factor f_i multiplies phalanx i's mass, inertia factor g_i its rotational
inertia about its COM (the COM and lengths stay).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import lagrange as lg
from finger_rl.sim.integrators import CONTROL_DT

SUBSTEPS = 2  # the env's default integrator, rk4-2


@functools.lru_cache(maxsize=256)
def chain_parameters(scale: float) -> lg.ChainParameters:
    """The Table 1 chain at a scale, kept: building it meshes the phalanges (about 0.1 s), and a
    policy builds its nominal model at every reset (finger_rl.agents.generalist). Read-only."""
    return lg.ChainParameters.of(fg.PAPER_FINGER.at_scale(scale))


class ChainBatch:
    """Closed-form dynamics of N planar 3R fingers, each with its own parameters, (N, 3) arrays."""

    def __init__(self, scales, mass=None, inertia=None, damping=None, stiffness=None):
        scales = np.asarray(scales, float)
        n = scales.size
        params = [chain_parameters(float(s)) for s in scales]
        ones = np.ones((n, 3))
        self.l = np.array([p.l for p in params])
        self.lc = np.array([p.lc for p in params])
        self.m = np.array([p.m for p in params]) * (ones if mass is None else np.asarray(mass, float))
        self.i = np.array([p.inertia for p in params]) * (
            ones if inertia is None else np.asarray(inertia, float)
        )
        self.b = np.zeros((n, 3)) if damping is None else np.asarray(damping, float)
        self.k = np.zeros((n, 3)) if stiffness is None else np.asarray(stiffness, float)
        self.g = fg.GRAVITY
        (l1, l2), (lc2, lc3), (m2, m3) = self.l.T[:2], self.lc.T[1:], self.m.T[1:]
        self.A, self.B, self.E = m2 * l1 * lc2 + m3 * l1 * l2, m3 * l1 * lc3, m3 * l2 * lc3
        m1, lc1 = self.m[:, 0], self.lc[:, 0]
        i1, i2, i3 = self.i.T
        self.d33 = i3 + m3 * lc3**2
        self.d22c = i2 + self.d33 + m2 * lc2**2 + m3 * l2**2
        self.d11c = i1 + self.d22c + m1 * lc1**2 + (m2 + m3) * l1**2
        self.g1 = (m1 * lc1 + (m2 + m3) * l1, m2 * lc2 + m3 * l2, m3 * lc3)

    def mass_matrix(self, q):
        d11, d12, d13, d22, d23, d33 = self._mass_entries(
            np.cos(q[:, 1]), np.cos(q[:, 2]), np.cos(q[:, 1] + q[:, 2])
        )
        return np.stack(
            [
                np.stack([d11, d12, d13], -1),
                np.stack([d12, d22, d23], -1),
                np.stack([d13, d23, np.broadcast_to(d33, d11.shape)], -1),
            ],
            -2,
        )

    def bias(self, q, v):
        """C(q, v) v + g(q) + the passive torque b v + k (q - rest)."""
        v1, v2, v3 = v.T
        active = self._active_bias(
            np.sin(q[:, 1]),
            np.sin(q[:, 2]),
            np.sin(q[:, 1] + q[:, 2]),
            np.cos(q[:, 0]),
            np.cos(q[:, 0] + q[:, 1]),
            np.cos(q.sum(1)),
            v1,
            v2,
            v3,
        )
        return np.stack(active, -1) + self.b * v + self.k * (q - fg.REST)

    def mass_matrix_1(self, q):
        """mass_matrix of a one-finger batch at q (3 floats), as three rows of floats: the same
        formula (_mass_entries) on plain Python floats and math.cos, for a controller's single
        step, where the (1, 3) arrays' overhead is most of the time
        (finger_rl.agents.generalist_step.FingerMemory)."""
        c = self._one  # the batch's only finger's constants, as floats
        d11, d12, d13, d22, d23, d33 = self._mass_entries(
            math.cos(q[1]), math.cos(q[2]), math.cos(q[1] + q[2]), c
        )
        return (d11, d12, d13), (d12, d22, d23), (d13, d23, d33)

    def bias_1(self, q, v):
        """bias of a one-finger batch at q, v (3 floats each), as 3 floats: the same formula
        (_active_bias) on plain floats and math (see mass_matrix_1)."""
        c = self._one
        active = self._active_bias(
            math.sin(q[1]),
            math.sin(q[2]),
            math.sin(q[1] + q[2]),
            math.cos(q[0]),
            math.cos(q[0] + q[1]),
            math.cos(q[0] + q[1] + q[2]),
            *v,
            c,
        )
        return tuple(
            t + b * vj + k * (qj - r)
            for t, b, k, vj, qj, r in zip(active, c["b"], c["k"], v, q, c["rest"], strict=True)
        )

    @functools.cached_property
    def _one(self) -> dict:
        if self.l.shape[0] != 1:
            raise FingerRLError(
                "the single-finger dynamics (mass_matrix_1, "
                f"bias_1) need a batch of one, got {self.l.shape[0]}"
            )
        names = ("A", "B", "E", "d33", "d22c", "d11c")
        one = {n: float(getattr(self, n)[0]) for n in names}
        one.update(
            g1=tuple(float(k[0]) for k in self.g1),
            b=tuple(self.b[0].tolist()),
            k=tuple(self.k[0].tolist()),
            rest=tuple(fg.REST.tolist()),
            g=self.g,
        )
        return one

    def _mass_entries(self, c2, c3, c23, c=None):
        """M's entries (11, 12, 13, 22, 23, 33) from cos(theta2), cos(theta3), cos(theta2 + theta3):
        arrays (N,) with the batch's constants, or floats with a one-finger batch's (c = _one)."""
        A, B, E, d33, d22c, d11c = (
            (self.A, self.B, self.E, self.d33, self.d22c, self.d11c)
            if c is None
            else (c["A"], c["B"], c["E"], c["d33"], c["d22c"], c["d11c"])
        )
        d23 = d33 + E * c3
        d13 = d23 + B * c23
        d22 = d22c + 2 * E * c3
        d12 = d22 + A * c2 + B * c23
        d11 = d11c + 2 * A * c2 + 2 * B * c23 + 2 * E * c3
        return d11, d12, d13, d22, d23, d33

    def _active_bias(self, s2, s3, s23, c1, c12, c123, v1, v2, v3, c=None):
        """C(q, v) v + g(q), per joint, from the sines and cosines bias needs: arrays (N,) with the
        batch's constants, or floats with a one-finger batch's (c = _one)."""
        A, B, E, (k1, k2, k3), g = (
            (self.A, self.B, self.E, self.g1, self.g)
            if c is None
            else (c["A"], c["B"], c["E"], c["g1"], c["g"])
        )
        # dD/dtheta2 and dD/dtheta3 (D does not depend on theta1), entries (11, 12, 13, 22, 23, 33)
        p2 = (-2 * A * s2 - 2 * B * s23, -A * s2 - B * s23, -B * s23, 0 * s2, 0 * s2, 0 * s2)
        p3 = (
            -2 * B * s23 - 2 * E * s3,
            -B * s23 - 2 * E * s3,
            -B * s23 - E * s3,
            -2 * E * s3,
            -E * s3,
            0 * s3,
        )
        # C v = Ddot v - 1/2 (v^T dD/dq_k v)_k, Ddot = p2 v2 + p3 v3
        dd = [a * v2 + b * v3 for a, b in zip(p2, p3, strict=True)]
        d11, d12, d13, d22, d23, d33 = dd
        ddv = (d11 * v1 + d12 * v2 + d13 * v3, d12 * v1 + d22 * v2 + d23 * v3, d13 * v1 + d23 * v2 + d33 * v3)

        def quad(p):
            a11, a12, a13, a22, a23, a33 = p
            return (
                a11 * v1 * v1
                + a22 * v2 * v2
                + a33 * v3 * v3
                + 2 * (a12 * v1 * v2 + a13 * v1 * v3 + a23 * v2 * v3)
            )

        g3 = k3 * c123
        g2 = k2 * c12 + g3
        return (
            ddv[0] - 0.5 * (0 * v1) + g * (k1 * c1 + g2),
            ddv[1] - 0.5 * quad(p2) + g * g2,
            ddv[2] - 0.5 * quad(p3) + g * g3,
        )

    def accel(self, q, v, tau):
        return np.linalg.solve(self.mass_matrix(q), (tau - self.bias(q, v))[..., None])[..., 0]

    def step(self, q, v, tau):
        """Hold tau (N m) for one 1 ms step: RK4 with SUBSTEPS substeps, as the env."""
        h = CONTROL_DT / SUBSTEPS
        for _ in range(SUBSTEPS):
            a1 = self.accel(q, v, tau)
            q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
            a2 = self.accel(q2, v2, tau)
            q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
            a3 = self.accel(q3, v3, tau)
            q4, v4 = q + h * v3, v + h * a3
            a4 = self.accel(q4, v4, tau)
            q = q + h / 6 * (v + 2 * (v2 + v3) + v4)
            v = v + h / 6 * (a1 + 2 * (a2 + a3) + a4)
        return q, v

    def fingertip(self, q):
        return fg.fingertip(q, self.l)

    @classmethod
    def of(cls, cases, nominal=False, passive=True):
        """The fingers of `cases`; nominal=True: Table 1 masses at each case's scale, with the
        cases' damping and stiffness if passive, else none."""
        scales = [c.scale for c in cases]
        col = lambda what: np.array([getattr(c, what) for c in cases], float)  # noqa: E731
        if nominal:
            return cls(scales, damping=col("damping"), stiffness=col("stiffness")) if passive else cls(scales)
        return cls(scales, col("mass"), col("inertia"), col("damping"), col("stiffness"))
