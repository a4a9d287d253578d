"""The paper's Euler-Lagrange equations (Eq. 1-4) for the planar 3R chain, derived by hand.

    D(theta) theta_ddot + C(theta, theta_dot) theta_dot + g(theta) = tau

Written in closed form, independently of Pinocchio, so the tests can hold one against the other;
BatchedChain (the end of the module) evaluates them over N fingers at once as the batched env's
faster backend (batched.py, backend="lagrange"). chain.ChainBatch, the generalist's
simulator, has its own vectorised form of the same equations, kept as it is because the shipped
generalist's numbers were made with its rounding.
With COM i at distance lc_i along phalanx i, and c_ij... = cos(theta_i + theta_j + ...):

    A = m2 l1 lc2 + m3 l1 l2     (couples phalanx 1 with 2, through cos theta2)
    B = m3 l1 lc3                (couples 1 with 3, through cos(theta2 + theta3))
    E = m3 l2 lc3                (couples 2 with 3, through cos theta3)

    d11 = I1+I2+I3 + m1 lc1^2 + m2 (l1^2 + lc2^2) + m3 (l1^2 + l2^2 + lc3^2) + 2A c2 + 2B c23 + 2E c3
    d12 = I2+I3 + m2 lc2^2 + m3 (l2^2 + lc3^2) + A c2 + B c23 + 2E c3
    d13 = I3 + m3 lc3^2 + B c23 + E c3
    d22 = I2+I3 + m2 lc2^2 + m3 (l2^2 + lc3^2) + 2E c3
    d23 = I3 + m3 lc3^2 + E c3
    d33 = I3 + m3 lc3^2

    c_ijk = 1/2 (d d_kj / d theta_i + d d_ki / d theta_j - d d_ij / d theta_k),  C_kj = sum_i c_ijk qd_i

    P  = g (m1 y_c1 + m2 y_c2 + m3 y_c3),
         y_c1 = lc1 s1, y_c2 = l1 s1 + lc2 s12, y_c3 = l1 s1 + l2 s12 + lc3 s123
    g1 = g [(m1 lc1 + (m2 + m3) l1) c1 + (m2 lc2 + m3 l2) c12 + m3 lc3 c123]
    g2 = g [(m2 lc2 + m3 l2) c12 + m3 lc3 c123]
    g3 = g m3 lc3 c123
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg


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

    def _couplings(self):
        (l1, l2, _), (_, lc2, lc3), (_, m2, m3) = self.l, self.lc, self.m
        return m2 * l1 * lc2 + m3 * l1 * l2, m3 * l1 * lc3, m3 * l2 * lc3


def mass_matrix(theta, p: ChainParameters) -> np.ndarray:
    """D(theta)."""
    _, t2, t3 = theta
    (l1, l2, _), (lc1, lc2, lc3), (m1, m2, m3), (i1, i2, i3) = p.l, p.lc, p.m, p.inertia
    a, b, e = p._couplings()
    c2, c3, c23 = np.cos(t2), np.cos(t3), np.cos(t2 + t3)
    d33 = i3 + m3 * lc3**2
    d23 = d33 + e * c3
    d13 = d33 + b * c23 + e * c3
    d22 = i2 + i3 + m2 * lc2**2 + m3 * (l2**2 + lc3**2) + 2 * e * c3
    d12 = i2 + i3 + m2 * lc2**2 + m3 * (l2**2 + lc3**2) + a * c2 + b * c23 + 2 * e * c3
    d11 = (
        i1
        + i2
        + i3
        + m1 * lc1**2
        + m2 * (l1**2 + lc2**2)
        + m3 * (l1**2 + l2**2 + lc3**2)
        + 2 * a * c2
        + 2 * b * c23
        + 2 * e * c3
    )
    return np.array([[d11, d12, d13], [d12, d22, d23], [d13, d23, d33]])


def mass_matrix_partials(theta, p: ChainParameters) -> np.ndarray:
    """dD/dtheta_k as an array [k, i, j]. D does not depend on theta1."""
    _, t2, t3 = theta
    a, b, e = p._couplings()
    s2, s3, s23 = np.sin(t2), np.sin(t3), np.sin(t2 + t3)
    dd = np.zeros((3, 3, 3))
    # d/d theta2
    dd[1] = [
        [-2 * a * s2 - 2 * b * s23, -a * s2 - b * s23, -b * s23],
        [-a * s2 - b * s23, 0.0, 0.0],
        [-b * s23, 0.0, 0.0],
    ]
    # d/d theta3
    dd[2] = [
        [-2 * b * s23 - 2 * e * s3, -b * s23 - 2 * e * s3, -b * s23 - e * s3],
        [-b * s23 - 2 * e * s3, -2 * e * s3, -e * s3],
        [-b * s23 - e * s3, -e * s3, 0.0],
    ]
    return dd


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
    """g_k = dP/d theta_k."""
    t1, t2, t3 = theta
    (l1, l2, _), (lc1, lc2, lc3), (m1, m2, m3) = p.l, p.lc, p.m
    c1, c12, c123 = np.cos(t1), np.cos(t1 + t2), np.cos(t1 + t2 + t3)
    g3 = m3 * lc3 * c123
    g2 = (m2 * lc2 + m3 * l2) * c12 + g3
    g1 = (m1 * lc1 + (m2 + m3) * l1) * c1 + g2
    return p.gravity * np.array([g1, g2, g3])


def bias(theta, theta_dot, p: ChainParameters) -> np.ndarray:
    """C(theta, theta_dot) theta_dot + g(theta)."""
    return coriolis_matrix(theta, theta_dot, p) @ np.asarray(theta_dot, float) + gravity_vector(theta, p)


def forward_dynamics(theta, theta_dot, tau, p: ChainParameters) -> np.ndarray:
    """theta_ddot = D^-1 (tau - C theta_dot - g)."""
    return np.linalg.solve(mass_matrix(theta, p), np.asarray(tau, float) - bias(theta, theta_dot, p))


class BatchedChain:
    """The equations above for N chains at once, each with its own masses and inertias: the
    closed-form alternative to Pinocchio's ABA in batched.BatchedDynamics (backend="lagrange").

    D, C qd and g are written out per entry as arrays over the fingers, and D qdd = r is solved by
    its cofactors (D is symmetric positive definite). C qd is

        h1 = -P (2 qd1 qd2 + qd2^2) - R (2 qd1 qd3 + 2 qd2 qd3 + qd3^2)
        h2 =  P qd1^2 - S (2 qd1 qd3 + 2 qd2 qd3 + qd3^2)
        h3 =  Q qd1^2 + S (qd1 + qd2)^2

    with P = A s2 + B s23, Q = B s23, R = B s23 + E s3, S = E s3 (s23 = sin(theta2 + theta3)).
    The parameters are read from a Pinocchio model (from_model), so both backends step the same
    URDF; the rounding differs, so they agree to about 1e-15 relative per call, not bit for bit.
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
        (l1, l2, _), (lc1, lc2, lc3) = self.l, self.lc.T
        (m1, m2, m3), (i1, i2, i3) = self.m.T, self.inertia.T
        self.a, self.b, self.e = m2 * l1 * lc2 + m3 * l1 * l2, m3 * l1 * lc3, m3 * l2 * lc3
        self.k33 = i3 + m3 * lc3**2
        self.k22 = i2 + self.k33 + m2 * lc2**2 + m3 * l2**2
        self.k11 = i1 + self.k22 + m1 * lc1**2 + (m2 + m3) * l1**2
        g = self.gravity
        self.g1, self.g2, self.g3 = g * (m1 * lc1 + (m2 + m3) * l1), g * (m2 * lc2 + m3 * l2), g * m3 * lc3

    def _gravity(self, t1, t12, t123):
        g3 = self.g3 * np.cos(t123)
        g2 = self.g2 * np.cos(t12) + g3
        return self.g1 * np.cos(t1) + g2, g2, g3

    def gravity_vector(self, q):
        """g(theta) of every chain, (N, 3)."""
        if self._stale:
            self._constants()
        t1, t2, t3 = np.asarray(q, float).T
        t12 = t1 + t2
        return np.stack(self._gravity(t1, t12, t12 + t3), axis=1)

    def forward_dynamics(self, q, v, tau):
        """theta_ddot of every chain, (N, 3) arrays in and out."""
        if self._stale:
            self._constants()
        (t1, t2, t3), (w1, w2, w3), (u1, u2, u3) = (
            np.asarray(q, float).T,
            np.asarray(v, float).T,
            np.asarray(tau, float).T,
        )
        t23, t12 = t2 + t3, t1 + t2
        ac2, bc23, ec3 = self.a * np.cos(t2), self.b * np.cos(t23), self.e * np.cos(t3)
        d23 = self.k33 + ec3
        d13 = d23 + bc23
        d22 = self.k22 + 2.0 * ec3
        d12 = d22 + ac2 + bc23
        d11 = self.k11 + 2.0 * (ac2 + bc23 + ec3)
        d33 = self.k33
        bs23, s = self.b * np.sin(t23), self.e * np.sin(t3)
        p, r = self.a * np.sin(t2) + bs23, bs23 + s
        w12 = w1 + w2
        far = w3 * (2.0 * w12 + w3)  # 2 qd1 qd3 + 2 qd2 qd3 + qd3^2
        g1, g2, g3 = self._gravity(t1, t12, t12 + t3)
        r1 = u1 + p * (w2 * (2.0 * w1 + w2)) + r * far - g1
        r2 = u2 - p * (w1 * w1) + s * far - g2
        r3 = u3 - bs23 * (w1 * w1) - s * (w12 * w12) - g3
        c11, c12, c13 = d22 * d33 - d23 * d23, d13 * d23 - d12 * d33, d12 * d23 - d13 * d22
        c22, c23, c33 = d11 * d33 - d13 * d13, d12 * d13 - d11 * d23, d11 * d22 - d12 * d12
        inv = 1.0 / (d11 * c11 + d12 * c12 + d13 * c13)
        out = np.empty((len(t1), 3))
        out[:, 0] = (c11 * r1 + c12 * r2 + c13 * r3) * inv
        out[:, 1] = (c12 * r1 + c22 * r2 + c23 * r3) * inv
        out[:, 2] = (c13 * r1 + c23 * r2 + c33 * r3) * inv
        return out
