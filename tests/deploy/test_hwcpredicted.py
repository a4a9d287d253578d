"""Base "computed-torque-predicted"'s C step (finger_rl.deploy.hwcpredicted, run by hwcstep) against
the Python HardwarePolicy, over whole 1000-step swing episodes: for the shipped predictor policy's
net with a seeded random last layer on its residual (so the residual, its gate and the edge rule act
otherwise than in the shipped file) at every delay in {0, 3, 5} and lag in {0, 10, 20} ms and on a
finger with friction and other masses, and for the shipped file (finger_rl/pretrained/predictor.pt)
at (3, 10 ms), (5, 20 ms) and (8, 20 ms), beyond the 0-5 steps it was trained on: each C step from
the Python policy's state (forced), and the C driving its own finger against the Python policy
driving its own, within 1e-5 N m over the whole episode.

The closed loop of the policy and its finger keeps a difference small, with a delay too (a 1e-9 N m
nudge of its first command stays below 1e-6 N m: test_driving_its_finger_the_python_policy_keeps_...).
Stepping on readings its commands do not move, it does not at delays of 4 steps and more (the same
nudge grows past 1e-5 N m: test_on_readings_it_does_not_drive_...): there the C on its own state over
recorded readings is held only at delays up to 3 (steps 150-250 of an episode replayed with the
policy reset at the first, a moving start, as serve gives it; hwcstep.check at CHECK_TOLD). Also:
the shipped file each step from the Python policy's state at delays of 1 and 8 steps (at 8 with a
30 ms lag on the readings of a finger the default base's C drives), the features step by step, the
edge rule binding, a policy without its learned parts and one with the prior alone, bad values at
reset and a NaN reading refused, the export through the CLI and its check where the policy leaves
the range early."""

from __future__ import annotations

import copy
import ctypes

import numpy as np
import pytest
import torch
from conftest import run_cli
from helpers import BAD_TOLD, assert_refuses_non_finite, assert_refuses_told

import finger_rl
from finger_rl.agents import hardware_policy as hp
from finger_rl.control.hardware import CATCH_UP_S
from finger_rl.deploy import cbuild, cexport, hwcpredicted, hwcsource, hwcstep
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import TORQUE_SCALE, input_bounds

TOL = 1e-5  # N m
FRICTION = {"joint_friction": (0.004, 0.002, 0.001), "mass_factors": (1.2, 0.8, 1.1)}
CASES = [("test", d, lag, {}) for d in (0, 3, 5) for lag in (0.0, 10.0, 20.0)]
CASES += [
    ("test", 3, 10.0, FRICTION),
    ("shipped", 3, 10.0, {}),
    ("shipped", 5, 20.0, {}),
    ("shipped", 8, 20.0, {}),
]


def swing(delay, lag, variation):
    return FingerTrajectoryEnv(
        "swing", told_scale(variation), observation_delay=delay, action_lag=lag, **variation
    )


def told_scale(variation) -> float:
    return 1.1 if variation else 1.0


def with_last_layer(net, std, seed=0):
    """A copy of `net` whose residual's last layer is random (std, seeded; 0: zero)."""
    net = copy.deepcopy(net)
    torch.manual_seed(seed)
    with torch.no_grad():
        net.body[-1].weight.normal_(0.0, std)
        net.body[-1].bias.normal_(0.0, std / 3)
    return net


def build(policy, folder):
    if cbuild.find_compiler() is None:
        pytest.skip("no C compiler")
    writer = cexport.hardware_c(policy)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / hwcsource.SOURCE).write_text(writer.source_text(policy))
    (folder / hwcsource.HEADER).write_text(writer.header_text(policy, {}, "(test)"))
    return hwcstep.CHardware(cbuild.build_shared(folder, folder), policy.base)


@pytest.fixture(scope="module")
def policies():
    """The shipped predictor policy, and its net with a random residual last layer of std 0.001
    (the shipped one's is at most 1e-3; 0.003 takes the finger out of range within 8 steps at a
    20 ms lag without a delay)."""
    shipped = finger_rl.load_policy("predictor")
    assert shipped.base == hp.PREDICTED_BASE and shipped.residual
    return {"shipped": shipped, "test": hp.HardwarePolicy(with_last_layer(shipped.net, 0.001))}


@pytest.fixture(scope="module")
def controllers(policies, tmp_path_factory):
    """The C steps of both policies, of the shipped predictor with a zero residual (the base on the
    same predictions) and the default base's alone (the driver)."""
    zero = hp.HardwarePolicy(with_last_layer(policies["shipped"].net, 0.0))
    return {
        **{name: build(p, tmp_path_factory.mktemp(name)) for name, p in policies.items()},
        "zero": build(zero, tmp_path_factory.mktemp("zero")),
        "driver": build(hp.HardwarePolicy.base_only(), tmp_path_factory.mktemp("driver")),
    }


