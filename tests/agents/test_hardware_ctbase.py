"""The hardware policy on the plain computed-torque base (base="computed-torque"): its base is the
shipped generalist's base alone, an untrained policy is its base exactly, its history, its file
(and the default base of a file without the field), and bad options as one-line errors."""

import math

import numpy as np
import pytest
import torch
from helpers import env_episode as episode

import finger_rl
from finger_rl.agents import hardware_policy as hp
from finger_rl.errors import CheckpointError, ExportError, FingerRLError
from finger_rl.sim.actuator import lag_gain

CT = "computed-torque"


def random_net(seed=0, last=0.05):
    """A net of the base with random weights, its last layer of std `last` (0: zero) and inputs
    standardised far from 0 and 1."""
    torch.manual_seed(seed)
    net = hp.ResidualNet(base=CT)
    with torch.no_grad():
        for name, p in net.named_parameters():
            p.copy_(torch.randn_like(p) * (last if name.startswith("body.4") else 0.5))
        net.x_shift.copy_(torch.randn(net.n_inputs))
        net.x_scale.copy_(torch.rand(net.n_inputs) + 0.5)
    return net


@pytest.mark.parametrize("told", [(0, 0.0), (3, 0.0), (0, 10.0), (2, 20.0)])
def test_the_base_is_the_shipped_generalists_base_alone_knowing_nothing_of_delay_or_lag(told):
    """The same observations give the generalist's base-alone actions (its own step code), whatever
    delay and lag the policy is told: this base does not use them. (Over the first 60 steps, far
    from the upper edges, where the shipped generalist's thinner MCP margin would show.)"""
    delay, lag = told
    base = hp.HardwarePolicy.base_only(CT)
    base.reset(scale=1.0, observation_delay=delay, action_lag=lag)
    seen, actions, _ = episode(base, 60, observation_delay=delay, action_lag=lag)
    generalist = finger_rl.load_policy("generalist", residual=False)
    generalist.reset(scale=1.0)
    expected = np.array([generalist(o) for o in seen])
    np.testing.assert_allclose(actions, expected, rtol=0, atol=1e-12)


def test_an_untrained_policy_is_its_base_exactly():
    """A zero last layer (the new net's start), with random hidden weights and standardisation:
    the policy's commands are its base's, bit for bit, with a delay and a lag."""
    full = hp.HardwarePolicy(random_net(1, last=0.0))
    assert full.base == CT and full.residual
    base = hp.HardwarePolicy.base_only(CT)
    for p in (full, base):
        p.reset(scale=1.1, observation_delay=3, action_lag=10.0)
    seen, a_full, _ = episode(full, 80, observation_delay=3, action_lag=10.0, scale=1.1)
    np.testing.assert_array_equal(a_full, np.array([base(o) for o in seen]))
    # and a non-zero one is not (its residual acts all episode: no gate)
    moved = hp.HardwarePolicy(random_net(1, last=0.01))
    moved.reset(scale=1.1, observation_delay=3, action_lag=10.0)
    base.reset(scale=1.1, observation_delay=3, action_lag=10.0)
    late = [np.abs(moved(o) - base(o)).max() for o in seen]
    assert len(late) > 10 and min(late[len(late) // 2 :]) > 0


def test_its_history_is_its_last_commands_and_the_told_lags_applied_torque():
    policy = hp.HardwarePolicy(random_net(2, last=0.001))
    policy.reset(scale=1.0, observation_delay=2, action_lag=10.0)
    _, actions, _ = episode(policy, 20, observation_delay=2, action_lag=10.0)
    alpha, applied = lag_gain(10.0), np.zeros(3)
    for a in actions:
        applied = applied + alpha * (0.1 * a - applied)
    m = policy.memory
    np.testing.assert_allclose(m.applied, [applied], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m.commands[0], actions[::-1][: hp.CT_HISTORY])
    assert m.commands.shape == (1, hp.CT_HISTORY, 3) == (1, 11, 3)


def test_the_file_round_trip_keeps_the_base(tmp_path):
    policy = hp.HardwarePolicy(random_net(3, last=0.01), {"stage": "test"})
    path = tmp_path / "ct.pt"
    policy.save(path)
    data = torch.load(path, weights_only=True)
    assert data["base"] == CT and data["features"] == hp.CT_FEATURES
    loaded = finger_rl.load_policy(path)
    assert isinstance(loaded, hp.HardwarePolicy) and loaded.base == CT
    again = tmp_path / "again.pt"
    loaded.save(again)
    reloaded = hp.load(again)
    obs = np.array([0.5, 0.5, math.pi / 2, 0.0, 0.0, 0.1, 0.2, -0.1])
    for p in (policy, loaded, reloaded):
        p.reset(scale=1.05, observation_delay=1, action_lag=5.0)
    for _ in range(5):
        a = policy(obs)
        np.testing.assert_array_equal(a, loaded(obs))
        np.testing.assert_array_equal(a, reloaded(obs))
    alone = finger_rl.load_policy(path, residual=False)
    assert alone.base == CT and not alone.residual


def test_a_file_without_the_base_field_is_the_default_base(tmp_path):
    path = tmp_path / "v2.pt"
    hp.HardwarePolicy().save(path)
    data = torch.load(path, weights_only=True)
    del data["base"]  # as the files written before the field
    torch.save(data, path)
    assert finger_rl.load_policy(path).base == hp.DEFAULT_BASE == "computed-torque-hw-unguarded"


def test_bad_options_are_one_line_errors(tmp_path):
    for make in (
        lambda: hp.HardwarePolicy(base="pid"),
        lambda: hp.HardwarePolicy.base_only("pid"),
        lambda: hp.ResidualNet(base="pid"),
        lambda: hp.memory_of("pid"),
    ):
        with pytest.raises(FingerRLError, match="unknown hardware policy base 'pid'") as err:
            make()
        assert "\n" not in str(err.value)
    policy = hp.HardwarePolicy.base_only(CT)
    with pytest.raises(FingerRLError, match="observation_delay"):
        policy.reset(observation_delay=11)
    with pytest.raises(FingerRLError, match="action_lag"):
        policy.reset(action_lag=-1.0)
    path = tmp_path / "ct.pt"
    hp.HardwarePolicy(random_net()).save(path)
    data = torch.load(path, weights_only=True)
    for change, message in (
        ({"base": "pid"}, "unknown hardware policy base"),
        ({"base": hp.DEFAULT_BASE}, "does not hold a usable hardware policy"),  # its features are CT's
    ):
        torch.save({**data, **change}, path)
        with pytest.raises(CheckpointError, match=message) as err:
            finger_rl.load_policy(path)
        assert "\n" not in str(err.value)


def test_the_c_export_refuses_this_base_in_one_line(tmp_path):
    from finger_rl.deploy import cexport

    with pytest.raises(ExportError, match="no C export") as err:
        cexport.export_hardware_c(hp.HardwarePolicy.base_only(CT), tmp_path / "c", compile_check=False)
    assert "\n" not in str(err.value)


def test_serve_backends_run_this_base_in_python_and_refuse_c(tmp_path):
    from finger_rl.deploy import backends

    policy = hp.HardwarePolicy.base_only(CT)
    library, note = backends.hardware_library(policy, "auto", tmp_path)
    assert library is None and "no C step" in note  # auto: the Python policy
    with pytest.raises(ExportError, match="no C export"):
        backends.hardware_library(policy, "c", tmp_path)  # c asked for: refused, not replaced
