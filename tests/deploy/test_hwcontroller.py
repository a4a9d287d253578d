"""The hardware policy's C step (finger_rl.deploy.hwcsource, run by hwcstep) against the Python
HardwarePolicy: whole 1000-step episodes with the encoder's delay and the actuator's lag on (and a
finger with friction and other masses), each C step from the policy's state (forced), on its own
state over the same readings, and each driving its own finger; a residual net that is not zero and
standardises its inputs, so the residual path, its gate and the edge rule are exercised (the
residual acts in the start window, and a step past the gate is the base's); bad values at reset and
a NaN reading refused."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
import torch
from conftest import run_cli_process
from helpers import BAD_TOLD, assert_refuses_non_finite, assert_refuses_told

from finger_rl.agents.hardware_policy import HardwarePolicy, ResidualNet, gate_end_steps, residual_of
from finger_rl.control.hardware import CATCH_UP_S
from finger_rl.deploy import cbuild, hwcsource, hwcstep, torque_sources
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import input_bounds

TOL = 1e-5  # N m


CASES = [(d, lag, {}) for d in (0, 3, 5) for lag in (0.0, 10.0, 20.0)] + [
    (3, 10.0, {"joint_friction": (0.004, 0.002, 0.001), "mass_factors": (1.2, 0.8, 1.1)}),
]


def swing(delay, lag, variation):
    scale = 1.0 if not variation else 1.1
    return FingerTrajectoryEnv("swing", scale, observation_delay=delay, action_lag=lag, **variation)


def base_features():
    """The base alone's feature rows over the gate's span of each case's episode (what the
    residual sees), for the test net's standardisation."""
    rows = []
    for delay, lag, variation in CASES:
        base = HardwarePolicy.base_only()
        base.reset(scale=1.0 if not variation else 1.1, observation_delay=delay, action_lag=lag)
        env = swing(delay, lag, variation)
        obs, _ = env.reset(seed=0)
        for _ in range(gate_end_steps(lag)):
            rows.append(base.memory.features(np.clip(obs, *input_bounds(8))[None])[0])
            obs, *_ = env.step(base.memory.command(np.zeros((1, 3)))[0])
    return np.array(rows)


def residual_policy(seed=0, std=0.003):
    """A HardwarePolicy whose net's last layer is random (seeded) and whose inputs are standardised
    by the base's features: its residual is not zero. (A last layer of std 0.01, or one unstandardised
    of 0.003, takes the finger out of range within 3-8 steps at a 10 or 20 ms lag.)"""
    torch.manual_seed(seed)
    net = ResidualNet()
    with torch.no_grad():
        net.body[-1].weight.normal_(0.0, std)
        net.body[-1].bias.normal_(0.0, std / 3)
    net.standardise(base_features())
    assert float(net.x_scale.min()) < 0.01 and float(net.x_shift.abs().max()) > 1.0  # far from the identity
    return HardwarePolicy(net)


def build(policy, folder):
    if cbuild.find_compiler() is None:
        pytest.skip("no C compiler")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / hwcsource.SOURCE).write_text(hwcsource.source_text(policy))
    (folder / hwcsource.HEADER).write_text(hwcsource.header_text(policy, {}, "(test)"))
    return hwcstep.CHardware(cbuild.build_shared(folder, folder))


@pytest.fixture(scope="module")
def policy():
    return residual_policy()


@pytest.fixture(scope="module")
def controller(policy, tmp_path_factory):
    return build(policy, tmp_path_factory.mktemp("hwc"))


@pytest.fixture(scope="module")
def base_controller(tmp_path_factory):
    return build(HardwarePolicy(ResidualNet()), tmp_path_factory.mktemp("zero"))  # the last layer is zero


@pytest.mark.parametrize("delay, lag, variation", CASES)
def test_the_c_step_is_the_python_hardware_policy_over_whole_episodes(
    policy, controller, base_controller, delay, lag, variation
):
    scale = 1.0 if not variation else 1.1
    told = (scale, delay, lag)

    def env():
        return swing(delay, lag, variation)

    rec = hwcstep.recorded_episode(policy, env(), told)
    assert len(rec.raw) == tr.EPISODE_STEPS  # a whole episode, the finger kept in range
    forced = np.abs(hwcstep.replayed(controller, rec, told) - rec.torques).max()
    own = np.abs(hwcstep.replayed(controller, rec, told, forced=False) - rec.torques).max()
    raw, torques = hwcstep.driven_episode(controller, env(), told)
    assert len(raw) == tr.EPISODE_STEPS
    closed = np.abs(torques - rec.torques).max()
    assert forced <= TOL and own <= TOL and closed <= TOL, (forced, own, closed)
    # the residual is exercised in the start window (the first 30 ms + lag): the C base alone, each
    # step from the same state, gives other torques; from the gate's end on, the C step is the base's
    base = hwcstep.replayed(base_controller, rec, told)
    window, end = int(round((CATCH_UP_S + lag / 1000.0) / tr.CONTROL_DT)), gate_end_steps(lag)
    with_net = hwcstep.replayed(controller, rec, told)
    assert np.abs(with_net[:window] - base[:window]).max() > 1e-4
    assert np.array_equal(with_net[end:], base[end:])