def readings(policy, driver, told, variation, steps=None) -> tuple:
    """(a recording of the policy over a whole episode or `steps`, its own episode): the policy driving its
    finger, or, where it leaves the range before the end, stepping on the readings of the finger
    the driver drives (hwcstep.in_range_recording)."""
    return hwcstep.in_range_recording(policy, lambda: swing(*told[1:], variation), told, steps, driver)


@pytest.mark.heavy(2)
@pytest.mark.parametrize("which, delay, lag, variation", CASES)
def test_the_c_step_is_the_python_predictor_policy_over_whole_episodes(
    policies, controllers, which, delay, lag, variation
):
    policy, c = policies[which], controllers[which]
    told = (told_scale(variation), delay, lag)
    own = hwcstep.recorded_episode(policy, swing(delay, lag, variation), told)
    raw, torques = hwcstep.driven_episode(c, swing(delay, lag, variation), told)
    assert len(own.raw) == len(raw) == tr.EPISODE_STEPS  # each drives its finger through the episode
    forced = hwcstep.replayed(c, own, told)
    forced_diff = np.abs(forced - own.torques).max()
    closed = np.abs(torques - own.torques).max()
    assert forced_diff <= TOL and closed <= TOL, (forced_diff, closed)
    # the residual acts in the start window (30 ms + lag): the same predictions with a zero residual,
    # each step from the same state, give other torques; from the gate's end on, they are the same
    base = hwcstep.replayed(controllers["zero"], own, told)
    window, end = int(round((CATCH_UP_S + lag / 1000.0) / tr.CONTROL_DT)), hp.gate_end_steps(lag)
    assert np.abs(forced[:window] - base[:window]).max() > 1e-4
    assert np.array_equal(forced[end:], base[end:])


@pytest.mark.parametrize("delay, lag", [(1, 0.0), (3, 10.0)])
def test_from_a_moving_start_the_c_is_the_python_predictor_policy(policies, controllers, delay, lag):
    """The readings of steps 150-250 of an episode, the policy reset at the first (what serve gives
    it at each cycle's start): the finger moves at the first step, so the velocity change the C
    keeps from its second step on is not zero (the C changed to count it from its third step, tried
    once, left the Python policy here by 5e-4 and 1e-4 N m, and passed every other test)."""
    policy, c, told = policies["test"], controllers["test"], (1.0, delay, lag)
    episode, _ = readings(policy, controllers["driver"], told, {}, steps=250)
    rec = hwcstep.recorded_readings(policy, episode.raw[150:250], told)
    assert np.abs(rec.raw[0, 5:8]).max() > 0.1  # moving
    forced = np.abs(hwcstep.replayed(c, rec, told) - rec.torques).max()
    free = np.abs(hwcstep.replayed(c, rec, told, forced=False) - rec.torques).max()
    assert forced <= TOL and free <= TOL, (forced, free)


@pytest.mark.parametrize("delay, lag", [(1, 10.0), (8, 30.0)])
def test_each_c_step_is_the_python_step_at_other_delays(policies, controllers, delay, lag):
    """The shipped file, CHECK_STEPS steps at a 1-step delay and a 10 ms lag, and at an 8-step delay
    (beyond the 0-5 the predictor was trained on) and a 30 ms lag, where it leaves the range (at step
    65) and steps on the readings of a finger the default base's C drives: each C step from the
    Python policy's state within 1e-5 N m."""
    told = (1.0, delay, lag)
    rec, _ = readings(policies["shipped"], controllers["driver"], told, {}, steps=hwcstep.CHECK_STEPS)
    assert len(rec.raw) == hwcstep.CHECK_STEPS
    assert np.abs(hwcstep.replayed(controllers["shipped"], rec, told) - rec.torques).max() <= TOL


@pytest.mark.heavy(2)
def test_driving_its_finger_the_python_policy_keeps_a_1e9_nudge_below_1e6(policies):
    """Why the C driving its own finger is held over whole episodes: the Python policy driving its
    finger, its first command nudged by 1e-9 N m, stays within TOL / 10 of its own episode over the
    whole episode, without a delay and with one (the predictor policy before the Smith prior, whose
    commands chattered, left itself by more than 1e-5 N m within 300 steps at a 3-step delay)."""
    policy = policies["test"]
    for delay, lag in ((0, 10.0), (3, 10.0), (5, 20.0)):
        told = (1.0, delay, lag)
        own = hwcstep.recorded_episode(policy, swing(delay, lag, {}), told)
        policy.reset(scale=1.0, observation_delay=delay, action_lag=lag)
        nudged = []

        def act(raw, nudged=nudged):
            action = policy(raw) + (1e-8 if not nudged else 0.0)  # 1e-8 of 0.1 N m
            nudged.append(TORQUE_SCALE * action)
            return action

        hwcstep.cstep.episode(swing(delay, lag, {}), 0, tr.EPISODE_STEPS, act, np.float64)
        diff = np.abs(np.array(nudged) - own.torques).max()
        assert len(nudged) == tr.EPISODE_STEPS and diff < TOL / 10, (delay, lag, diff)


