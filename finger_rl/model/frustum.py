"""Elliptical cone frusta: the analytic mass properties, the trimesh mesh, and the Table 1 fit.

A phalanx is a uniform-density frustum along its own x axis, from x = 0 (proximal joint) to
x = length (distal joint). Its cross-section at x is an ellipse with semi-axis a(x) in the
finger's plane (along y) and b(x) out of the plane (along z), each varying linearly from the
proximal to the distal value. All quantities are SI.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as P

from finger_rl.errors import FingerRLError

# Segments around the ellipse. With the area correction below, 96 segments put mass, COM and
# inertia within 1e-4 relative of the analytic frustum (tests/model/test_frustum.py checks 1e-3).
MESH_SEGMENTS = 96


@dataclass(frozen=True)
class MassProperties:
    """Mass (kg), centre of mass (m, link frame) and inertia tensor about the COM (kg m^2)."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray

    def is_physical(self, rtol: float = 1e-9) -> bool:
        """Positive mass, symmetric positive-definite inertia that obeys the triangle inequality."""
        if not (self.mass > 0 and np.all(np.isfinite(self.inertia))):
            return False
        if not np.allclose(self.inertia, self.inertia.T, rtol=0, atol=rtol * np.abs(self.inertia).max()):
            return False
        principal = np.linalg.eigvalsh(self.inertia)
        if principal.min() <= 0:
            return False
        a, b, c = np.sort(principal)
        return a + b >= c * (1 - rtol)


def _semi_axis_polys(length, a0, b0, a1, b1):
    """a(x), b(x) as polynomial coefficient arrays (lowest order first)."""
    a = np.array([a0, (a1 - a0) / length])
    b = np.array([b0, (b1 - b0) / length])
    return a, b


def _integrate(poly, length):
    antiderivative = P.polyint(poly)
    return P.polyval(length, antiderivative) - P.polyval(0.0, antiderivative)


def analytic_mass_properties(length, a0, b0, a1, b1, density) -> MassProperties:
    """Exact mass properties of the elliptical frustum, by integrating its slices.

    A slice at x of thickness dx is an elliptical disc of area pi a b, with in-plane second
    moments  int y^2 dA = pi a^3 b / 4  and  int z^2 dA = pi a b^3 / 4.
    """
    a, b = _semi_axis_polys(length, a0, b0, a1, b1)
    x = np.array([0.0, 1.0])
    area = np.pi * P.polymul(a, b)
    y2 = np.pi / 4 * P.polymul(P.polymul(P.polymul(a, a), a), b)
    z2 = np.pi / 4 * P.polymul(P.polymul(P.polymul(b, b), b), a)

    mass = density * _integrate(area, length)
    xc = density * _integrate(P.polymul(x, area), length) / mass
    dx = np.array([-xc, 1.0])
    dx2_area = P.polymul(P.polymul(dx, dx), area)
    ixx = density * _integrate(P.polyadd(y2, z2), length)
    iyy = density * _integrate(P.polyadd(dx2_area, z2), length)
    izz = density * _integrate(P.polyadd(dx2_area, y2), length)
    return MassProperties(mass=float(mass), com=np.array([xc, 0.0, 0.0]), inertia=np.diag([ixx, iyy, izz]))


@functools.lru_cache(maxsize=8)
def _closed_faces(n: int) -> np.ndarray:
    """The faces of an n-segment frustum (they depend on n alone), checked watertight once.

    Per segment i (j = i + 1 mod n), in this order: the side quad's two triangles (i, j, n+j)
    and (i, n+j, n+i), the proximal cap's (2n, j, i) facing -x and the distal cap's
    (2n+1, n+i, n+j) facing +x; outward normals throughout. Read-only: frustum_mesh copies it.
    """
    # a heavy dependency, imported only where it is used
    import trimesh

    i = np.arange(n)
    j = (i + 1) % n
    c0, c1 = np.full(n, 2 * n), np.full(n, 2 * n + 1)
    faces = np.stack(
        [
            np.column_stack([i, j, n + j]),
            np.column_stack([i, n + j, n + i]),
            np.column_stack([c0, j, i]),
            np.column_stack([c1, n + i, n + j]),
        ],
        axis=1,
    ).reshape(4 * n, 3)
    # watertightness is a property of the faces' edges alone, so one check serves every size
    ring = np.zeros((2 * n + 2, 3))
    if not trimesh.Trimesh(vertices=ring, faces=faces, process=False).is_watertight:
        raise RuntimeError(f"the {n}-segment frustum faces do not close a solid")
    faces.setflags(write=False)
    return faces


