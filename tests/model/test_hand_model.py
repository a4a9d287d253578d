"""The hand's URDF and dynamics: `finger-rl urdf --hand` in urdfdom's check_urdf, yourdfpy,
Pinocchio and MuJoCo; the index chain's Table 1; each long finger's chain against the single
finger's model; the scaling law against URDFs written at other scales; the fingertips.

Expected values come from SPEC (conftest) or from independent models (finger_rl.sim.dynamics built
from one digit's own Finger, Pinocchio on a URDF written at the scale), not from the code under
test.
"""

from __future__ import annotations

import shutil
import subprocess
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from conftest import SPEC_I, SPEC_L, SPEC_LC, SPEC_M, rel_err, run_cli

from finger_rl.model import finger as fg
from finger_rl.model import hand as an
from finger_rl.model import hand_urdf
from finger_rl.sim import dynamics as dy
from finger_rl.sim.hand_dynamics import HandDynamics

CHECK_URDF = shutil.which("check_urdf")
DIGITS = ("thumb", "index", "middle", "ring", "little")


@pytest.fixture(scope="module")
def hand_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("hand")
    result = run_cli("urdf", "--hand", "--scale", "1.0", "--out", out)
    assert result.returncode == 0, result.stderr
    assert "index chain vs Table 1" in result.stdout
    return out


def test_cli_writes_hand_urdf_and_meshes(hand_dir):
    root = ET.parse(hand_dir / "hand.urdf").getroot()
    joints = [j for j in root.iter("joint")]
    names = [j.get("name") for j in joints]
    assert all(any(n.startswith(d + "_") for d in DIGITS) for n in names), names
    revolute = [j for j in joints if j.get("type") == "revolute"]
    assert len(revolute) == 16  # thumb 4 (CMC two axes, MCP, IP), four long fingers x 3
    assert {n for n in names if n.startswith("thumb_")} >= {
        "thumb_cmc_flexion",
        "thumb_cmc_abduction",
        "thumb_mcp",
        "thumb_ip",
    }
    for mesh in root.iter("mesh"):
        assert (hand_dir / mesh.get("filename")).is_file()


