"""The generalist's whole per-step controller in C (finger_rl.deploy.ccontroller, run through
finger_rl.deploy.cstep): compiled with the system C compiler under the export's -Werror flags,
held against the Python/torch generalist over whole 1000-step episodes.

Per episode (cstep's docstring): each C step from the Python policy's state (forced: the per-step
arithmetic, 1e-5 N m, and the state it leaves against the Python policy's next state), and the C
closed loop on its own finger (it completes the episode, its finger within 1e-4 rad of the Python
policy's)."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

import finger_rl
from finger_rl.agents.generalist import INPUTS
from finger_rl.deploy import cbuild, ccontroller, cexport, cstep
from finger_rl.errors import ScaleError
from finger_rl.tasks.env import FingerTrajectoryEnv

pytestmark = pytest.mark.skipif(
    cbuild.find_compiler() is None, reason="no C compiler: set $CC or put `cc` on PATH"
)
TOL_NM = 1e-5
# (selector, scale, env options): a fixed selector off scale 1, a moving stream, a jumping stream on a
# randomised finger
CASES = {
    "linear-0.9": ("linear", 0.9, {}),
    "swing-stream-1.1": ("swing", 1.1, {}),
    "step-stream-1.25-randomised": (
        "step",
        1.25,
        dict(
            mass_factors=(1.1, 0.9, 1.2),
            inertia_factors=(0.8, 1.2, 1.1),
            damping="physiological",
            stiffness="physiological",
            angle_noise=1e-3,
            velocity_noise=0.02,
            observation_delay=1,
        ),
    ),
}


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """(policy, controller, export folder): the shipped generalist's C, built as a shared library
    with cbuild.C_FLAGS."""
    folder = tmp_path_factory.mktemp("generalist-c")
    policy = finger_rl.load_policy("pretrained")
    cexport.export_c("pretrained", folder, compile_check=False, policy=policy)
    return policy, cstep.CController(cbuild.build_shared(folder, folder)), folder


def test_header_declares_the_controller_and_documents_its_state(shipped):
    header = (shipped[2] / "finger_policy.h").read_text()
    assert f"#define FINGER_POLICY_OBS_DIM {len(INPUTS)}" in header and ccontroller.INPUTS == len(INPUTS)
    assert "void finger_policy(const float obs[FINGER_POLICY_OBS_DIM], float torque_Nm[3]);" in header
    for declaration in (
        "int finger_controller_reset(finger_controller_state *s, float scale);",
        "int finger_controller_step(finger_controller_state *s, const "
        "float raw[FINGER_CONTROLLER_RAW_DIM], float torque_Nm[3]);",
    ):
        assert declaration in header
    struct = header[header.index("typedef struct finger_controller_state {") :]
    positions = [
        struct.index(f" {name}{f'[{n}]' if n > 1 else ''};") for name, _, n, _ in ccontroller.STATE_FIELDS
    ]
    # the fields in STATE_FIELDS' order, as ControllerState mirrors them
    assert positions == sorted(positions)
    assert ctypes.sizeof(cstep.ControllerState) == 4 * (1 + 1 + 3 + 8 + 3)
    assert "FINGER_CONTROLLER_BAD_INPUT" in header and "caller holds the finger" in header


@pytest.mark.parametrize(
    "flags", [cbuild.C_FLAGS, ("-std=c99", "-O3", "-march=native")], ids=["O2", "O3-native"]
)
def test_the_controller_needs_only_tanhf_cosf_expf(shipped, tmp_path, flags):
    needed = cbuild.undefined_symbols(cbuild.build_object(shipped[2], tmp_path, flags))
    if needed is None:
        pytest.skip("no nm to list the object's symbols")
    # no logf, no sincosf, isfinite inline, no malloc/memcpy
    assert set(needed) == {"tanhf", "cosf", "expf"}, needed


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_c_step_is_the_python_generalist_over_a_whole_episode(shipped, case):
    policy, controller, _ = shipped
    selector, scale, options = CASES[case]
    rec = cstep.recorded_episode(policy, FingerTrajectoryEnv(selector, scale, **options), scale, seed=3)
    assert len(rec.raw) == 1000 and np.abs(rec.torques).max() > 0.01  # a whole episode, tens of mN m
    forced, inputs = cstep.replayed(controller, rec, scale, forced=True)
    assert np.abs(forced - rec.torques).max() <= TOL_NM
    # readings, size, clock, last action
    np.testing.assert_allclose(inputs[:, :13], rec.inputs[:, :13], rtol=1e-6, atol=1e-7)
    # previous velocities
    np.testing.assert_allclose(inputs[:, 22:25], rec.inputs[:, 22:25], rtol=1e-6, atol=1e-7)
    # reference: float32 at beta 2000
    np.testing.assert_allclose(inputs[:, 13:22], rec.inputs[:, 13:22], rtol=1e-3, atol=1e-6)
    # disturbance estimate
    np.testing.assert_allclose(inputs[:, 25:28], rec.inputs[:, 25:28], rtol=0, atol=1e-5)
    for k in range(len(rec.raw) - 1):  # the state update, each step from the Python policy's state
        controller.load_state(*rec.states[k])
        controller(rec.raw[k])
        scale_c, step_c, action_c, obs_c, dist_c = controller.saved_state()
        scale_p, step_p, action_p, obs_p, dist_p = rec.states[k + 1]
        assert step_c == step_p and scale_c == np.float32(scale_p)
        assert np.abs(action_c - action_p).max() <= TOL_NM / 0.1  # the action: torque / 0.1 N m
        np.testing.assert_allclose(obs_c, obs_p, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(dist_c, dist_p, rtol=0, atol=1e-5)
    raw, _ = cstep.driven_episode(controller, FingerTrajectoryEnv(selector, scale, **options), scale, seed=3)
    # closed loop: the C's own finger completes the episode and stays within 1e-4 rad of the Python
    # policy's (under 0.01 mm at the fingertip); their torques part where float32 rounding meets the
    # policy's high gain in a saturated transient, so the fingers, not the torques, are compared
    assert len(raw) == 1000 and np.abs(raw[:, 2:5] - rec.raw[:, 2:5]).max() < 1e-4
    if options:
        assert (
            np.abs(rec.inputs[:, 25:28]).max() > 0.05
        )  # the disturbance estimate at work on the randomised finger


def test_bad_readings_and_scales_are_refused_and_leave_the_state(shipped):
    policy, controller, _ = shipped
    controller.reset(1.0)
    rest = np.array([1.0, 0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0], np.float32)
    first = controller(rest)
    before = bytes(controller.state)
    for bad in (np.nan, np.inf):
        reading = rest.copy()
        reading[3] = bad
        controller.raw[:] = reading
        assert controller.step() == ccontroller.STATUS["BAD_INPUT"]
        assert np.all(controller.out == 0.0) and bytes(controller.state) == before
        assert np.all(np.isnan(controller(reading)))  # the wrapper's NaN: serve then holds
    far = rest.copy()
    far[5] = 1e9  # finite but absurd: clipped to the env's bound, as the policy clips it
    bound = rest.copy()
    bound[5] = FingerTrajectoryEnv().observation_space.high[5]
    controller.load_state(1.0, 1, np.zeros(3), rest, np.zeros(3))
    clipped = controller(far)
    controller.load_state(1.0, 1, np.zeros(3), rest, np.zeros(3))
    assert np.all(np.isfinite(clipped)) and np.array_equal(clipped, controller(bound))
    for scale in (0.3, float("nan"), 5.0):
        with pytest.raises(ScaleError):
            controller.reset(scale)
    controller.reset(1.0)
    assert np.array_equal(controller(rest), first)  # a reset starts the episode again
    controller.load_state(1.0, 1000, np.zeros(3), rest, np.zeros(3))
    controller.raw[:] = rest
    assert controller.step() == ccontroller.STATUS["EPISODE_OVER"]
    for never_reset in (
        0.0,
        7.5,
    ):  # a zeroed struct, or garbage: no size in range, so refused, not run at that size
        controller.load_state(never_reset, 1, np.zeros(3), rest, np.zeros(3))
        before = bytes(controller.state)
        controller.raw[:] = rest
        assert controller.step() == ccontroller.STATUS["BAD_INPUT"]
        assert np.all(controller.out == 0.0) and bytes(controller.state) == before


def test_the_export_check_refuses_a_controller_that_disagrees(shipped, monkeypatch):
    """cstep.check's one-line ExportError (serve and export refuse with it, exit 2)."""
    from finger_rl.errors import ExportError

    policy, controller, _ = shipped
    assert cstep.check(controller, policy, steps=20) <= TOL_NM
    monkeypatch.setattr(cstep, "TOLERANCE_NM", -1.0)
    with pytest.raises(ExportError, match=r"disagrees with the Python generalist by .* over 20 steps"):
        cstep.check(controller, policy, steps=20)