def test_features_are_the_python_features(policy, controller):
    """finger_hardware_features, from the Python memory's state each step, is HardwareMemory.features."""
    env = FingerTrajectoryEnv("swing", 1.0, observation_delay=3, action_lag=10.0)
    obs, _ = env.reset(seed=0)
    policy.reset(scale=1.0, observation_delay=3, action_lag=10.0)
    m = policy.memory
    for _ in range(300):
        controller.load_state(hwcstep.snapshot(m))
        got = controller.features(obs)
        want = m.features(np.clip(obs, *input_bounds(8))[None])
        assert np.abs(got - want[0].astype(np.float32)).max() <= 1e-6 * max(1.0, np.abs(want).max())
        obs, *_ = env.step(m.command(residual_of(policy.net, want))[0])


def test_a_zero_net_in_c_is_the_base(base_controller):
    c = base_controller
    told = (1.0, 5, 20.0)
    rec = hwcstep.recorded_episode(
        HardwarePolicy.base_only(),
        FingerTrajectoryEnv("sinusoidal", 1.0, observation_delay=5, action_lag=20.0),
        told,
    )
    assert len(rec.raw) == tr.EPISODE_STEPS
    assert np.abs(hwcstep.replayed(c, rec, told, forced=False) - rec.torques).max() <= 1e-12


@pytest.mark.parametrize("scale, delay, lag", BAD_TOLD)
def test_bad_values_at_reset_are_refused(controller, scale, delay, lag):
    assert_refuses_told(controller, scale, delay, lag)


def test_a_nan_reading_is_refused_with_zero_torque_and_the_state_unchanged(policy, controller):
    controller.reset(1.0, 3, 10.0)
    env = FingerTrajectoryEnv("swing", 1.0, observation_delay=3, action_lag=10.0)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(controller(obs) / 0.1)
    assert_refuses_non_finite(controller, obs, 4)


def test_a_state_never_reset_is_refused(tmp_path, policy, controller):
    fresh = hwcstep.HardwareState()
    raw = np.zeros(8)
    out = np.zeros(3)
    status = controller._step(ctypes.addressof(fresh), raw.ctypes.data, out.ctypes.data)
    assert status == hwcsource.STATUS["BAD_INPUT"] and np.all(out == 0.0)


def test_the_check_refuses_where_fewer_than_its_steps_can_be_compared(policy, controller):
    """At size 1.2 and a 20 ms lag the default base's own finger leaves the range at step 41, as
    the policy's: the check compares no fewer than CHECK_STEPS steps, so it refuses (the export
    writes nothing), and serve's control there is the Python policy, saying why."""
    with pytest.raises(hwcstep.UncheckedError, match=f"only 41 of {hwcstep.CHECK_STEPS} steps"):
        hwcstep.check(controller, policy, (1.2, 0, 20.0))
    served = torque_sources.hardware_control(policy, controller.library, 1.2, 0, 20.0)
    assert isinstance(served, torque_sources.HardwareControl) and "not served: " in served.name
    served = torque_sources.hardware_control(policy, controller.library, 1.0, 3, 10.0)
    assert isinstance(served, torque_sources.CStepControl)
    checked = hwcstep.check(controller, policy, (1.0, 5, 20.0))
    assert checked.steps == checked.own_steps == hwcstep.CHECK_STEPS and checked.max_abs_diff_nm <= TOL


def test_export_of_a_hardware_policy_file_writes_its_step_and_refuses_int8(tmp_path, policy):
    if cbuild.find_compiler() is None:
        pytest.skip("no C compiler")
    path = tmp_path / "hw.pt"
    policy.save(path)
    run = run_cli_process("export", path, "--format", "c", "--out", tmp_path / "c")
    assert run.returncode == 0, run.stderr
    assert "max |C - Python policy|" in run.stdout
    header = (tmp_path / "c" / hwcsource.HEADER).read_text()
    assert "finger_hardware_step" in header and "Checked at export: max |torque - Python policy|" in header
    # the exported files build and agree with the Python policy
    c = hwcstep.CHardware(cbuild.build_shared(tmp_path / "c", tmp_path / "c"))
    assert hwcstep.check(c, policy, (1.2, 5, 10.0)).max_abs_diff_nm <= TOL
    run = run_cli_process("export", path, "--format", "c", "--c-weights", "int8", "--out", tmp_path / "c8")
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and "float32" in run.stderr
