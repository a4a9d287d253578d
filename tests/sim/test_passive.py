"""Joint damping and stiffness: the physiological preset, the energy they remove or store, and
the errors for bad values. Analytic references: the energy balance of a damped chain and the
small-oscillation solution of the linearised equations."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from conftest import SPEC_G, SPEC_I, SPEC_L, SPEC_LC, SPEC_LOWER, SPEC_M, run_cli
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.model import urdf
from finger_rl.sim import dynamics as dy
from finger_rl.sim.batched import BatchedDynamics
from finger_rl.sim.integrators import CONTROL_DT
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

PHYSIOLOGICAL = fg.PASSIVE_PRESETS["physiological"]


def zero_gravity(dyn):
    """`dyn` with its own copy of the (cached, shared) model, gravity off."""
    model = pin.Model(dyn.model)
    model.gravity.linear = np.zeros(3)
    dyn.set_model(model)
    return dyn


def spec_distal_inertia():
    """Inertia about each joint of the phalanges beyond it, finger extended (Table 1, scale 1)."""
    out = []
    for j in range(3):
        out.append(sum(SPEC_I[i] + SPEC_M[i] * (SPEC_L[j:i].sum() + SPEC_LC[i]) ** 2 for i in range(j, 3)))
    return np.array(out)


def spec_potential(q):
    """Gravitational energy of the chain (SPEC §1 frames, y up), J, up to a constant."""
    phi = np.cumsum(q)
    y_joint = np.concatenate([[0.0], np.cumsum(SPEC_L * np.sin(phi))[:-1]])
    y_com = y_joint + SPEC_LC * np.sin(phi)
    return float(SPEC_G * (SPEC_M * y_com).sum())


# -- the preset ----------------------------------------------------------------------------------------------
def test_presets_none_is_zero_and_default_everywhere():
    assert np.all(np.array(fg.PASSIVE_PRESETS["none"]["damping"]) == 0)
    assert np.all(np.array(fg.PASSIVE_PRESETS["none"]["stiffness"]) == 0)
    env = FingerTrajectoryEnv()
    assert not env.dynamics.damping.any() and not env.dynamics.stiffness.any()
    assert not BatchedDynamics(2).damping.any()
    robot = ET.fromstring(urdf.urdf_string(fg.PAPER_FINGER, mesh_prefix=None))
    assert [float(d.get("damping")) for d in robot.iter("dynamics")] == [0.0, 0.0, 0.0]


def test_physiological_values_are_the_documented_ones():
    """Stiffness: MCP 0.039 N m/rad (PMC7775510 healthy mean), PIP 0.05 N cm/deg (Dionysian 2005),
    DIP half of PIP. Damping: critical for each joint alone with the Table 1 inertia beyond it."""
    k = np.array(PHYSIOLOGICAL["stiffness"])
    np.testing.assert_allclose(k[0], np.mean([0.0377, 0.0328, 0.0466, 0.0393]), rtol=0.01)
    np.testing.assert_allclose(k[1], 0.05e-2 * 180 / math.pi, rtol=0.01)
    np.testing.assert_allclose(k[2], k[1] / 2, rtol=0.01)
    zeta = np.array(PHYSIOLOGICAL["damping"]) / (2 * np.sqrt(k * spec_distal_inertia()))
    np.testing.assert_allclose(zeta, 1.0, rtol=0.01)
    # the distal-chain inertia about the MCP is the (1, 1) entry of the mass matrix at rest
    np.testing.assert_allclose(
        dy.FingerDynamics().mass_matrix(fg.REST).diagonal(), spec_distal_inertia(), rtol=1e-9
    )


def test_preset_names_accepted_by_env_dynamics_and_urdf():
    env = FingerTrajectoryEnv(damping="physiological", stiffness="physiological")
    np.testing.assert_array_equal(env.dynamics.damping, PHYSIOLOGICAL["damping"])
    np.testing.assert_array_equal(env.dynamics.stiffness, PHYSIOLOGICAL["stiffness"])
    venv = FingerTrajectoryVectorEnv(num_envs=2, damping="physiological", stiffness="none")
    np.testing.assert_array_equal(venv.dynamics.damping, [PHYSIOLOGICAL["damping"]] * 2)  # per finger
    assert not venv.dynamics.stiffness.any()
    np.testing.assert_array_equal(venv.sub_env(1).dynamics.damping, PHYSIOLOGICAL["damping"])
    robot = ET.fromstring(urdf.urdf_string(fg.PAPER_FINGER, mesh_prefix=None, damping="physiological"))
    written = [float(d.get("damping")) for d in robot.iter("dynamics")]
    assert written == list(PHYSIOLOGICAL["damping"])
    # Pinocchio reads it back from <dynamics>
    model = pin.buildModelFromXML(
        urdf.urdf_string(fg.PAPER_FINGER, mesh_prefix=None, damping="physiological")
    )
    np.testing.assert_allclose(model.damping, PHYSIOLOGICAL["damping"])


def test_physiological_env_runs_and_springs_back():
    """Zero torque from a flexed start: the springs pull the finger back toward rest."""
    env = FingerTrajectoryEnv(damping="physiological", stiffness="physiological")
    env.reset(seed=0)
    env.set_state(SPEC_LOWER + np.array([0.6, 0.5, 0.4]), np.zeros(3))
    for _ in range(50):
        env.step(np.zeros(3))
    q, _ = env.get_state()
    assert q[2] < 0.4  # the DIP spring (21 Hz, critically damped) has pulled back


@pytest.mark.parametrize(
    "bad", [(-1e-3, 0.0, 0.0), (np.nan, 0.0, 0.0), (np.inf, 0.0, 0.0), (1e-3, 2e-3), "wet"]
)
def test_bad_damping_and_stiffness_rejected(bad):
    for make in (
        lambda: FingerTrajectoryEnv(damping=bad),
        lambda: BatchedDynamics(2, damping=bad),
        lambda: urdf.urdf_string(fg.PAPER_FINGER, damping=bad),
    ):
        if len(bad) == 2 and make.__code__.co_names[0] == "FingerTrajectoryEnv":
            continue  # two values are a range (lo, hi) for the env (test_env's variation tests)
        with pytest.raises(fg.PassiveError, match="damping"):
            make()
    with pytest.raises(FingerRLError, match="stiffness"):
        FingerTrajectoryEnv(stiffness=bad if len(bad) != 2 else bad[::-1])  # a range needs lo <= hi
    assert issubclass(fg.PassiveError, ValueError)


def test_cli_urdf_damping(tmp_path):
    out = tmp_path / "phys"
    result = run_cli("urdf", "--out", out, "--damping", "physiological")
    assert result.returncode == 0, result.stderr
    robot = ET.parse(out / "finger.urdf").getroot()
    assert [float(d.get("damping")) for d in robot.iter("dynamics")] == list(PHYSIOLOGICAL["damping"])
    out = tmp_path / "explicit"
    assert run_cli("urdf", "--out", out, "--damping", "1e-3,2e-3,0").returncode == 0
    assert [float(d.get("damping")) for d in ET.parse(out / "finger.urdf").getroot().iter("dynamics")] == [
        1e-3,
        2e-3,
        0.0,
    ]
    for bad in ("--damping=-1e-3,0,0", "--damping=1e-3,2e-3", "--damping=wet", "--damping=nan,0,0"):
        out = tmp_path / "bad"
        result = run_cli("urdf", "--out", out, bad)
        assert result.returncode == 2
        assert len(result.stderr.strip().splitlines()) == 1 and "damping" in result.stderr
        assert "Traceback" not in result.stderr
        assert not out.exists()


# -- the physics ---------------------------------------------------------------------------------------------
def dissipated_work(dyn, q, v, b, k, duration):
    """W = int_0^T sum_i b_i theta_dot_i^2 dt along the zero-torque motion, integrated with the
    state by scipy's DOP853 (rtol 1e-12) on dyn.aba, independently of the control step."""

    def f(_, y):
        qq, vv = y[:3], y[3:6]
        return np.concatenate([vv, dyn.aba(qq, vv, -b * vv - k * (qq - SPEC_LOWER)), [b @ vv**2]])

    sol = solve_ivp(
        f, (0.0, duration), np.concatenate([q, v, [0.0]]), method="DOP853", rtol=1e-12, atol=1e-15
    )
    return sol.y[6, -1]


