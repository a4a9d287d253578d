"""The hardware policy on base "computed-torque-predicted": with its learned parts off it is the plain
computed-torque base where there is no lag, its lag inversion applies the torque the base wants, the
predictor acts only where the encoder is late, its history, its file, and bad input (its C step:
tests/deploy/test_hwcpredicted.py)."""

import math

import numpy as np
import pytest
import torch
from helpers import env_episode as episode

import finger_rl
from finger_rl.agents import hardware_policy as hp
from finger_rl.agents import state_predictor as sp
from finger_rl.errors import CheckpointError, ExportError, FingerRLError
from finger_rl.sim.actuator import lag_gain

P = hp.PREDICTED_BASE


def random_net(seed=0, last=0.0, predictor_std=0.05):
    """A net of the base: a residual whose last layer has std `last` (0: zero), and a predictor
    with random weights of std `predictor_std` on its last layer."""
    torch.manual_seed(seed)
    net = hp.ResidualNet(base=P)
    with torch.no_grad():
        for name, p in net.named_parameters():
            if name.startswith("predictor."):
                p.copy_(torch.randn_like(p) * (predictor_std if name.startswith("predictor.body.4") else 0.3))
            else:
                p.copy_(torch.randn_like(p) * (last if name.startswith("body.4") else 0.5))
    return net


def test_with_its_learned_parts_off_and_no_lag_it_is_the_plain_base():
    """No delay and no lag: the inversion is the identity, and the policy's commands are the plain
    computed-torque base's (to rounding: the wanted torque goes through N m and back)."""
    policy = hp.HardwarePolicy(random_net(1, last=0.01), residual=False)
    plain = hp.HardwarePolicy.base_only(hp.CT_BASE)
    for p in (policy, plain):
        p.reset(scale=1.1)
    seen, actions, _ = episode(policy, 120, scale=1.1)
    np.testing.assert_allclose(actions, [plain(o) for o in seen], rtol=0, atol=1e-12)


def test_the_predictor_acts_only_where_the_encoder_is_late():
    net = random_net(2)
    on, off = hp.HardwarePolicy(net), hp.HardwarePolicy(net, residual=False)
    for delay, same in ((0, True), (3, False)):
        for p in (on, off):
            p.reset(observation_delay=delay, action_lag=5.0)
        seen, actions, _ = episode(on, 40, observation_delay=delay, action_lag=5.0)
        other = np.array([off(o) for o in seen])
        assert np.array_equal(actions, other) == same


def test_the_inversion_applies_the_torque_the_base_wants_where_the_lag_can_reach_it():
    """With its learned parts off and a 10 ms lag: on every step where the lag can reach the torque
    the base wants, the lag filter applies it (the exact inversion); elsewhere the step's change
    is scaled by one factor, so every joint moves toward it."""
    policy = hp.HardwarePolicy(random_net(3), residual=False)
    policy.reset(action_lag=10.0)
    seen, actions, _ = episode(policy, 200, action_lag=10.0)
    memory = hp.PredictedMemory([1.0], [0], [10.0])
    exact = 0
    for obs, a in zip(seen, actions, strict=True):
        lo, hi = memory.reach()
        before = memory.applied.copy()
        memory.features(obs[None])
        want = np.clip(memory.base, -1, 1) * 0.1
        np.testing.assert_array_equal(memory.command(np.zeros((1, 3)))[0], a)
        if np.all((want >= lo) & (want <= hi)):
            np.testing.assert_allclose(memory.applied, want, rtol=0, atol=1e-15)
            exact += 1
        else:
            step, wanted = memory.applied - before, want - before
            assert np.all(step * wanted >= 0)
    assert len(actions) == 200 and 20 < exact < 200


def test_its_history_is_the_lag_filters_applied_torques_and_its_commands():
    policy = hp.HardwarePolicy(random_net(4, last=0.001, predictor_std=0.01))
    policy.reset(action_lag=10.0)
    _, actions, _ = episode(policy, 20, action_lag=10.0)
    assert len(actions) == 20
    alpha, applied, history = lag_gain(10.0), np.zeros(3), []
    for a in actions:
        applied = applied + alpha * (0.1 * a - applied)
        history.append(applied)
    m = policy.memory
    np.testing.assert_allclose(m.history[0], history[-hp.CT_HISTORY :], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m.commands[0], actions[::-1][: hp.CT_HISTORY])
    assert m.predictor_x.shape == (1, sp.N_INPUTS)