def test_on_readings_it_does_not_drive_the_python_policy_leaves_itself_from_a_1e9_nudge(policies):
    """Why the C on its own state over recorded readings is held only at delays up to 3 steps:
    stepping on its own episode's readings, its applied torque nudged by 1e-9 N m at the second
    step, the Python policy stays within TOL of itself at a 3-step delay, while at a 5-step one its
    loop through its commands (the estimate, the prior and the base, which the readings no longer
    answer) leaves it by more than TOL within 300 steps (by about 0.1 N m within the episode)."""
    policy, steps = policies["test"], 300
    for delay, grows in ((3, False), (5, True)):
        told = (1.0, delay, 10.0)
        own = hwcstep.recorded_episode(policy, swing(delay, 10.0, {}), told, steps=steps)
        policy.reset(scale=1.0, observation_delay=delay, action_lag=10.0)
        torques = []
        for k, raw in enumerate(own.raw):
            if k == 1:
                policy.memory.applied = policy.memory.applied + 1e-9
            torques.append(TORQUE_SCALE * policy(raw))
        diff = np.abs(np.array(torques) - own.torques).max()
        assert len(own.raw) == steps and (diff > TOL) == grows, (delay, diff)


def test_features_are_the_python_features_and_the_edge_rule_binds(policies, controllers):
    """finger_hardware_features, from the Python memory's state each step, is PredictedMemory.features:
    to float32 without a delay; with one, the features on the predicted state carry the predictor's
    float32 rounding (torch's sums and tanh against the C's: about 1e-6 on 100 x the angle error),
    within 1e-5. The prior and the predictor move the state the base runs on, and in the start window
    the edge rule changes the residual."""
    policy, c = policies["test"], controllers["test"]
    for delay, tol in ((0, 1e-6), (3, 1e-5)):
        env = FingerTrajectoryEnv("swing", 1.0, observation_delay=delay, action_lag=10.0)
        obs, _ = env.reset(seed=0)
        policy.reset(scale=1.0, observation_delay=delay, action_lag=10.0)
        m, ruled, predicted = policy.memory, 0, 0
        for _ in range(100):
            c.load_state(hwcstep.snapshot(m))
            got = c.features(obs)
            want = m.features(np.clip(obs, *input_bounds(8))[None])
            assert np.abs(got - want[0].astype(np.float32)).max() <= tol * max(1.0, np.abs(want).max())
            seen = np.clip(obs, *input_bounds(8))[2:8]
            predicted += not np.allclose(m.obs[0, 2:8], seen, rtol=0, atol=1e-9)
            residual = hp.residual_of(policy.net, want)
            torque = residual * TORQUE_SCALE
            ruled += not np.allclose(m.edge_ruled(torque), torque, rtol=0, atol=1e-12)
            obs, *_ = env.step(m.command(residual)[0])
        assert ruled > 0 and (predicted > 50) == (delay > 0), (delay, ruled, predicted)


def test_without_its_learned_parts_the_c_is_the_base_alone(tmp_path, controllers):
    """residual=False: no prior, no predictor and no residual in the C, the base on the observed
    state, the C on its own state over a whole episode's readings (the driver's) to 1e-12 N m."""
    policy = hp.HardwarePolicy.base_only(hp.PREDICTED_BASE)
    text = hwcpredicted.source_text(policy)
    assert "hw_predictor" not in text and "hw_prior" not in text and "HW_L0_W" in text
    c = build(policy, tmp_path)
    told = (1.0, 3, 10.0)
    rec, _ = readings(policy, controllers["driver"], told, {})
    assert len(rec.raw) == tr.EPISODE_STEPS
    assert np.abs(hwcstep.replayed(c, rec, told, forced=False) - rec.torques).max() <= 1e-12


def test_the_prior_alone_in_c_is_the_python_prior_alone(tmp_path, policies):
    """residual=False, prior=True: the base on the Smith prior with the estimate, no net in the C;
    driving its own finger over a whole episode at a 3-step delay and a 10 ms lag, the C is the
    Python policy to 1e-12 N m (both double throughout)."""
    policy = hp.HardwarePolicy(policies["shipped"].net, residual=False, prior=True)
    text = hwcpredicted.source_text(policy)
    assert "hw_prior" in text and "hw_predictor" not in text
    c = build(policy, tmp_path)
    told = (1.0, 3, 10.0)
    own = hwcstep.recorded_episode(policy, swing(3, 10.0, {}), told)
    raw, torques = hwcstep.driven_episode(c, swing(3, 10.0, {}), told)
    assert len(own.raw) == len(raw) == tr.EPISODE_STEPS
    assert np.abs(torques - own.torques).max() <= 1e-12