@pytest.mark.parametrize(
    "base, n_inputs",
    [("computed-torque+disturbance", 28), ("none", 25)],
    ids=["residual", "first-generation"],
)
def test_a_one_hidden_layer_generalist_compiles_under_werror_and_agrees(tmp_path, base, n_inputs):
    from finger_rl.agents import generalist as gen

    x = np.random.default_rng(0).normal(size=(64, len(INPUTS)))
    gen.save(tmp_path / "one.pt", gen.Actor.fitted((8,), x, n_inputs=n_inputs, base=base), {"config": {}})
    # compiles the harness and the controller with -Werror
    result = cexport.export_c(tmp_path / "one.pt", tmp_path / "c")
    assert result.checked_by.startswith("compiled C") and result.max_abs_diff_nm <= TOL_NM
    assert len(result.network.layers) == 2 and result.network.obs_dim == n_inputs
    assert "finger_controller_step against the Python policy" in result.header.read_text()


def test_serve_builds_the_generalist_once_and_runs_its_whole_step_in_c(tmp_path, monkeypatch, shipped):
    from finger_rl.deploy import backends, export, torque_sources
    from finger_rl.learn.policy import load_policy

    monkeypatch.setenv("FINGER_RL_CACHE", str(tmp_path))
    loads = []
    for module in (backends, cexport, export):  # every deploy module that may load a policy
        monkeypatch.setattr(module, "load_policy", lambda *a, **k: loads.append(a) or load_policy(*a, **k))
    backend, policy, _ = backends.make_backend("pretrained", "c")
    assert len(loads) == 1  # loaded once: the export takes the loaded policy
    control = torque_sources.generalist_control(backend, policy, 1.1)
    assert isinstance(control, torque_sources.CStepControl) and isinstance(
        control.controller, cstep.CController
    )
    rec = cstep.recorded_episode(shipped[0], FingerTrajectoryEnv("swing", 1.1), 1.1, steps=30)
    for cycle in range(2):  # each cycle starts from a reset
        got = np.array(
            [control.torque(r[2:5], r[5:8], tuple(r[:2]), (k + 0.5) * 1e-3) for k, r in enumerate(rec.raw)]
        )
        assert np.abs(got - rec.torques).max() <= TOL_NM, cycle
    assert np.all(np.isnan(control.torque(np.full(3, np.nan), np.zeros(3), (1.0, 0.0), 0.0305)))
    assert np.abs(rec.torques).max() > 0.005  # real torques in the comparison
