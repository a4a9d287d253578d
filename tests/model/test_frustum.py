"""Elliptical frusta: the analytic mass properties against textbook closed forms and an
independent numeric integration, and the trimesh meshes against the analytic values (0.1 %)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import SPEC_DENSITY

from finger_rl.model import finger as fg
from finger_rl.model import frustum

RHO = SPEC_DENSITY

# (length, a0, b0, a1, b1) in m: the paper preset's phalanges plus deliberately odd shapes
SHAPES = [
    (45.3e-3, 6e-3, 5.5e-3, 9e-3, 8e-3),  # widening
    (25.6e-3, 9e-3, 8e-3, 5e-3, 4.5e-3),  # narrowing
    (24.5e-3, 4e-3, 8e-3, 5e-3, 10e-3),  # flat, aspect 2
    (30e-3, 12e-3, 6e-3, 3e-3, 1.5e-3),  # strong taper, aspect 0.5
    (10e-3, 5e-3, 5e-3, 5e-3, 5e-3),  # short cylinder
    (90e-3, 2e-3, 3e-3, 20e-3, 15e-3),  # long, strongly widening
] + [p.dimensions for p in fg.PAPER_FINGER.phalanges]


def numeric_mass_properties(length, a0, b0, a1, b1, rho, n=12):
    """Integrate over the solid directly, in elliptic-polar coordinates
    (x, y, z) = (x, a(x) r cos t, b(x) r sin t), dV = a(x) b(x) r dr dt dx. Gauss-Legendre in
    x and r, uniform nodes in t (exact for the trigonometric polynomials involved). Uses no
    slice formulas, so it is independent of frustum.analytic_mass_properties."""
    gx, wx = np.polynomial.legendre.leggauss(n)
    x = 0.5 * length * (gx + 1)
    wx = 0.5 * length * wx
    gr, wr = np.polynomial.legendre.leggauss(n)
    r = 0.5 * (gr + 1)
    wr = 0.5 * wr
    nt = 16
    t = 2 * np.pi * np.arange(nt) / nt
    wt = np.full(nt, 2 * np.pi / nt)
    X, R, T = np.meshgrid(x, r, t, indexing="ij")
    W = wx[:, None, None] * wr[None, :, None] * wt[None, None, :]
    a = a0 + (a1 - a0) * X / length
    b = b0 + (b1 - b0) * X / length
    Y, Z = a * R * np.cos(T), b * R * np.sin(T)
    dm = rho * W * a * b * R
    mass = dm.sum()
    com = np.array([(dm * X).sum(), (dm * Y).sum(), (dm * Z).sum()]) / mass
    P = np.stack([X - com[0], Y - com[1], Z - com[2]])
    second = np.einsum("iabc,jabc,abc->ij", P, P, dm)
    inertia = np.trace(second) * np.eye(3) - second
    return mass, com, inertia


@pytest.mark.parametrize("shape", SHAPES)
def test_analytic_matches_numeric_integration(shape):
    props = frustum.analytic_mass_properties(*shape, RHO)
    mass, com, inertia = numeric_mass_properties(*shape, RHO)
    assert props.mass == pytest.approx(mass, rel=1e-12)
    np.testing.assert_allclose(props.com, com, rtol=0, atol=1e-12 * shape[0])
    np.testing.assert_allclose(props.inertia, inertia, rtol=0, atol=1e-10 * np.abs(inertia).max())


def test_analytic_elliptic_cylinder_closed_form():
    length, a, b = 40e-3, 7e-3, 4e-3
    props = frustum.analytic_mass_properties(length, a, b, a, b, RHO)
    m = RHO * math.pi * a * b * length
    assert props.mass == pytest.approx(m, rel=1e-12)
    np.testing.assert_allclose(props.com, [length / 2, 0, 0], atol=1e-15)
    expected = np.diag(
        [m * (a**2 + b**2) / 4, m * (length**2 / 12 + b**2 / 4), m * (length**2 / 12 + a**2 / 4)]
    )
    np.testing.assert_allclose(props.inertia, expected, rtol=1e-12, atol=1e-20)


@pytest.mark.parametrize("apex_at_distal", [True, False])
def test_analytic_elliptic_cone_closed_form(apex_at_distal):
    """Solid cone of height L with elliptical base (a, b): m = rho pi a b L / 3, COM L/4 from
    the base, I_axis = 3 m (a^2 + b^2) / 20, I_transverse = m (3 a^2 / 20 + 3 L^2 / 80)."""
    length, a, b = 30e-3, 8e-3, 5e-3
    dims = (length, a, b, 0.0, 0.0) if apex_at_distal else (length, 0.0, 0.0, a, b)
    props = frustum.analytic_mass_properties(*dims, RHO)
    m = RHO * math.pi * a * b * length / 3
    assert props.mass == pytest.approx(m, rel=1e-12)
    xc = length / 4 if apex_at_distal else 3 * length / 4
    assert props.com[0] == pytest.approx(xc, rel=1e-12)
    expected = np.diag(
        [
            3 * m * (a**2 + b**2) / 20,
            m * (3 * b**2 / 20 + 3 * length**2 / 80),
            m * (3 * a**2 / 20 + 3 * length**2 / 80),
        ]
    )
    np.testing.assert_allclose(props.inertia, expected, rtol=1e-12, atol=1e-20)


def test_analytic_circular_frustum_mass_and_com():
    """Textbook: V = pi L (R0^2 + R0 R1 + R1^2) / 3,
    x_c = L (R0^2 + 2 R0 R1 + 3 R1^2) / (4 (R0^2 + R0 R1 + R1^2))."""
    length, r0, r1 = 25e-3, 9e-3, 4e-3
    props = frustum.analytic_mass_properties(length, r0, r0, r1, r1, RHO)
    s = r0**2 + r0 * r1 + r1**2
    assert props.mass == pytest.approx(RHO * math.pi * length * s / 3, rel=1e-12)
    assert props.com[0] == pytest.approx(length * (r0**2 + 2 * r0 * r1 + 3 * r1**2) / (4 * s), rel=1e-12)
    # axial moment: (3/10) m (R1^5 - R0^5) / (R1^3 - R0^3)
    assert props.inertia[0, 0] == pytest.approx(
        0.3 * props.mass * (r1**5 - r0**5) / (r1**3 - r0**3), rel=1e-12
    )


@pytest.mark.parametrize("shape", SHAPES)
def test_mesh_mass_properties_within_0p1_percent(shape):
    mesh = frustum.frustum_mesh(*shape)
    got = frustum.mesh_mass_properties(mesh, RHO)
    ref = frustum.analytic_mass_properties(*shape, RHO)
    assert got.mass == pytest.approx(ref.mass, rel=1e-3)
    np.testing.assert_allclose(got.com[0], ref.com[0], rtol=1e-3)
    np.testing.assert_allclose(got.com[1:], 0.0, atol=1e-3 * ref.com[0])
    scale = np.abs(ref.inertia).max()
    np.testing.assert_allclose(np.diag(got.inertia), np.diag(ref.inertia), rtol=1e-3)
    off = got.inertia - np.diag(np.diag(got.inertia))
    assert np.abs(off).max() <= 1e-3 * scale


@pytest.mark.parametrize("shape", SHAPES)
def test_mesh_is_closed_outward_solid(shape):
    mesh = frustum.frustum_mesh(*shape)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.is_volume
    assert mesh.euler_number == 2  # topologically a sphere
    assert mesh.volume > 0
    # it spans the phalanx from the proximal to the distal joint
    np.testing.assert_allclose(mesh.bounds[:, 0], [0.0, shape[0]], atol=1e-15)


@pytest.mark.parametrize("segments", [24, 96])
def test_mesh_cross_sections_have_the_ellipse_area(segments):
    """The polygon is enlarged so that each cross-section's area equals the ellipse's,
    pi a(x) b(x) (a plain inscribed 24-gon would lose 1.1 %). Checked on slices of the mesh."""
    length, a0, b0, a1, b1 = SHAPES[0]
    mesh = frustum.frustum_mesh(length, a0, b0, a1, b1, segments=segments)
    for frac in (0.1, 0.5, 0.9):
        x = frac * length
        section = mesh.section(plane_origin=[x, 0, 0], plane_normal=[1, 0, 0])
        planar, _ = section.to_2D()
        a, b = a0 + (a1 - a0) * frac, b0 + (b1 - b0) * frac
        assert planar.area == pytest.approx(math.pi * a * b, rel=1e-9)
    coarse = frustum.mesh_mass_properties(mesh, RHO)
    ref = frustum.analytic_mass_properties(length, a0, b0, a1, b1, RHO)
    assert coarse.mass == pytest.approx(ref.mass, rel=1e-9)


def test_is_physical_rejects_invalid_tensors():
    ok = frustum.MassProperties(1.0, np.zeros(3), np.diag([1.0, 1.0, 1.5]))
    assert ok.is_physical()
    assert not frustum.MassProperties(1.0, np.zeros(3), np.diag([1.0, 1.0, 2.5])).is_physical()  # triangle
    assert not frustum.MassProperties(1.0, np.zeros(3), np.diag([1.0, -1.0, 1.0])).is_physical()  # not PD
    assert not frustum.MassProperties(0.0, np.zeros(3), np.diag([1.0, 1.0, 1.0])).is_physical()  # no mass
    asym = np.diag([1.0, 1.0, 1.0])
    asym[0, 1] = 0.3
    assert not frustum.MassProperties(1.0, np.zeros(3), asym).is_physical()
    assert not frustum.MassProperties(1.0, np.zeros(3), np.diag([1.0, np.nan, 1.0])).is_physical()
