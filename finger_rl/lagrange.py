"""The paper's Euler-Lagrange equations (Eq. 1-4) for the planar 3R chain, derived by hand.

    D(theta) theta_ddot + C(theta, theta_dot) theta_dot + g(theta) = tau

Written in closed form, independently of Pinocchio, so the tests can hold one against the other.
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

    P  = g (m1 y_c1 + m2 y_c2 + m3 y_c3), y_c1 = lc1 s1, y_c2 = l1 s1 + lc2 s12, y_c3 = l1 s1 + l2 s12 + lc3 s123
    g1 = g [(m1 lc1 + (m2 + m3) l1) c1 + (m2 lc2 + m3 l2) c12 + m3 lc3 c123]
    g2 = g [(m2 lc2 + m3 l2) c12 + m3 lc3 c123]
    g3 = g m3 lc3 c123
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from finger_rl import finger as fg


@dataclass(frozen=True)
class ChainParameters:
    """l, lc, m, I (about z through the COM) per phalanx, SI."""

    l: np.ndarray
    lc: np.ndarray
    m: np.ndarray
    inertia: np.ndarray
    gravity: float = fg.GRAVITY

    @classmethod
    def of(cls, finger: fg.Finger, inertia: str | None = None, gravity: float = fg.GRAVITY) -> "ChainParameters":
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
    d11 = (i1 + i2 + i3 + m1 * lc1**2 + m2 * (l1**2 + lc2**2) + m3 * (l1**2 + l2**2 + lc3**2)
           + 2 * a * c2 + 2 * b * c23 + 2 * e * c3)
    return np.array([[d11, d12, d13], [d12, d22, d23], [d13, d23, d33]])


def mass_matrix_partials(theta, p: ChainParameters) -> np.ndarray:
    """dD/dtheta_k as an array [k, i, j]. D does not depend on theta1."""
    _, t2, t3 = theta
    a, b, e = p._couplings()
    s2, s3, s23 = np.sin(t2), np.sin(t3), np.sin(t2 + t3)
    dd = np.zeros((3, 3, 3))
    # d/d theta2
    dd[1] = [[-2 * a * s2 - 2 * b * s23, -a * s2 - b * s23, -b * s23],
             [-a * s2 - b * s23, 0.0, 0.0],
             [-b * s23, 0.0, 0.0]]
    # d/d theta3
    dd[2] = [[-2 * b * s23 - 2 * e * s3, -b * s23 - 2 * e * s3, -b * s23 - e * s3],
             [-b * s23 - 2 * e * s3, -2 * e * s3, -e * s3],
             [-b * s23 - e * s3, -e * s3, 0.0]]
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
