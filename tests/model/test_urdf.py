"""The URDF generator: round trips through yourdfpy and Pinocchio, the committed assets, and the
`finger-rl urdf` command line (including bad input: exit 2, one line, nothing written)."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh
import yourdfpy
from conftest import (
    REPO,
    SPEC_DENSITY,
    SPEC_I,
    SPEC_L,
    SPEC_LC,
    SPEC_LOWER,
    SPEC_M,
    SPEC_UPPER,
    run_cli,
    run_cli_process,
    spec_fingertip,
)

from finger_rl.errors import InertiaSourceError, OutputError
from finger_rl.model import finger as fg
from finger_rl.model import frustum, urdf

PHALANGES = ("proximal", "medial", "distal")

# yourdfpy 0.0.60 calls trimesh's deprecated Scene.dump(concatenate=True) for collision scenes
pytestmark = pytest.mark.filterwarnings("ignore:.*Scene.dump.*:DeprecationWarning")


def check_yourdfpy(path: Path, finger: fg.Finger, source: str):
    """Load with meshes; joints, limits and inertials as the finger says; FK as SPEC §2."""
    robot = yourdfpy.URDF.load(
        str(path), load_meshes=True, build_collision_scene_graph=True, load_collision_meshes=True
    )
    assert robot.validate()
    assert robot.actuated_joint_names == list(urdf.JOINT_NAMES)
    # meshes load, visual and collision, closed and non-empty
    assert len(robot.scene.geometry) == 3
    assert len(robot.collision_scene.geometry) == 3
    for geom in robot.scene.geometry.values():
        assert isinstance(geom, trimesh.Trimesh)
        assert geom.is_watertight and geom.volume > 0
    for i, name in enumerate(urdf.JOINT_NAMES):
        joint = robot.joint_map[name]
        assert joint.type == "revolute"
        np.testing.assert_array_equal(joint.axis, [0, 0, 1])
        assert joint.limit.lower == pytest.approx(SPEC_LOWER[i], abs=1e-15)
        assert joint.limit.upper == pytest.approx(SPEC_UPPER[i], abs=1e-15)
        assert joint.limit.effort == pytest.approx(0.1, abs=0)
        expected_origin = 0.0 if i == 0 else SPEC_L[i - 1] * finger.scale
        np.testing.assert_allclose(joint.origin[:3, 3], [expected_origin, 0, 0], rtol=1e-15, atol=0)
    props = finger.mass_properties(source)
    for name, p in zip(PHALANGES, props, strict=True):
        inertial = robot.link_map[name].inertial
        assert inertial.mass == pytest.approx(p.mass, rel=1e-15)
        np.testing.assert_allclose(inertial.origin[:3, 3], p.com, rtol=1e-15, atol=0)
        np.testing.assert_allclose(inertial.inertia, p.inertia, rtol=1e-15, atol=0)
    # forward kinematics of the fingertip frame
    rng = np.random.default_rng(0)
    for q in rng.uniform(SPEC_LOWER, SPEC_UPPER, (10, 3)):
        robot.update_cfg(q)
        tip = robot.get_transform(urdf.FINGERTIP_FRAME, urdf.BASE_LINK)[:3, 3]
        np.testing.assert_allclose(tip[:2], spec_fingertip(q, SPEC_L * finger.scale), rtol=0, atol=1e-12)
        assert tip[2] == 0
    return robot


def check_pinocchio(path: Path, finger: fg.Finger, source: str):
    model = pin.buildModelFromUrdf(str(path))
    assert model.nq == 3 and model.nv == 3
    np.testing.assert_allclose(model.lowerPositionLimit, SPEC_LOWER, atol=1e-15)
    np.testing.assert_allclose(model.upperPositionLimit, SPEC_UPPER, atol=1e-15)
    np.testing.assert_allclose(model.effortLimit, [0.1] * 3, atol=0)
    assert model.existFrame(urdf.FINGERTIP_FRAME)
    for i, p in enumerate(finger.mass_properties(source), start=1):
        inertia = model.inertias[i]
        assert inertia.mass == pytest.approx(p.mass, rel=1e-14)
        np.testing.assert_allclose(inertia.lever, p.com, rtol=1e-14, atol=0)
        np.testing.assert_allclose(inertia.inertia, p.inertia, rtol=1e-14, atol=1e-24)  # about the COM
    return model


@pytest.mark.parametrize("source, s", [("paper", 1.0), ("paper", 1.25), ("mesh", 0.9), ("mesh", 2.0)])
def test_round_trip(tmp_path, source, s):
    finger = fg.paper_finger(s)
    path = urdf.write_urdf(finger, tmp_path / "out", source)
    assert path == tmp_path / "out" / "finger.urdf"
    assert sorted(os.listdir(tmp_path / "out")) == ["finger.urdf", "meshes"]  # no staging left behind
    assert sorted(os.listdir(tmp_path / "out" / "meshes")) == ["distal.stl", "medial.stl", "proximal.stl"]
    check_yourdfpy(path, finger, source)
    check_pinocchio(path, finger, source)
    # the mesh files on disk (float32 STL) have the analytic frusta's mass properties
    for phalanx in finger.scaled_phalanges:
        mesh = trimesh.load(tmp_path / "out" / "meshes" / f"{phalanx.name}.stl")
        got = frustum.mesh_mass_properties(mesh, SPEC_DENSITY)
        ref = frustum.analytic_mass_properties(*phalanx.dimensions, SPEC_DENSITY)
        assert got.mass == pytest.approx(ref.mass, rel=1e-3)
        assert got.com[0] == pytest.approx(ref.com[0], rel=1e-3)
        np.testing.assert_allclose(np.diag(got.inertia), np.diag(ref.inertia), rtol=1e-3)


def test_paper_source_urdf_carries_table1(tmp_path):
    path = urdf.write_urdf(fg.paper_finger(1.1), tmp_path, "paper")
    model = pin.buildModelFromUrdf(str(path))
    for i in range(3):
        assert model.inertias[i + 1].mass == pytest.approx(SPEC_M[i] * 1.1**3, rel=1e-14)
        assert model.inertias[i + 1].lever[0] == pytest.approx(SPEC_LC[i] * 1.1, rel=1e-14)
        assert model.inertias[i + 1].inertia[2, 2] == pytest.approx(SPEC_I[i] * 1.1**5, rel=1e-14)


def test_urdf_structure():
    root = ET.fromstring(urdf.urdf_string(fg.PAPER_FINGER))
    assert root.tag == "robot"
    links = [el.get("name") for el in root.findall("link")]
    assert links == ["base", "proximal", "medial", "distal", "fingertip"]
    joints = root.findall("joint")
    assert [j.get("type") for j in joints] == ["revolute"] * 3 + ["fixed"]
    tip = joints[-1]
    assert [float(x) for x in tip.find("origin").get("xyz").split()] == pytest.approx(
        [SPEC_L[2], 0, 0], abs=0
    )
    # visual meshes only when asked for
    assert root.find("link[@name='proximal']/visual/geometry/mesh").get("filename") == "meshes/proximal.stl"
    bare = ET.fromstring(urdf.urdf_string(fg.PAPER_FINGER, mesh_prefix=None))
    assert bare.find("link/visual") is None


def test_write_urdf_rejects_before_touching_disk(tmp_path):
    custom = fg.Finger(phalanges=fg.PAPER_FINGER.phalanges)
    with pytest.raises(InertiaSourceError):
        urdf.write_urdf(custom, tmp_path / "x", "paper")
    with pytest.raises(InertiaSourceError):
        urdf.write_urdf(fg.PAPER_FINGER, tmp_path / "y", "nonsense")
    assert list(tmp_path.iterdir()) == []
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    with pytest.raises(OutputError):
        urdf.write_urdf(fg.PAPER_FINGER, blocker / "sub")
    assert blocker.read_text() == "keep me"


# -- the committed assets ------------------------------------------------------------------------------
def test_committed_urdf_equals_fresh_generation():
    committed = (REPO / "urdf" / "finger.urdf").read_text()
    # `make assets`: finger-rl urdf --scale 1.0 --out urdf --mesh-dir meshes
    assert committed == urdf.urdf_string(fg.paper_finger(1.0), "paper", mesh_prefix="../meshes")
    for phalanx in fg.PAPER_FINGER.scaled_phalanges:
        data = (REPO / "meshes" / f"{phalanx.name}.stl").read_bytes()
        assert data == phalanx.mesh().export(file_type="stl")


def test_committed_urdf_loads():
    path = REPO / "urdf" / "finger.urdf"
    check_yourdfpy(path, fg.PAPER_FINGER, "paper")
    check_pinocchio(path, fg.PAPER_FINGER, "paper")


# -- the command line ------------------------------------------------------------------------------------
def _table_rows(stdout):
    rows = {}
    for line in stdout.splitlines():
        parts = line.split()
        if parts and parts[0] in PHALANGES and len(parts) >= 5:
            try:
                rows[parts[0]] = [float(x) for x in parts[1:5]] + [p for p in parts[5:]]
            except ValueError:
                continue
    return rows


@pytest.mark.parametrize("s", [1.0, 1.25, 0.5])
def test_cli_urdf_writes_and_prints_table(tmp_path, s):
    out = tmp_path / "out"
    result = run_cli("urdf", "--scale", s, "--out", out)
    assert result.returncode == 0, result.stderr
    assert (out / "finger.urdf").is_file()
    assert sorted(os.listdir(out / "meshes")) == ["distal.stl", "medial.stl", "proximal.stl"]
    rows = _table_rows(result.stdout)
    assert set(rows) == set(PHALANGES), result.stdout
    for i, name in enumerate(PHALANGES):
        l_mm, lc_mm, m_g, izz = rows[name][:4]
        assert l_mm == pytest.approx(SPEC_L[i] * 1e3 * s, abs=5e-4)
        assert lc_mm == pytest.approx(SPEC_LC[i] * 1e3 * s, abs=5e-4)
        assert m_g == pytest.approx(SPEC_M[i] * 1e3 * s**3, abs=5e-5)
        assert izz == pytest.approx(SPEC_I[i] * s**5, rel=1e-4)
        assert rows[name][4:] == ["+0.00%"] * 4  # paper inertia: Table 1 x scale exactly
    marker = "inside the paper's range" if 0.9 <= s <= 1.25 else "outside the paper's range"
    assert marker in result.stdout
    assert "distal" in result.stdout.split("mesh residual")[1]  # the mesh residual is printed
    check_pinocchio(out / "finger.urdf", fg.paper_finger(s), "paper")


BAD_TOML = {
    "malformed": "[[phalanx]\nlength_mm = = 3\n",
    "unknown_keys": 'name = "x"\nwidth = 3\n',
}

GOOD_TOML = "\n".join(
    "[[phalanx]]\nlength_mm = {}\nproximal_semi_axes_mm = [{}, {}]\ndistal_semi_axes_mm = [{}, {}]\n".format(
        *row
    )
    for row in ((44.0, 6.0, 5.5, 9.0, 8.0), (26.0, 5.0, 4.5, 7.0, 6.0), (22.0, 4.0, 4.0, 5.0, 4.5))
)


def assert_clean_failure(result, out: Path, what: str):
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one stderr line, got:\n{result.stderr}"
    assert "Traceback" not in result.stderr
    assert what.lower() in lines[0].lower(), lines[0]
    assert not out.exists(), f"{out} was created"


@pytest.mark.parametrize("scale", ["0", "-1", "nan", "2.5", "inf", "abc"])
def test_cli_bad_scale(tmp_path, scale):
    """Exit 2, one line, no traceback, no output (in-process, as the other CLI tests; the real
    process is test_cli_bad_scale_as_a_real_process's)."""
    out = tmp_path / "out"
    assert_clean_failure(run_cli("urdf", "--scale", scale, "--out", out), out, "scale")


def test_cli_bad_scale_as_a_real_process(tmp_path):
    """As a real process too: exit 2, one line, no traceback (one bad value: the others give the
    same exit in-process, test_cli_bad_scale)."""
    out = tmp_path / "out"
    assert_clean_failure(run_cli_process("urdf", "--scale", "nan", "--out", out), out, "scale")


def test_cli_unknown_inertia(tmp_path):
    out = tmp_path / "out"
    assert_clean_failure(run_cli("urdf", "--inertia", "table", "--out", out), out, "inertia")


@pytest.mark.parametrize("kind", ["malformed", "unknown_keys", "missing"])
def test_cli_bad_anthropometry(tmp_path, kind):
    out = tmp_path / "out"
    path = tmp_path / "finger.toml"
    if kind != "missing":
        path.write_text(BAD_TOML[kind])
    assert_clean_failure(
        run_cli("urdf", "--anthropometry", path, "--out", out),
        out,
        "anthropometry" if kind != "unknown_keys" else "unknown keys",
    )


def test_cli_unwritable_out(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("keep")
    result = run_cli("urdf", "--out", blocker / "sub")
    assert_clean_failure(result, blocker / "sub", "cannot write")
    assert blocker.read_text() == "keep"
    assert sorted(os.listdir(tmp_path)) == ["a_file"]
    out = Path("/proc/finger-rl-test-xyz")
    assert_clean_failure(run_cli("urdf", "--out", out), out, "cannot write")


def test_cli_custom_anthropometry(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(GOOD_TOML)
    out = tmp_path / "out"
    result = run_cli("urdf", "--anthropometry", path, "--inertia", "mesh", "--scale", "1.1", "--out", out)
    assert result.returncode == 0, result.stderr
    finger = fg.load_anthropometry(path).at_scale(1.1)
    check_pinocchio(out / "finger.urdf", finger, "mesh")
    rows = _table_rows(result.stdout)
    assert rows["proximal"][0] == pytest.approx(44.0 * 1.1, abs=5e-4)
    # the default for a custom finger is mesh as well
    out2 = tmp_path / "out2"
    assert run_cli("urdf", "--anthropometry", path, "--out", out2).returncode == 0
    assert (out2 / "finger.urdf").read_text() == urdf.urdf_string(fg.load_anthropometry(path), "mesh")
    # Table 1 inertias do not exist for it
    out3 = tmp_path / "out3"
    assert_clean_failure(
        run_cli("urdf", "--anthropometry", path, "--inertia", "paper", "--out", out3), out3, "paper"
    )


def test_cli_mesh_dir(tmp_path):
    out, meshes = tmp_path / "u", tmp_path / "m"
    result = run_cli("urdf", "--out", out, "--mesh-dir", meshes)
    assert result.returncode == 0, result.stderr
    assert "../m/proximal.stl" in (out / "finger.urdf").read_text()
    check_yourdfpy(out / "finger.urdf", fg.PAPER_FINGER, "paper")