def test_the_file_round_trip_keeps_the_predictor(tmp_path):
    policy = hp.HardwarePolicy(random_net(5, last=0.01), {"stage": "test"})
    path = tmp_path / "p.pt"
    policy.save(path)
    data = torch.load(path, weights_only=True)
    assert data["base"] == P and data["predictor_hidden"] == list(sp.HIDDEN)
    loaded = finger_rl.load_policy(path)
    assert isinstance(loaded, hp.HardwarePolicy) and loaded.base == P
    for name, t in policy.net.state_dict().items():
        assert torch.equal(t, loaded.net.state_dict()[name]), name
    obs = np.array([0.5, 0.5, math.pi / 2, 0.0, 0.0, 0.1, 0.2, -0.1])
    for p in (policy, loaded):
        p.reset(scale=1.05, observation_delay=3, action_lag=5.0)
    for _ in range(5):
        np.testing.assert_array_equal(policy(obs), loaded(obs))
    alone = finger_rl.load_policy(path, residual=False)
    assert alone.base == P and not alone.residual and alone.memory.predictor is None


def test_a_damaged_file_is_a_one_line_error(tmp_path):
    path = tmp_path / "p.pt"
    hp.HardwarePolicy(random_net(6)).save(path)
    data = torch.load(path, weights_only=True)
    torch.save({**data, "predictor_hidden": [7]}, path)
    with pytest.raises(CheckpointError, match="does not hold a usable hardware policy") as err:
        finger_rl.load_policy(path)
    assert "\n" not in str(err.value)


def test_the_residual_acts_in_the_start_window_only_and_keeps_off_the_edges():
    """Past the gate (30 ms + lag, then a 10 ms fade) the residual is exactly zero; within it, it
    moves the command. The first step, from rest at the lower edges, may not push a joint outward
    (the edge rule)."""
    net, lag = random_net(7, last=0.001, predictor_std=0.0), 5.0
    policy = hp.HardwarePolicy(net)
    policy.reset(observation_delay=1, action_lag=lag)
    seen, actions, _ = episode(policy, 80, observation_delay=1, action_lag=lag)
    memory = hp.memory_for(net, [1.0], [1], [lag])
    residuals = []
    for obs, a in zip(seen, actions, strict=True):
        r = hp.residual_of(net, memory.features(obs[None]))
        np.testing.assert_array_equal(memory.command(r)[0], a)
        residuals.append(r[0])
    end = hp.gate_end_steps(lag)
    residuals = np.array(residuals)
    assert len(residuals) == 80 and np.abs(residuals[:end]).min(axis=1).max() > 1e-4
    assert not residuals[end:].any()
    memory = hp.PredictedMemory([1.0], [0], [0.0])
    memory.features(seen[0][None])
    q = memory.obs[:, 2:5]
    assert np.all(q - hp.fg.JOINT_LOWER < hp.EDGE_ZONE)  # the start is at the lower edges
    outward = memory.edge_ruled(-np.ones((1, 3)))
    push = np.linalg.solve(memory.inner.model.mass_matrix(q), outward[..., None])[..., 0]
    assert np.all(push >= -1e-12 * np.abs(push).max())  # (rounding of the solve)


def test_the_shipped_predictor_policy_holds_a_late_encoder_its_learned_parts_off_do_not():
    """load_policy("predictor"): the bench's seed-0 TD3 policy (its predictor a correction of
    the Smith prior). On the robustness table's 3 ms delay row it completes within the hardware
    goal; with its learned parts off the finger leaves its range."""
    from finger_rl.eval import robustness as rb

    policy = finger_rl.load_policy("predictor")
    assert isinstance(policy, hp.HardwarePolicy) and policy.base == P
    assert policy.info["stage"] == "predictor+td3" and policy.info["config"]["seed"] == 0
    assert policy.net.predictor.n_inputs == sp.N_INPUTS
    rows = [r for r in rb.cases() if r["case"] == "M5050 delay 3 ms"]
    full = rb.robustness_table(policy, reference=False, rows=rows)[0]
    off = rb.robustness_table(finger_rl.load_policy("predictor", residual=False), reference=False, rows=rows)[
        0
    ]
    assert full["meets_goal"] and full["policy"]["mean_mm"] < 0.3
    assert not off["policy"]["completed"]


