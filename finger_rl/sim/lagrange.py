"""The paper's Euler-Lagrange derivation (Eq. 1-4) for the planar 3R chain, one finger: the reference.

    D(theta) theta_ddot + C(theta, theta_dot) theta_dot + g(theta) = tau

The chain's closed-form terms are written once, in finger_rl.sim.equations; here D (its
mass_entries) and the potential V (its potential_energy) are taken from there and C and g are
derived from them as the Euler-Lagrange equations do, by differentiation (exact, forward-mode
dual numbers, no hand-written derivative):

    c_ijk = 1/2 (d d_kj / d theta_i + d d_ki / d theta_j - d d_ij / d theta_k),  C_kj = sum_i c_ijk qd_i
    g_k = dV / d theta_k

so the tests can hold the closed form's C theta_dot and g (equations.bias_entries) against this
derivation, and all of it against Pinocchio. BatchedChain (the end of the module) evaluates the
closed form over N fingers at once as the batched env's faster backend (batched.py,
backend="lagrange").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import equations as eq


@dataclass(frozen=True)
class ChainParameters:
    """l, lc, m, I (about z through the COM) per phalanx, SI."""

    l: np.ndarray  # noqa: E741 (the lengths' symbol, l, in the equations; a public field)
    lc: np.ndarray
    m: np.ndarray
    inertia: np.ndarray
    gravity: float = fg.GRAVITY

    @classmethod
    def of(
        cls, finger: fg.Finger, inertia: str | None = None, gravity: float = fg.GRAVITY
    ) -> ChainParameters:
        props = finger.mass_properties(inertia)
        return cls(
            l=finger.lengths,
            lc=np.array([p.com[0] for p in props]),
            m=np.array([p.mass for p in props]),
            inertia=np.array([p.inertia[2, 2] for p in props]),
            gravity=gravity,
        )

    def constants(self) -> eq.ChainConstants:
        """The equations' constants (floats) of this chain."""
        return eq.chain_constants(
            *(np.asarray(x, float).tolist() for x in (self.l, self.lc, self.m, self.inertia)),
            float(self.gravity),
        )


class _Dual:
    """x + dx eps with eps^2 = 0: evaluating a function of the equations on these gives its value
    and its derivative along the seeds' direction (forward-mode differentiation)."""

    __slots__ = ("x", "dx")

    def __init__(self, x, dx=0.0):
        self.x, self.dx = float(x), float(dx)

    @staticmethod
    def lift(u) -> _Dual:
        return u if isinstance(u, _Dual) else _Dual(u)

    def __add__(self, o):
        o = _Dual.lift(o)
        return _Dual(self.x + o.x, self.dx + o.dx)

    __radd__ = __add__

    def __neg__(self):
        return _Dual(-self.x, -self.dx)

    def __sub__(self, o):
        return self + (-_Dual.lift(o))

    def __rsub__(self, o):
        return _Dual.lift(o) - self

    def __mul__(self, o):
        o = _Dual.lift(o)
        return _Dual(self.x * o.x, self.x * o.dx + self.dx * o.x)

    __rmul__ = __mul__


class _DualOps:
    """The `ops` of finger_rl.sim.equations on _Dual values."""

    @staticmethod
    def cos(u):
        u = _Dual.lift(u)
        return _Dual(math.cos(u.x), -math.sin(u.x) * u.dx)

    @staticmethod
    def sin(u):
        u = _Dual.lift(u)
        return _Dual(math.sin(u.x), math.cos(u.x) * u.dx)


def _gradients(fn, theta):
    """[d fn(theta) / d theta_k for k in 0, 1, 2], each as what fn returns (a tuple or one value)."""
    out = []
    for k in range(3):
        value = fn([_Dual(t, 1.0 if i == k else 0.0) for i, t in enumerate(np.asarray(theta, float))])
        value = value if isinstance(value, tuple) else (value,)
        out.append([getattr(u, "dx", 0.0) for u in value])  # a constant entry (d33) is a float
    return out


def _symmetric(d11, d12, d13, d22, d23, d33) -> np.ndarray:
    return np.array([[d11, d12, d13], [d12, d22, d23], [d13, d23, d33]], float)


def mass_matrix(theta, p: ChainParameters) -> np.ndarray:
    """D(theta) (equations.mass_entries)."""
    return _symmetric(*eq.mass_entries(p.constants(), np.asarray(theta, float), np))


def mass_matrix_partials(theta, p: ChainParameters) -> np.ndarray:
    """dD/dtheta_k as an array [k, i, j], differentiated from equations.mass_entries."""
    k = p.constants()
    return np.array([_symmetric(*g) for g in _gradients(lambda q: eq.mass_entries(k, q, _DualOps), theta)])


def christoffel(theta, p: ChainParameters) -> np.ndarray:
    """c[i, j, k] = 1/2 (d d_kj/d theta_i + d d_ki/d theta_j - d d_ij/d theta_k)."""
    dd = mass_matrix_partials(theta, p)  # dd[k, i, j] = d d_ij / d theta_k
    c = np.empty((3, 3, 3))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                c[i, j, k] = 0.5 * (dd[i, k, j] + dd[j, k, i] - dd[k, i, j])
    return c