@pytest.mark.skipif(
    CHECK_URDF is None,
    reason="no check_urdf: `make test` installs Debian's liburdfdom-tools; apt could not run here",
)
def test_check_urdf_passes(hand_dir):
    result = subprocess.run(
        [CHECK_URDF, str(hand_dir / "hand.urdf")], capture_output=True, text=True, timeout=30
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Successfully Parsed XML" in result.stdout
    assert "root Link: palm has 5 child(ren)" in result.stdout


def test_loads_in_yourdfpy(hand_dir):
    import yourdfpy

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        robot = yourdfpy.URDF.load(str(hand_dir / "hand.urdf"), load_meshes=True)
    assert len(robot.actuated_joint_names) == 16
    assert len(robot.scene.geometry) == 16  # the palm and 15 segments


def test_loads_in_mujoco(hand_dir):
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo is the optional extra `hand` (pip install .[hand])")
    model = mujoco.MjModel.from_xml_path(str(hand_dir / "hand.urdf"))  # rejects inertias breaking A + B >= C
    assert model.nq == 16
    assert model.nmesh == 16


def test_index_chain_carries_table1(hand_dir):
    model = pin.buildModelFromUrdf(str(hand_dir / "hand.urdf"))
    for i, joint in enumerate(("index_mcp", "index_pip", "index_dip")):
        inertia = model.inertias[model.getJointId(joint)]
        assert inertia.mass == pytest.approx(SPEC_M[i], rel=1e-12)
        assert inertia.lever[0] == pytest.approx(SPEC_LC[i], rel=1e-12)
        assert inertia.inertia[2, 2] == pytest.approx(SPEC_I[i], rel=1e-9)
    pin_data = model.createData()
    q = pin.neutral(model)
    q[model.joints[model.getJointId("index_mcp")].idx_q] = np.pi / 2
    pin.framesForwardKinematics(model, pin_data, q)
    tip = pin_data.oMf[model.getFrameId("index_tip")].translation
    assert tip == pytest.approx([0.0, SPEC_L.sum(), 0.0], abs=1e-12)  # rest: (0, 95.4) mm, SPEC §2


def _random_state(rng):
    q = an.LOWER + rng.uniform(0.1, 0.9, an.NQ) * (an.UPPER - an.LOWER)
    return q, rng.normal(0, 2, an.NQ), rng.normal(0, 0.02, an.NQ)


@pytest.mark.parametrize("others", ["rest", "moving"])
@pytest.mark.parametrize("digit", ["index", "middle", "ring", "little"])
def test_chain_dynamics_equal_the_single_finger(rng, digit, others):
    """Each long finger's q'' in the whole tree equals the single-finger model built from its
    own parameters (for the index: the paper preset), whatever the other chains do."""
    hand = HandDynamics()
    single = dy.FingerDynamics(fg.PAPER_FINGER if digit == "index" else an.DIGIT_TEMPLATES[digit])
    s = an.DOF_SLICES[digit]
    for _ in range(5):
        q, v, tau = _random_state(rng)
        if others == "rest":
            keep = np.zeros(an.NQ, bool)
            keep[s] = True
            q, v, tau = np.where(keep, q, an.REST), np.where(keep, v, 0.0), np.where(keep, tau, 0.0)
        expected = single.aba(q[s], v[s], tau[s])
        qdd = hand.aba(q, v, tau)
        assert rel_err(qdd[s], expected) < 1e-9
        assert rel_err(hand.rnea(q, v, qdd)[s], single.rnea(q[s], v[s], expected)) < 1e-9


def test_scaling_law_against_urdf_written_at_the_scales(rng):
    """Per-digit scales in one unit model equal Pinocchio on the URDF written at those scales."""
    hand = an.Hand(1.2, {"index": 0.9, "thumb": 1.1, "little": 1.25})
    model = pin.buildModelFromXML(hand_urdf.urdf_string(hand, mesh_prefix=None))
    model.gravity.linear = np.array([0.0, -fg.GRAVITY, 0.0])
    data = model.createData()
    perm = [model.joints[model.getJointId(n)].idx_q for n in an.JOINT_NAMES]
    dyn = HandDynamics(hand)
    for _ in range(5):
        q, v, tau = _random_state(rng)
        qp, vp, tp = (np.empty(an.NQ) for _ in range(3))
        qp[perm], vp[perm], tp[perm] = q, v, tau
        expected = pin.aba(model, data, qp, vp, tp)[perm]
        assert rel_err(dyn.aba(q, v, tau), expected) < 1e-9
        pin.framesForwardKinematics(model, data, qp)
        tips = np.array([data.oMf[model.getFrameId(f"{d}_tip")].translation for d in DIGITS])
        assert np.abs(dyn.fingertips(q) - tips).max() < 1e-12


def test_mass_matrix_is_block_diagonal_and_consistent(rng):
    dyn = HandDynamics(an.Hand(1.1))
    q, v, tau = _random_state(rng)
    M = dyn.mass_matrix(q)
    for d in DIGITS:
        s = an.DOF_SLICES[d]
        off = np.ones(an.NQ, bool)
        off[s] = False
        assert np.abs(M[s][:, off]).max() == 0.0
    assert rel_err(M @ dyn.aba(q, v, tau) + dyn.bias(q, v), tau) < 1e-9


def test_step_equals_the_single_finger_step(rng):
    hand = HandDynamics(an.Hand(1.1))
    single = dy.FingerDynamics(fg.paper_finger(1.1))
    q, v, tau = _random_state(rng)
    s = an.DOF_SLICES["index"]
    q1, v1 = hand.step(q, v, tau)
    qs, vs = single.step(q[s], v[s], tau[s])
    assert np.abs(q1[s] - qs).max() < 1e-12 and np.abs(v1[s] - vs).max() < 1e-9 * max(1.0, np.abs(vs).max())


def test_every_inertia_is_physical():
    for scale in (0.5, 1.0, 2.0):
        hand = an.Hand(scale)
        for d in DIGITS:
            for inertia in ("paper", "mesh"):
                assert all(p.is_physical() for p in hand.digit(d).mass_properties(inertia))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--scale", "3"], "scale"),
        (["--finger-scale", "pinky=1.1"], "DIGIT"),
        (["--finger-scale", "ring=9"], "ring"),
        (["--damping", "physiological"], "finger option"),
    ],
)
def test_cli_bad_hand_options(tmp_path, args, message):
    result = run_cli("urdf", "--hand", *args, "--out", tmp_path / "x")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "x" / "hand.urdf").exists()


def test_cli_per_finger_scale(tmp_path):
    result = run_cli("urdf", "--hand", "--finger-scale", "middle=1.2", "--out", tmp_path)
    assert result.returncode == 0, result.stderr
    model = pin.buildModelFromUrdf(str(tmp_path / "hand.urdf"))
    mass = model.inertias[model.getJointId("middle_mcp")].mass
    assert mass == pytest.approx(an.DIGIT_TEMPLATES["middle"].mass_properties()[0].mass * 1.2**3, rel=1e-12)
