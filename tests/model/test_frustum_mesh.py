"""The frustum mesh's construction against a plain per-segment loop, and its mass properties:
integrated once per mesh, bit for bit what trimesh gives for a copy set to the density."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.model import frustum

SCALES = [float(s) for s in np.linspace(0.9, 1.25, 200)] + [0.5, 2.0]


def loop_faces(n):
    """The faces one segment at a time, as the construction reads."""
    c0, c1 = 2 * n, 2 * n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces.append([i, j, n + j])
        faces.append([i, n + j, n + i])
        faces.append([c0, j, i])
        faces.append([c1, n + i, n + j])
    return np.array(faces)


def trimesh_own(mesh, density):
    """What trimesh computes on a copy of the mesh set to the density."""
    copy = mesh.copy()
    copy.density = density
    return copy.mass, copy.center_mass, copy.moment_inertia


def assert_bitwise(got, mass, com, inertia):
    assert np.array_equal(np.float64(got.mass), np.float64(mass))
    assert got.com.dtype == np.float64 and np.array_equal(got.com, com)
    assert got.inertia.dtype == np.float64 and np.array_equal(got.inertia, inertia)


@pytest.mark.parametrize("segments", [3, 4, 7, 24, 96])
def test_faces_equal_the_plain_loop(segments):
    mesh = frustum.frustum_mesh(30e-3, 6e-3, 5e-3, 9e-3, 8e-3, segments=segments)
    expected = loop_faces(segments)
    assert mesh.faces.dtype == expected.dtype and np.array_equal(mesh.faces, expected)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0


def test_meshes_do_not_share_their_faces():
    first = frustum.frustum_mesh(30e-3, 6e-3, 5e-3, 9e-3, 8e-3)
    first.faces[0] = [1, 2, 3]
    second = frustum.frustum_mesh(30e-3, 6e-3, 5e-3, 9e-3, 8e-3)
    assert np.array_equal(second.faces, loop_faces(frustum.MESH_SEGMENTS))


def test_mass_properties_bitwise_equal_trimesh_own_at_every_scale():
    for s in SCALES:
        finger = fg.PAPER_FINGER.at_scale(s)
        for phalanx in finger.scaled_phalanges:
            mesh = phalanx.mesh()
            for density in (finger.density, 1.0, 1234.5):
                assert_bitwise(frustum.mesh_mass_properties(mesh, density), *trimesh_own(mesh, density))


def test_a_mesh_with_its_own_density_or_centre_of_mass_still_matches_trimesh():
    mesh = frustum.frustum_mesh(30e-3, 6e-3, 5e-3, 9e-3, 8e-3)
    mesh.density = 2.5
    assert_bitwise(frustum.mesh_mass_properties(mesh, 1100.0), *trimesh_own(mesh, 1100.0))
    mesh = frustum.frustum_mesh(30e-3, 6e-3, 5e-3, 9e-3, 8e-3)
    mesh.center_mass = [0.01, 0.0, 0.001]
    assert_bitwise(frustum.mesh_mass_properties(mesh, 1100.0), *trimesh_own(mesh, 1100.0))


def counted_calls(monkeypatch, module, name) -> list:
    """Patch module.name to count its calls (one entry per call in the returned list)."""
    calls, real = [], getattr(module, name)

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, counted)
    return calls


def test_a_finger_integrates_each_mesh_once(monkeypatch):
    integrate = trimesh.triangles.mass_properties
    calls = counted_calls(monkeypatch, trimesh.triangles, "mass_properties")
    props = fg.PAPER_FINGER.at_scale(1.07).mass_properties("mesh")
    assert len(calls) == 3
    monkeypatch.setattr(trimesh.triangles, "mass_properties", integrate)
    for got, phalanx in zip(props, fg.PAPER_FINGER.at_scale(1.07).scaled_phalanges, strict=True):
        assert_bitwise(got, *trimesh_own(phalanx.mesh(), fg.DENSITY))


def test_the_watertight_check_runs_once_per_segment_count(monkeypatch):
    calls = counted_calls(monkeypatch, trimesh.graph, "is_watertight")
    for s in (0.9, 1.0, 1.1, 1.2):
        frustum.frustum_mesh(*(s * x for x in (30e-3, 6e-3, 5e-3, 9e-3, 8e-3)), segments=53)
    assert len(calls) <= 1  # none if an earlier test in this process already meshed 53 segments
    calls.clear()
    for s in (0.95, 1.05, 1.15):
        frustum.frustum_mesh(*(s * x for x in (30e-3, 6e-3, 5e-3, 9e-3, 8e-3)), segments=53)
    assert calls == []


def test_too_few_segments_is_a_finger_rl_error():
    with pytest.raises(FingerRLError, match="at least 3 segments"):
        frustum.frustum_mesh(30e-3, 6e-3, 5e-3, 9e-3, 8e-3, segments=2)


def test_an_inside_out_frustum_is_refused():
    with pytest.raises(RuntimeError, match="outward-facing"):
        frustum.frustum_mesh(-30e-3, 6e-3, 5e-3, 9e-3, 8e-3)
