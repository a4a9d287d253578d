"""The hardware policy (finger_rl.agents.hardware_policy): its history and the told delay and lag,
reset, the batched form against the single one, its file and load_policy's dispatch."""

import math

import numpy as np
import pytest
import torch
from helpers import env_episode as episode

import finger_rl
from finger_rl.agents import hardware_policy as hp
from finger_rl.errors import ActionError, CheckpointError, FingerRLError
from finger_rl.sim.actuator import lag_gain


def random_net(seed=0):
    torch.manual_seed(seed)
    net = hp.ResidualNet()
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn_like(p) * 0.05)
    return net


def test_the_history_is_its_own_commands_through_the_told_lag():
    policy = hp.HardwarePolicy.base_only()
    policy.reset(scale=1.0, observation_delay=2, action_lag=10.0)
    _, actions, out = episode(policy, 20, observation_delay=2, action_lag=10.0)
    assert not out
    alpha, applied, history = lag_gain(10.0), np.zeros(3), []
    for a in actions:  # the first-order lag of the docs (env.md), restated
        applied = applied + alpha * (0.1 * a - applied)
        history.append(applied)
    m = policy.memory
    assert m.k == len(actions) == 20
    np.testing.assert_allclose(m.applied, [history[-1]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(m.history[0], history[-m.history.shape[1] :], rtol=0, atol=1e-15)


def test_the_told_delay_is_what_keeps_a_late_encoder_inside():
    """Told the delay, the base completes the nominal episode with a 3 ms late encoder and tracks as
    without delay; told none, it leaves the range."""
    told = hp.HardwarePolicy.base_only()
    told.reset(observation_delay=3)
    _, a_told, out_told = episode(told, 1000, observation_delay=3)
    untold = hp.HardwarePolicy.base_only()
    untold.reset(observation_delay=0)
    _, a_untold, out_untold = episode(untold, 1000, observation_delay=3)
    ideal = hp.HardwarePolicy.base_only()
    ideal.reset()
    _, a_ideal, _ = episode(ideal, 1000)
    assert not out_told and len(a_told) == 1000
    assert out_untold and len(a_untold) < 1000
    np.testing.assert_allclose(a_told, a_ideal, atol=1e-6)  # the predictor makes the delay free


def test_reset_starts_a_new_history():
    policy = hp.HardwarePolicy.base_only()
    policy.reset(scale=1.1, observation_delay=1, action_lag=5.0)
    seen, first, _ = episode(policy, 8, scale=1.1, observation_delay=1, action_lag=5.0)
    policy.reset(scale=1.1, observation_delay=1, action_lag=5.0)
    again = np.array([policy(o) for o in seen])
    np.testing.assert_array_equal(first, again)
    assert policy.memory.k == 8
    policy.reset(scale=1.0, observation_delay=4, action_lag=20.0)
    m = policy.memory
    assert m.k == 0 and not m.applied.any() and not m.history.any() and not m.disturbance.any()
    assert m.delays.tolist() == [4] and m.alpha[0] == pytest.approx(lag_gain(20.0))
    assert m.scales.tolist() == [1.0]


def test_bad_told_values_and_observations_are_one_line_errors():
    policy = hp.HardwarePolicy()
    with pytest.raises(FingerRLError, match="observation_delay"):
        policy.reset(observation_delay=2.5)
    with pytest.raises(FingerRLError, match="action_lag"):
        policy.reset(action_lag=-1.0)
    policy.reset()
    with pytest.raises(ActionError, match="shape"):
        policy(np.zeros(7))
    with pytest.raises(ActionError, match="NaN"):
        policy(np.full(8, np.nan))


def test_the_batched_form_equals_the_single_one():
    """Three fingers of their own sizes, delays and lags, on the same observations (a drift from
    the start, so the random residual cannot end an episode), batched and one by one."""
    net = random_net(1)
    told = [(1.0, 0, 0.0), (1.2, 3, 10.0), (0.9, 5, 20.0)]
    singles = [hp.HardwarePolicy(net) for _ in told]
    for p, (s, d, lag) in zip(singles, told, strict=True):
        p.reset(scale=s, observation_delay=d, action_lag=lag)
    batched = hp.HardwarePolicy(net).batched(*zip(*told, strict=True))
    start = np.array(
        [
            [1.0, 0.0, math.pi / 2, 0.0, 0.0, 0, 0, 0],
            [0.0, 1.0, 1.6, 0.01, 0.0, 0, 0, 0],
            [0.3, 0.7, 1.5, 0.0, 0.02, 0, 0, 0],
        ]
    )
    drift = np.array([0, 0, -0.01, 0.02, 0.03, -1.0, 2.0, 3.0])
    for k in range(40):
        obs = start + drift * np.array([0, 0, 1e-3 * k, 1e-3 * k, 1e-3 * k, 1, 1, 1]) * math.sin(0.1 * k)
        one = np.array([p(o) for p, o in zip(singles, obs, strict=True)])
        np.testing.assert_allclose(batched(obs), one, rtol=0, atol=1e-6)  # a float32 net
        assert np.abs(one).max() > 0


def test_the_file_round_trip_and_load_policy_dispatch(tmp_path):
    policy = hp.HardwarePolicy(random_net(2), {"stage": "test"})
    path = tmp_path / "hw.pt"
    policy.save(path, note="x")
    loaded = finger_rl.load_policy(path)
    assert isinstance(loaded, hp.HardwarePolicy) and loaded.info == {"stage": "test", "note": "x"}
    obs = np.array([0.5, 0.5, math.pi / 2, 0.0, 0.0, 0.1, 0.2, -0.1])
    for p in (policy, loaded):
        p.reset(scale=1.1, observation_delay=2, action_lag=8.0)
    for _ in range(5):
        np.testing.assert_array_equal(policy(obs), loaded(obs))


def test_load_policy_residual_false_is_the_base_alone(tmp_path):
    path = tmp_path / "hw.pt"
    hp.HardwarePolicy(random_net(2)).save(path)
    full, base = finger_rl.load_policy(path), finger_rl.load_policy(path, residual=False)
    alone = hp.HardwarePolicy.base_only()
    obs = np.array([0.5, 0.5, math.pi / 2 + 0.01, 0.01, 0.01, 0.1, 0.2, -0.1])
    for p in (full, base, alone):
        p.reset(scale=1.0, observation_delay=2, action_lag=8.0)
    differs = False
    for _ in range(5):
        a_full, a_base = full(obs), base(obs)
        np.testing.assert_array_equal(a_base, alone(obs))
        differs |= not np.array_equal(a_full, a_base)
    assert differs  # the trained residual is on by default


def test_a_bad_file_is_a_one_line_error(tmp_path):
    path = tmp_path / "hw.pt"
    hp.HardwarePolicy(random_net()).save(path)
    data = torch.load(path, weights_only=True)
    data["net"] = {"body.0.weight": torch.zeros(2, 2)}
    torch.save(data, path)
    with pytest.raises(CheckpointError, match="does not hold a usable hardware policy") as err:
        finger_rl.load_policy(path)
    assert "\n" not in str(err.value)
    junk = tmp_path / "junk.pt"
    junk.write_text("not a policy")
    with pytest.raises(CheckpointError) as err:
        hp.load(junk)
    assert "\n" not in str(err.value)
    with pytest.raises(CheckpointError, match="no hardware policy"):
        hp.from_data({"format": "something else"}, "x.pt")


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_residual_cannot_push_a_joint_out_at_an_edge(sign):
    """A residual at its full reach, either sign, from rest on the edges: with the edge rule the
    finger gets through the launch's first steps (a residual held at full reach for the whole
    episode still ends it later: the rule is local, not a guard); without it, out at step 1."""
    net = hp.ResidualNet()
    with torch.no_grad():
        net.body[-1].bias.fill_(sign * 10.0)  # tanh -> +-1: the full reach on every joint
    policy = hp.HardwarePolicy(net)
    policy.reset()
    _, actions, out = episode(policy, 5)
    assert not out and len(actions) == 5
    base = hp.HardwarePolicy.base_only()
    base.reset()
    _, base_actions, _ = episode(base, 5)
    if sign > 0:  # inward on every joint at rest: the residual acts, and would without the rule too
        assert np.abs(actions - base_actions).max() > 1e-3
        return
    # outward on every joint (at this reach every joint's acceleration too): the rule removes all of it
    np.testing.assert_array_equal(actions, base_actions)
    zone = hp.EDGE_ZONE
    try:
        hp.EDGE_ZONE = -1.0  # no joint is ever near an edge: no rule
        policy.reset()
        _, free, out_free = episode(policy, 5)
    finally:
        hp.EDGE_ZONE = zone
    assert out_free and len(free) == 1


def test_the_gate_opens_the_residual_only_in_the_start_window():
    """residual_gate: 1 through the first 30 ms + lag, a smooth fall over GATE_RAMP_S, then 0; a
    net with a nonzero output is the base alone from gate_end_steps on."""
    t = torch.tensor([0.0, 0.029, 0.030, 0.035, 0.040, 0.041, 0.5])
    g = hp.residual_gate(t, torch.zeros(7))[:, 0]
    torch.testing.assert_close(g[:3], torch.ones(3))
    assert 0 < g[3] < 1 and g[3] == pytest.approx(0.5)
    assert g[4] == 0 and g[5] == 0 and g[6] == 0
    assert hp.residual_gate(torch.tensor([0.045]), torch.tensor([20.0]))[0, 0] == 1.0
    assert hp.gate_end_steps(0.0) == 40 and hp.gate_end_steps(20.0) == 60
    net = random_net(3)
    x = torch.randn(6, hp.N_FEATURES)
    lag = hp.FEATURES.index("lag")
    x[:, lag] = 0.5  # 10 ms
    x[:, hp.FEATURES.index("time")] = torch.tensor([0.0, 0.02, 0.045, 0.05, 0.1, 0.9])
    out = net(x)
    assert out[:3].abs().min() > 0
    assert hp.gate_end_steps(10.0) == 50
    torch.testing.assert_close(out[3:], torch.zeros(3, 3), rtol=0, atol=0)  # exactly the base


def test_the_residual_is_scaled_into_the_reachable_torque_not_clipped_per_joint():
    base, lo, hi = np.array([[0.0, 0.0, 0.0]]), np.full((1, 3), -1.0), np.full((1, 3), 1.0)
    out = hp.reachable_fraction(base, np.array([[4.0, -1.0, 0.5]]), lo, hi)
    np.testing.assert_allclose(out, [[1.0, -0.25, 0.125]])  # one factor, the direction kept
    np.testing.assert_allclose(
        hp.reachable_fraction(base, np.array([[0.5, 0.2, 0.0]]), lo, hi), [[0.5, 0.2, 0.0]]
    )
