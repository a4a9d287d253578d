"""The closed-form dynamics of N planar 3R fingers, each with its own masses, inertias, damping and
stiffness: ChainBatch, (N, 3) arrays, and its single-finger float forms (mass_matrix_1, bias_1).

pin.abaInParallel serves one model for a whole batch, so per-finger masses cannot go through it;
the chain is evaluated here in closed form (finger_rl.sim.equations, on (N,) arrays, or on floats
for one finger), which tests hold against Pinocchio with a patched model and against
FingerTrajectoryEnv.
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
from finger_rl.sim import equations as eq
from finger_rl.sim import lagrange as lg
from finger_rl.sim.integrators import CONTROL_DT

SUBSTEPS = 2  # the env's default integrator, rk4-2


# Room for every size a training meets: the generalist's builds two batches of the same sizes per
# collection (its teacher's and its student's), 512 at once, and an evicted size is meshed again.
@functools.lru_cache(maxsize=8192)
def chain_parameters(scale: float) -> lg.ChainParameters:
    """The Table 1 chain at a scale, kept: building it meshes the phalanges (a few ms), and a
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
        self.constants = eq.chain_constants(self.l.T, self.lc.T, self.m.T, self.i.T, self.g)

    def mass_matrix(self, q):
        """D(q), (N, 3, 3)."""
        d11, d12, d13, d22, d23, d33 = eq.mass_entries(self.constants, q.T, np)
        out = np.empty((q.shape[0], 3, 3))
        out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = d11, d12, d13
        out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = d12, d22, d23
        out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = d13, d23, d33
        return out

    def bias(self, q, v):
        """C(q, v) v + g(q) + the passive torque b v + k (q - rest), (N, 3)."""
        out = self.b * v + self.k * (q - fg.REST)
        h1, h2, h3 = eq.bias_entries(self.constants, q.T, v.T, np)
        out[:, 0] += h1
        out[:, 1] += h2
        out[:, 2] += h3
        return out

    def mass_matrix_1(self, q):
        """mass_matrix of a one-finger batch at q (3 floats), as three rows of floats: the same
        equations on plain Python floats and math.cos, for a controller's single step, where the
        (1, 3) arrays' overhead is most of the time (finger_rl.agents.generalist_step.FingerMemory)."""
        d11, d12, d13, d22, d23, d33 = eq.mass_entries(self._one[0], q, math)
        return (d11, d12, d13), (d12, d22, d23), (d13, d23, d33)

    def bias_1(self, q, v):
        """bias of a one-finger batch at q, v (3 floats each), as 3 floats (see mass_matrix_1)."""
        k, (b1, b2, b3), (k1, k2, k3), (r1, r2, r3) = self._one
        h1, h2, h3 = eq.bias_entries(k, q, v, math)
        return (
            h1 + b1 * v[0] + k1 * (q[0] - r1),
            h2 + b2 * v[1] + k2 * (q[1] - r2),
            h3 + b3 * v[2] + k3 * (q[2] - r3),
        )

    @functools.cached_property
    def _one(self) -> tuple:
        """The batch's only finger as floats: (its constants, damping, stiffness, the rest angles)."""
        if self.l.shape[0] != 1:
            raise FingerRLError(
                "the single-finger dynamics (mass_matrix_1, "
                f"bias_1) need a batch of one, got {self.l.shape[0]}"
            )
        return (
            eq.ChainConstants(*(float(c[0]) for c in self.constants)),
            tuple(self.b[0].tolist()),
            tuple(self.k[0].tolist()),
            tuple(fg.REST.tolist()),
        )

    def accel(self, q, v, tau):
        """D(q)^-1 (tau - bias(q, v)), (N, 3), by D's cofactors (equations.solve)."""
        r = (tau - self.bias(q, v)).T
        out = np.empty(r.shape[::-1])
        out[:, 0], out[:, 1], out[:, 2] = eq.solve(eq.mass_entries(self.constants, q.T, np), r)
        return out

    def accel_1(self, q, v, tau) -> tuple:
        """accel of a one-finger batch at q, v, tau (3 floats each), as 3 floats (see mass_matrix_1)."""
        b1, b2, b3 = self.bias_1(q, v)
        return eq.solve(eq.mass_entries(self._one[0], q, math), (tau[0] - b1, tau[1] - b2, tau[2] - b3))

    def step_1(self, q, v, tau) -> tuple:
        """step of a one-finger batch on 3 floats each: the same RK4 on plain floats ((q, v), tuples),
        6x faster than on (1, 3) arrays, whose overhead is most of the time (scripts/bench's
        bench_hwcpolicy.py times the single policy's step that runs it)."""
        h = CONTROL_DT / SUBSTEPS

        def ahead(x, dx, f):
            return tuple(a + f * b for a, b in zip(x, dx, strict=True))

        for _ in range(SUBSTEPS):
            a1 = self.accel_1(q, v, tau)
            q2, v2 = ahead(q, v, 0.5 * h), ahead(v, a1, 0.5 * h)
            a2 = self.accel_1(q2, v2, tau)
            q3, v3 = ahead(q, v2, 0.5 * h), ahead(v, a2, 0.5 * h)
            a3 = self.accel_1(q3, v3, tau)
            q4, v4 = ahead(q, v3, h), ahead(v, a3, h)
            a4 = self.accel_1(q4, v4, tau)
            q = tuple(
                qi + h / 6 * (vi + 2 * (b + c) + d) for qi, vi, b, c, d in zip(q, v, v2, v3, v4, strict=True)
            )
            v = tuple(
                vi + h / 6 * (a + 2 * (b + c) + d) for vi, a, b, c, d in zip(v, a1, a2, a3, a4, strict=True)
            )
        return q, v

    def step(self, q, v, tau):
        """Hold tau (N m) for one 1 ms step: RK4 with SUBSTEPS substeps, as the env. A batch of one
        finger runs step_1, the same RK4 on plain floats (a single policy's step)."""
        if self.l.shape[0] == 1:
            t = np.broadcast_to(np.asarray(tau, float), (1, 3))[0]
            q1, v1 = self.step_1(tuple(q[0].tolist()), tuple(v[0].tolist()), tuple(t.tolist()))
            return np.array([q1]), np.array([v1])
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
