"""The planar 3R chain's closed-form equations (the paper's Eq. 1-4), written once.

    D(theta) theta_ddot + C(theta, theta_dot) theta_dot + g(theta) = tau

Every closed-form evaluation of the chain in finger_rl calls the functions here: chain.ChainBatch
(numpy over N fingers, and plain floats for one finger's control step), lagrange.BatchedChain
(the batched env's backend="lagrange"), lagrange's per-finger reference, the residual
generalist's base in torch (finger_rl.deploy.residual.ComputedTorqueBase) and its C source,
which finger_rl.deploy.ctrace generates by running these same functions on expression-tracing
values. So each function is arithmetic (+, -, *) on its arguments and `ops.cos` / `ops.sin`, with
`ops` any namespace that has them: numpy, math, torch, or a tracer. Arguments are per-joint
sequences (q = (theta1, theta2, theta3)) of whatever `ops` takes: floats, (N,) arrays, tensors.

With COM i at distance lc_i along phalanx i, c_ij... = cos(theta_i + theta_j + ...), likewise s:

    A = m2 l1 lc2 + m3 l1 l2     (couples phalanx 1 with 2, through cos theta2)
    B = m3 l1 lc3                (couples 1 with 3, through cos(theta2 + theta3))
    E = m3 l2 lc3                (couples 2 with 3, through cos theta3)
    k33 = I3 + m3 lc3^2,  k22 = I2 + k33 + m2 lc2^2 + m3 l2^2,  k11 = I1 + k22 + m1 lc1^2 + (m2 + m3) l1^2

    d11 = k11 + 2 (A c2 + B c23 + E c3)     d12 = k22 + 2 E c3 + A c2 + B c23     d13 = k33 + E c3 + B c23
    d22 = k22 + 2 E c3                      d23 = k33 + E c3                      d33 = k33

    V  = G1 s1 + G2 s12 + G3 s123 (the potential),   g = dV/dtheta:
    g3 = G3 c123,  g2 = G2 c12 + g3,  g1 = G1 c1 + g2,
    G1 = g (m1 lc1 + (m2 + m3) l1),  G2 = g (m2 lc2 + m3 l2),  G3 = g m3 lc3

and C(theta, theta_dot) theta_dot (the Christoffel symbols of D, summed; finger_rl.sim.lagrange
derives them from D's derivatives, and the tests hold the two against each other and Pinocchio):

    h1 = -P (2 qd1 qd2 + qd2^2) - R (2 qd1 qd3 + 2 qd2 qd3 + qd3^2)
    h2 =  P qd1^2 - S (2 qd1 qd3 + 2 qd2 qd3 + qd3^2)
    h3 =  Q qd1^2 + S (qd1 + qd2)^2
    with P = A s2 + B s23, Q = B s23, R = B s23 + E s3, S = E s3.

Table 1 scales lengths by s, masses by s^3 and inertias by s^5, so the inertial constants
(A, B, E, k: mass x length^2) at size s are s^5 times their size-1 values and the gravity
constants (mass x length) s^4 times: `scaled`.
"""

from __future__ import annotations

from typing import Any, NamedTuple


class ChainConstants(NamedTuple):
    """The constants of the equations (module docstring): floats, or (N,) arrays for N chains."""

    a: Any  # kg m^2: the couplings A, B, E
    b: Any
    e: Any
    k11: Any  # kg m^2: the mass matrix's constant parts
    k22: Any
    k33: Any
    g1: Any  # N m: the gravity constants G1, G2, G3
    g2: Any
    g3: Any


CONSTANT_NAMES = ChainConstants._fields  # a, b, e, k11, k22, k33, g1, g2, g3


def chain_constants(l, lc, m, inertia, gravity) -> ChainConstants:  # noqa: E741 (l as in the equations)
    """The constants from per-phalanx lengths l, COM distances lc, masses m and inertias about the
    COM (each 3 entries, floats or (N,) arrays) and the gravity (m/s^2). l3 does not enter."""
    (l1, l2, _), (lc1, lc2, lc3), (m1, m2, m3), (i1, i2, i3) = l, lc, m, inertia
    k33 = i3 + m3 * lc3**2
    k22 = i2 + k33 + m2 * lc2**2 + m3 * l2**2
    return ChainConstants(
        m2 * l1 * lc2 + m3 * l1 * l2,
        m3 * l1 * lc3,
        m3 * l2 * lc3,
        i1 + k22 + m1 * lc1**2 + (m2 + m3) * l1**2,
        k22,
        k33,
        gravity * (m1 * lc1 + (m2 + m3) * l1),
        gravity * (m2 * lc2 + m3 * l2),
        gravity * m3 * lc3,
    )