@pytest.mark.parametrize("case", ["damping", "damping+stiffness", "dip-only"])
def test_energy_balance_with_gravity(case):
    """Zero applied torque, gravity on: kinetic + gravitational + spring energy falls by exactly
    the work of the dampers, dE/dt = -sum_i b_i theta_dot_i^2, over 0.2 s of the control step."""
    b = np.array(PHYSIOLOGICAL["damping"]) if case != "dip-only" else np.array([0.0, 0.0, 2e-4])
    k = np.array(PHYSIOLOGICAL["stiffness"]) if case == "damping+stiffness" else np.zeros(3)
    dyn = dy.FingerDynamics(integrator="paper", damping=b, stiffness=k)
    q0, v0 = SPEC_LOWER + np.array([0.5, 0.4, 0.3]), np.array([2.0, -3.0, 4.0])

    def energy(q, v):
        return 0.5 * v @ dyn.mass_matrix(q) @ v + spec_potential(q) + 0.5 * k @ (q - SPEC_LOWER) ** 2

    q, v = q0, v0
    for _ in range(200):
        q, v = dyn.step(q, v, np.zeros(3))
    dissipated = dissipated_work(dyn, q0, v0, b, k, 200 * CONTROL_DT)
    assert dissipated > 1e-5  # the dampers did real work
    assert energy(q, v) - energy(q0, v0) == pytest.approx(-dissipated, rel=1e-9)