@pytest.mark.parametrize("scale, delay, lag", BAD_TOLD)
def test_bad_values_at_reset_are_refused(controllers, scale, delay, lag):
    assert_refuses_told(controllers["test"], scale, delay, lag)


def test_a_nan_reading_and_a_state_never_reset_are_refused(controllers):
    c = controllers["test"]
    c.reset(1.0, 3, 10.0)
    env = FingerTrajectoryEnv("swing", 1.0, observation_delay=3, action_lag=10.0)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(c(obs) / TORQUE_SCALE)
    assert_refuses_non_finite(c, obs, 6)
    fresh, out = hwcstep.PredictedState(), np.zeros(3)  # a state never reset: zeroed
    status = c._step(ctypes.addressof(fresh), np.zeros(8).ctypes.data, out.ctypes.data)
    assert status == hwcpredicted.STATUS["BAD_INPUT"] and not out.any()


def test_export_of_the_shipped_predictor_writes_its_step(tmp_path, policies):
    if cbuild.find_compiler() is None:
        pytest.skip("no C compiler")
    run = run_cli("export", "predictor", "--format", "c", "--out", tmp_path / "c")
    assert run.returncode == 0, run.stderr
    assert "max |C - Python policy|" in run.stdout and "compiled C" in run.stdout
    header = (tmp_path / "c" / hwcsource.HEADER).read_text()
    assert (
        "computed-torque-predicted" in header and "Checked at export: max |torque - Python policy|" in header
    )
    assert f"#define FINGER_HARDWARE_FEATURES {len(hp.CT_FEATURES)}" in header
    c = hwcstep.CHardware(cbuild.build_shared(tmp_path / "c", tmp_path / "c"), hp.PREDICTED_BASE)
    # at size 2 the policy leaves the range at step 190: the check compares its CHECK_STEPS steps on the
    # readings of the finger the default base drives, and the C on its own state at CHECK_TOLD
    checked = hwcstep.check(c, policies["shipped"], (2.0, 3, 10.0))
    assert checked.steps == hwcstep.CHECK_STEPS and checked.own_steps == 190, checked
    assert checked.forced_nm <= TOL and checked.own_state_nm <= TOL and "step 190" in checked.text()
    assert f"{hwcstep.CHECK_STEPS} steps" in " ".join(header.replace(" *  ", " ").split())
    needed = cbuild.undefined_symbols(cbuild.build_object(tmp_path / "c", tmp_path))
    if needed is not None:  # as the header says: libm's, and the copy loops' memmove; no malloc
        assert set(needed) <= {"cos", "exp", "expm1", "log1p", "pow", "tanh", "tanhf", "memmove"}, needed


def test_the_c_carries_the_python_state_step_by_step_across_episodes(policies, controllers):
    """The C on its own state over the Python policy's readings: after every step its struct holds
    what PredictedMemory holds (the velocity changes, read from the readings alone, to 1e-12; the
    history, commands, estimate and low-passed correction, downstream of both nets' float32, to
    1e-6). On one struct in turn (each reset clears the last): whole-episode starts at delays 3 and
    0 (the first d readings of a late encoder are the start), and steps 150-250 of an episode with
    the policy reset at the first (a moving start, as serve gives it)."""
    policy, c = policies["shipped"], controllers["shipped"]
    late, now = (1.0, 3, 10.0), (1.0, 0, 10.0)
    moving = hwcstep.recorded_episode(policy, swing(3, 10.0, {}), late, steps=250).raw[150:]
    recordings = [
        (late, hwcstep.recorded_episode(policy, swing(3, 10.0, {}), late, seed=0, steps=200)),
        (now, hwcstep.recorded_episode(policy, swing(0, 10.0, {}), now, seed=1, steps=200)),
        (late, hwcstep.recorded_readings(policy, moving, late)),
    ]
    for told, rec in recordings:
        c.reset(*told)
        for k, r in enumerate(rec.raw[:-1]):
            c(r)
            want, st = rec.states[k + 1], c.state
            assert st.step == want["step"] == k + 1
            changes = np.array(st.changes).reshape(np.shape(want["changes"]))
            np.testing.assert_allclose(
                changes, want["changes"], rtol=0, atol=1e-12, err_msg=f"changes at {k}"
            )
            for name in ("history", "commands", "applied", "estimate", "correction", "previous_obs"):
                got = np.array(getattr(st, name)).reshape(np.shape(want[name]))
                np.testing.assert_allclose(got, want[name], rtol=0, atol=1e-6, err_msg=f"{name} at {k}")
    assert np.abs(recordings[0][1].states[-1]["correction"]).max() > 1e-3  # the correction is at work