def test_a_hardware_policy_has_no_stateless_export_and_says_so_in_one_line(tmp_path):
    from finger_rl.deploy import export

    for fmt in ("torchscript", "onnx"):
        with pytest.raises(ExportError, match=f"a hardware policy has no {fmt} export") as err:
            export.export_policy("predictor", fmt, tmp_path / f"p.{fmt}")
        assert "\n" not in str(err.value) and not (tmp_path / f"p.{fmt}").exists()


def test_the_correction_is_not_run_where_every_delay_is_zero():
    class Refuses(torch.nn.Module):
        def forward(self, x):
            raise AssertionError("the predictor ran at delay 0")

    out = sp.correction(Refuses(), np.zeros((2, sp.N_INPUTS)), [0, 0])
    assert np.array_equal(out, np.zeros((2, 6)))
    with pytest.raises(AssertionError, match="ran at delay 0"):
        sp.correction(Refuses(), np.zeros((2, sp.N_INPUTS)), [0, 1])


def test_the_smith_prior_takes_the_estimate_as_torque_the_finger_does_not_get():
    """disturbance_update's estimate is the torque the nominal model does not explain (applied less
    needed): the prior rolls each applied torque less it. On a physiologically stiff and damped
    finger 3 ms late, the prior's angles are over 4x nearer the true ones than the observation's
    (rms, 0.088 against 0.468 mrad when measured), and the base on the prior alone tracks the linear
    path within 1 mm at delays of 1 and 3 ms (with the estimate added instead, the 3 ms episode
    ended 21 mm off when measured)."""
    from finger_rl.eval import robustness as rb
    from finger_rl.learn import predictor as pr
    from finger_rl.tasks import fleet

    case = {"selector": "linear", "stiffness": "physiological", "damping": "physiological"}
    x, y, kept = pr.driven([{**case, "observation_delay": 3}], 0)
    prior_error = np.sqrt((y[:, :3] ** 2).mean())
    observed_error = np.sqrt(((y + x[:, -6:])[:, :3] ** 2).mean())  # the true state against the observation
    assert kept == 1 and len(x) == 1000 and prior_error < observed_error / 4

    prior_only = hp.HardwarePolicy(random_net(7), residual=False, prior=True)
    rows = fleet.run([{**case, "observation_delay": d} for d in (1, 3)], rb.Told(prior_only), seed=0)
    assert all(r["completed"] and r["mean_mm"] < 1.0 and r["final_mm"] < 1.0 for r in rows), rows


def test_the_correction_is_the_low_passed_net_output_added_to_the_prior():
    """PredictedMemory step by step at a 3 ms delay: its correction is the net's output, zero at
    d = 0, low-passed by CORRECTION_GAIN from zero, and the state the base runs on is the prior
    moved by it; the shipped file's correction moves the state by more than rounding."""
    policy = finger_rl.load_policy("predictor")
    for delay in (3, 0):
        policy.reset(observation_delay=delay, action_lag=10.0)
        seen, _, _ = episode(policy, 60, observation_delay=delay, action_lag=10.0)
        memory = hp.PredictedMemory([1.0], [delay], [10.0], policy.net.predictor)
        low = np.zeros((1, 6))
        for obs in seen:
            memory.features(obs[None])
            y = sp.correction(policy.net.predictor, memory.predictor_x, [delay])
            low = low + sp.CORRECTION_GAIN * (y - low)
            np.testing.assert_allclose(memory.correction, low, rtol=0, atol=1e-12)
            np.testing.assert_allclose(memory.obs, sp.corrected(memory.prior_state, low), rtol=0, atol=1e-15)
            memory.command(np.zeros((1, 3)))
        moved = np.abs(memory.obs - memory.prior_state).max()
        assert (moved > 1e-6) if delay else (moved == 0.0 and not low.any())


def test_a_predictor_file_of_an_earlier_kind_and_a_misplaced_prior_are_one_line_errors(tmp_path):
    path = tmp_path / "p.pt"
    hp.HardwarePolicy(random_net(8)).save(path)
    data = torch.load(path, weights_only=True)
    torch.save({k: v for k, v in data.items() if k != "predictor"}, path)
    for residual in (True, False):
        with pytest.raises(CheckpointError, match="state predictor of an earlier kind") as err:
            finger_rl.load_policy(path, residual=residual)
        assert "\n" not in str(err.value)
    for net, residual in ((random_net(8), True), (hp.ResidualNet(), False)):
        with pytest.raises(FingerRLError, match="prior= is for base") as err:
            hp.HardwarePolicy(net, residual=residual, prior=True)
        assert "\n" not in str(err.value)