def coriolis_matrix(theta, theta_dot, p: ChainParameters) -> np.ndarray:
    """C[k, j] = sum_i c_ijk theta_dot_i."""
    return np.einsum("ijk,i->kj", christoffel(theta, p), np.asarray(theta_dot, float))


def gravity_vector(theta, p: ChainParameters) -> np.ndarray:
    """g_k = dV/d theta_k, differentiated from equations.potential_energy."""
    k = p.constants()
    return np.array([g[0] for g in _gradients(lambda q: eq.potential_energy(k, q, _DualOps), theta)])


def bias(theta, theta_dot, p: ChainParameters) -> np.ndarray:
    """C(theta, theta_dot) theta_dot + g(theta), by the derivation above."""
    return coriolis_matrix(theta, theta_dot, p) @ np.asarray(theta_dot, float) + gravity_vector(theta, p)


def forward_dynamics(theta, theta_dot, tau, p: ChainParameters) -> np.ndarray:
    """theta_ddot = D^-1 (tau - C theta_dot - g)."""
    return np.linalg.solve(mass_matrix(theta, p), np.asarray(tau, float) - bias(theta, theta_dot, p))


class BatchedChain:
    """The closed-form equations (finger_rl.sim.equations) for N chains at once, each with its own
    masses and inertias: the alternative to Pinocchio's ABA in batched.BatchedDynamics
    (backend="lagrange"). D theta_ddot = tau - C theta_dot - g is solved by D's cofactors
    (equations.solve). The parameters are read from a Pinocchio model (from_model), so both
    backends step the same URDF; the rounding differs, so they agree to about 1e-15 relative
    per call, not bit for bit.
    """

    def __init__(self, l, lc, m, inertia, gravity: float):  # noqa: E741 (l as in the docstring's equations)
        self.l = np.asarray(l, float)  # (3,), shared
        self.lc = np.asarray(lc, float)  # (N, 3)
        self.m0, self.inertia0 = np.array(m, float), np.array(inertia, float)  # (N, 3), the nominal
        self.gravity = float(gravity)
        self.m, self.inertia = self.m0.copy(), self.inertia0.copy()  # with the factors (set_factors)
        self._stale = True  # the per-finger constants (_constants) are computed at the next call

    @classmethod
    def from_model(cls, model, n: int) -> BatchedChain:
        """n copies of a planar 3R Pinocchio model: revolute z joints placed along x, COMs on x,
        gravity along -y (what urdf.py writes). Anything else is refused, but for COM offsets off
        the x axis below 1e-12 m (a mesh's integration noise, about 1e-19 m). Only I_zz enters:
        with every axis along z, the products of inertia load the joints' bearings, not their
        motion."""
        if model.nq != 3 or any(model.joints[j].shortname() != "JointModelRZ" for j in range(1, 4)):
            raise FingerRLError("the closed-form dynamics need a chain of three revolute z joints")
        placements = [model.jointPlacements[j] for j in range(1, 4)]
        levers = [model.inertias[j].lever for j in range(1, 4)]
        if (
            any(
                not np.allclose(p.rotation, np.eye(3), atol=0) or np.any(p.translation[1:])
                for p in placements
            )
            or any(np.any(np.abs(c[1:]) > 1e-12) for c in levers)
            or np.any(model.gravity.linear[[0, 2]])
            or np.any(model.gravity.angular)
        ):
            raise FingerRLError(
                "the closed-form dynamics need joints placed along x, COMs on x and gravity along -y"
            )
        # l3 does not enter the dynamics
        lengths = [placements[1].translation[0], placements[2].translation[0], 0.0]
        row = lambda values: np.tile(np.asarray(values, float), (int(n), 1))  # noqa: E731
        return cls(
            lengths,
            row([c[0] for c in levers]),
            row([model.inertias[j].mass for j in range(1, 4)]),
            row([model.inertias[j].inertia[2, 2] for j in range(1, 4)]),
            -model.gravity.linear[1],
        )

    def set_factors(self, mass_factors, inertia_factors, rows=slice(None)):
        """Scale the phalanges' masses and their inertias about the COM (as dynamics.varied_inertia)
        of the fingers `rows`; the per-finger constants follow at the next call."""
        self.m[rows] = self.m0[rows] * mass_factors
        self.inertia[rows] = self.inertia0[rows] * inertia_factors
        self._stale = True

    def _constants(self):
        self._stale = False
        self.k = eq.chain_constants(self.l, self.lc.T, self.m.T, self.inertia.T, self.gravity)

    def gravity_vector(self, q):
        """g(theta) of every chain, (N, 3)."""
        if self._stale:
            self._constants()
        return np.stack(eq.gravity_entries(self.k, np.asarray(q, float).T, np), axis=1)

    def forward_dynamics(self, q, v, tau):
        """theta_ddot of every chain, (N, 3) arrays in and out."""
        if self._stale:
            self._constants()
        q, tau = np.asarray(q, float).T, np.asarray(tau, float).T
        h1, h2, h3 = eq.velocity_entries(self.k, q, np.asarray(v, float).T, np)
        g1, g2, g3 = eq.gravity_entries(self.k, q, np)
        x = eq.solve(eq.mass_entries(self.k, q, np), (tau[0] - h1 - g1, tau[1] - h2 - g2, tau[2] - h3 - g3))
        out = np.empty((q.shape[1], 3))
        out[:, 0], out[:, 1], out[:, 2] = x
        return out