def test_energy_balance_batched_at_scale():
    """The same balance for the batched step at scales 0.9 and 1.25 (D ~ s^5, g ~ s^4)."""
    b = np.array(PHYSIOLOGICAL["damping"])
    k = np.array(PHYSIOLOGICAL["stiffness"])
    scales = np.array([0.9, 1.25])
    batch = BatchedDynamics(2, scales=scales, integrator="paper", damping=b, stiffness=k, threads=1)
    q0 = np.tile(SPEC_LOWER + np.array([0.5, 0.4, 0.3]), (2, 1))
    v0 = np.tile([2.0, -3.0, 4.0], (2, 1))
    q, v = q0, v0
    for _ in range(100):
        q, v = batch.step(q, v, np.zeros((2, 3)))
    for i, s in enumerate(scales):
        single = dy.FingerDynamics(fg.paper_finger(s), integrator="paper", damping=b, stiffness=k)

        def energy(qq, vv, single=single):
            return single.energy(qq, vv) + 0.5 * k @ (qq - SPEC_LOWER) ** 2

        dissipated = dissipated_work(single, q0[i], v0[i], b, k, 100 * CONTROL_DT)
        assert energy(q[i], v[i]) - energy(q0[i], v0[i]) == pytest.approx(-dissipated, rel=1e-9)


@pytest.mark.parametrize("scale", [1.0, 1.25])
def test_small_oscillations_match_the_linearised_solution(scale):
    """Gravity off, 1e-4 rad from rest: D(rest) qdd + B qd + K (q - rest) = 0, so the state is
    expm(A t) x0 with A = [[0, I], [-D^-1 K, -D^-1 B]]. Checked over 0.3 s with the
    physiological preset at the finger's scale (D ~ s^5)."""
    b = np.array(PHYSIOLOGICAL["damping"])
    k = np.array(PHYSIOLOGICAL["stiffness"])
    dyn = zero_gravity(dy.FingerDynamics(fg.paper_finger(scale), integrator="rk4-4", damping=b, stiffness=k))
    d = dyn.mass_matrix(fg.REST)
    d_inv = np.linalg.inv(d)
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-d_inv @ np.diag(k), -d_inv @ np.diag(b)]])
    amplitude = 1e-4
    x0 = np.concatenate([amplitude * np.array([1.0, -0.5, 0.8]), np.zeros(3)])
    q, v = fg.REST + x0[:3], x0[3:]
    step = expm(a * CONTROL_DT)
    x = x0.copy()
    worst = 0.0
    for _ in range(300):
        q, v = dyn.step(q, v, np.zeros(3))
        x = step @ x
        worst = max(worst, np.abs(q - fg.REST - x[:3]).max())
    assert worst < 2e-3 * amplitude
    assert np.abs(x[:3]).max() < 0.2 * amplitude  # and it did decay