def frustum_vertices(length, a0, b0, a1, b1, n: int) -> np.ndarray:
    """The (2n + 2, 3) vertices of an n-segment frustum: the proximal ring, the distal ring (on
    ellipses enlarged as frustum_mesh says), then the proximal and the distal cap's centres."""
    angles = 2 * np.pi * np.arange(n) / n
    grow = np.sqrt(2 * np.pi / (n * np.sin(2 * np.pi / n)))
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1) * grow
    proximal = np.column_stack([np.zeros(n), a0 * ring[:, 0], b0 * ring[:, 1]])
    distal = np.column_stack([np.full(n, length), a1 * ring[:, 0], b1 * ring[:, 1]])
    return np.vstack([proximal, distal, [[0.0, 0.0, 0.0], [length, 0.0, 0.0]]])


def frustum_mesh(length, a0, b0, a1, b1, segments: int = MESH_SEGMENTS):
    """A watertight trimesh of the frustum, in the link frame.

    The polygon's vertices sit on an ellipse enlarged by sqrt(2 pi / (n sin(2 pi / n))), which
    makes each polygonal cross-section's area equal the ellipse's. That removes the polygon's
    leading O(1/n^2) error in mass and inertia.

    The volume check computes the mesh's mass properties at unit density and trimesh keeps them
    on the mesh; mesh_mass_properties reuses them instead of computing them again.
    """
    # a heavy dependency, imported only where it is used
    import trimesh

    n = int(segments)
    if n < 3:
        raise FingerRLError(f"a frustum mesh needs at least 3 segments, got {segments!r}")
    vertices = frustum_vertices(length, a0, b0, a1, b1, n)
    mesh = trimesh.Trimesh(vertices=vertices, faces=_closed_faces(n).copy(), process=False)
    if mesh.volume <= 0:
        raise RuntimeError("frustum mesh is not a closed, outward-facing solid")
    return mesh


def mesh_mass_properties(mesh, density) -> MassProperties:
    """Mass properties that trimesh computes for a closed mesh at the given density.

    trimesh integrates the mesh independently of the density and then multiplies: mass =
    density x volume, inertia = (unit-density inertia) x density. So a unit-density result that
    trimesh keeps on the mesh (frustum_mesh's volume check computed one) gives, through the same
    two products, exactly the bits of a copy of the mesh set to this density, without integrating
    again; tests/model/test_frustum_mesh.py compares the two bit for bit. A mesh whose kept result is
    at another density is copied and integrated at this one.
    """
    density = float(density)
    kept = mesh.mass_properties
    if kept.density == 1.0:
        mass, inertia = density * kept.volume, kept.inertia * density
    else:
        mesh = mesh.copy()
        mesh.density = density
        kept = mesh.mass_properties
        mass, inertia = kept.mass, kept.inertia
    return MassProperties(
        mass=float(mass), com=np.array(kept.center_mass, dtype=float), inertia=np.array(inertia, dtype=float)
    )


def fit_to_targets(length, mass, lc, izz, density, semi_axis_bounds, aspect_bounds):
    """Semi-axes (a0, b0, a1, b1) whose frustum best matches mass, l_c and I_zz.

    The search is over the in-plane semi-axes a0, a1 within `semi_axis_bounds` (m) and the
    aspect ratios b/a at each end within `aspect_bounds`, which is what keeps the shapes
    anatomically plausible. Residuals are relative, with mass and l_c weighted 10x over I_zz:
    where all three cannot be met (the distal phalanx) the fit keeps mass and COM and leaves
    the residual in I_zz, where it is reported. Returns (semi_axes, analytic MassProperties).
    """
    # a heavy dependency, imported only where it is used
    from scipy.optimize import least_squares

    (a_lo, a_hi), (k_lo, k_hi) = semi_axis_bounds, aspect_bounds
    lo = np.array([a_lo, k_lo, a_lo, k_lo])
    hi = np.array([a_hi, k_hi, a_hi, k_hi])

    def semi_axes(p):
        a0, k0, a1, k1 = p
        return np.array([a0, k0 * a0, a1, k1 * a1])

    def residual(p):
        props = analytic_mass_properties(length, *semi_axes(p), density)
        return np.array(
            [
                10 * (props.mass / mass - 1),
                10 * (props.com[0] / lc - 1),
                props.inertia[2, 2] / izz - 1,
                # where the targets leave freedom, prefer round sections
                1e-3 * (p[1] - 1),
                1e-3 * (p[3] - 1),
            ]
        )

    result = least_squares(residual, (lo + hi) / 2, bounds=(lo, hi), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    best = semi_axes(result.x)
    return best, analytic_mass_properties(length, *best, density)