def scaled(k: ChainConstants, s) -> ChainConstants:
    """The constants of a Table 1 chain at size s from its size-1 constants k (module docstring)."""
    s4 = s * s * s * s
    s5 = s4 * s
    a, b, e, k11, k22, k33, g1, g2, g3 = k
    return ChainConstants(a * s5, b * s5, e * s5, k11 * s5, k22 * s5, k33 * s5, g1 * s4, g2 * s4, g3 * s4)


def mass_entries(k: ChainConstants, q, ops):
    """D(theta)'s entries (d11, d12, d13, d22, d23, d33) at q (D does not depend on theta1)."""
    a, b, e, k11, k22, k33, _, _, _ = k
    t2, t3 = q[1], q[2]
    ac2, bc23, ec3 = a * ops.cos(t2), b * ops.cos(t2 + t3), e * ops.cos(t3)
    d23 = k33 + ec3
    d13 = d23 + bc23
    d22 = k22 + 2.0 * ec3
    d12 = d22 + ac2 + bc23
    d11 = k11 + 2.0 * (ac2 + bc23 + ec3)
    return d11, d12, d13, d22, d23, k33


def gravity_entries(k: ChainConstants, q, ops):
    """g(theta) = dV/dtheta, per joint."""
    _, _, _, _, _, _, k1, k2, k3 = k
    t1 = q[0]
    t12 = t1 + q[1]
    g3 = k3 * ops.cos(t12 + q[2])
    g2 = k2 * ops.cos(t12) + g3
    return k1 * ops.cos(t1) + g2, g2, g3


def potential_energy(k: ChainConstants, q, ops):
    """V(theta), the potential whose gradient gravity_entries is (lagrange checks one by the other)."""
    _, _, _, _, _, _, k1, k2, k3 = k
    t1 = q[0]
    t12 = t1 + q[1]
    return k1 * ops.sin(t1) + k2 * ops.sin(t12) + k3 * ops.sin(t12 + q[2])


def velocity_entries(k: ChainConstants, q, v, ops):
    """C(theta, theta_dot) theta_dot, per joint (h1, h2, h3 of the module docstring)."""
    a, b, e, _, _, _, _, _, _ = k
    t2, t3 = q[1], q[2]
    w1, w2, w3 = v[0], v[1], v[2]
    bs23, s = b * ops.sin(t2 + t3), e * ops.sin(t3)
    p, r = a * ops.sin(t2) + bs23, bs23 + s
    w12 = w1 + w2
    far = w3 * (2.0 * w12 + w3)  # 2 qd1 qd3 + 2 qd2 qd3 + qd3^2
    ww1 = w1 * w1
    return (
        -(p * (w2 * (2.0 * w1 + w2)) + r * far),
        p * ww1 - s * far,
        bs23 * ww1 + s * (w12 * w12),
    )


def bias_entries(k: ChainConstants, q, v, ops):
    """C(theta, theta_dot) theta_dot + g(theta), per joint."""
    h1, h2, h3 = velocity_entries(k, q, v, ops)
    g1, g2, g3 = gravity_entries(k, q, ops)
    return h1 + g1, h2 + g2, h3 + g3


def solve(d, r):
    """x with D x = r, D symmetric given by its entries d (d11, d12, d13, d22, d23, d33), by its
    cofactors (D is positive definite: the determinant is never 0)."""
    d11, d12, d13, d22, d23, d33 = d
    r1, r2, r3 = r
    c11, c12, c13 = d22 * d33 - d23 * d23, d13 * d23 - d12 * d33, d12 * d23 - d13 * d22
    c22, c23, c33 = d11 * d33 - d13 * d13, d12 * d13 - d11 * d23, d11 * d22 - d12 * d12
    inv = 1.0 / (d11 * c11 + d12 * c12 + d13 * c13)
    return (
        (c11 * r1 + c12 * r2 + c13 * r3) * inv,
        (c12 * r1 + c22 * r2 + c23 * r3) * inv,
        (c13 * r1 + c23 * r2 + c33 * r3) * inv,
    )
