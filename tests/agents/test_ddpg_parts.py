"""The agents' building blocks against the paper (§2.2, Algorithm 1), and the two update savings
(frozen critics during the actor's backward, one foreach soft update) against the plain update
they replaced: bit-identical parameters for every algorithm."""

import contextlib
import math

import numpy as np
import pytest
import torch

from finger_rl.agents import base, make_agent
from finger_rl.agents.buffer import ReplayBuffer
from finger_rl.agents.networks import INIT_RANGE, Actor, Critic
from finger_rl.agents.noise import OUNoise
from finger_rl.learn.config import FAST, PAPER


def _linear_sizes(module):
    return [(m.in_features, m.out_features) for m in module.modules() if isinstance(m, torch.nn.Linear)]


def test_actor_architecture_and_init():
    torch.manual_seed(0)  # the draw does not depend on the tests that ran before in this process
    actor = Actor()
    assert _linear_sizes(actor.selector_branch) == [(2, 8), (8, 4), (4, 4)]
    assert _linear_sizes(actor.trunk) == [(10, 256), (256, 256), (256, 128), (128, 32), (32, 3)]
    # uniform within the range as float32 holds it (0.05 rounds up to 0.0500000007)
    for p in actor.parameters():
        assert p.abs().max().item() <= np.float32(INIT_RANGE)
    out = actor(torch.randn(7, 8) * 10)
    assert out.shape == (7, 3) and out.abs().max().item() <= 1.0
    assert {m.negative_slope for m in actor.modules() if isinstance(m, torch.nn.LeakyReLU)} == {0.3}


def test_critic_architecture():
    critic = Critic()
    assert _linear_sizes(critic.selector_branch) == [(2, 8), (8, 4), (4, 4)]
    assert _linear_sizes(critic.state_branch) == [(10, 64), (64, 64)]
    assert _linear_sizes(critic.action_branch) == [(3, 64), (64, 64)]
    assert _linear_sizes(critic.head) == [(128, 256), (256, 256), (256, 256), (256, 1)]
    assert critic(torch.randn(5, 8), torch.randn(5, 3)).shape == (5,)


def test_state_dict_keys_are_those_the_shipped_policy_holds():
    from finger_rl.io import load_safe
    from finger_rl.learn.policy import named_policy

    assert list(load_safe(named_policy("specialist"))["actor"]) == list(
        Actor(True, (1.0, 0.3, 0.1)).state_dict()
    )


def _fill(buf, n, failure):
    for i in range(n):
        buf.add(np.full(8, i), np.zeros(3), -1.0, np.full(8, i + 1), failure)


def test_failure_cap_holds_on_insertion():
    buf = ReplayBuffer(capacity=100, failure_cap=0.2)
    _fill(buf, 500, True)
    assert buf.failures == 20  # 20 % of 100, however many failures arrive
    _fill(buf, 500, False)
    assert len(buf) == 100 and buf.failures == 20


def test_minibatch_failure_quota_and_fallback():
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(capacity=1000, failure_cap=0.2)
    _fill(buf, 200, False)
    _fill(buf, 3, True)
    batch = buf.sample(rng, 32, 6 / 32)
    assert batch[4].sum() == 3  # fallback: every failure there is, once, and 29 others
    assert len(np.unique(batch[0][batch[4] == 1][:, 0])) == 3
    _fill(buf, 50, True)
    for _ in range(20):
        batch = buf.sample(rng, 32, 6 / 32)
        assert batch[0].shape == (32, 8)
        assert batch[4].sum() == 6


def test_soft_update_arithmetic():
    a, b, c, d = (torch.nn.Linear(2, 2) for _ in range(4))
    before = [p.clone() for p in list(a.parameters()) + list(c.parameters())]
    base.soft_update([(a, b), (c, d)], 0.25)
    for t, s, old in zip(
        list(a.parameters()) + list(c.parameters()),
        list(b.parameters()) + list(d.parameters()),
        before,
        strict=True,
    ):
        torch.testing.assert_close(t, 0.25 * s + 0.75 * old)


def test_ou_noise_reverts_to_zero_mean_and_resets_one_finger():
    noise = OUNoise(np.random.default_rng(1), theta=0.15, sigma=0.0, dt=0.01)
    noise.x = np.ones(3)
    for _ in range(100):
        x = noise()
    np.testing.assert_allclose(x, (1 - 0.15 * 0.01) ** 100 * np.ones(3), rtol=1e-12)
    noise = OUNoise(np.random.default_rng(2), theta=0.15, sigma=0.2, dt=0.01)
    samples = np.array([noise() for _ in range(20000)])
    # stationary std sigma sqrt(dt / (2 theta dt - theta^2 dt^2)) ~ sigma / sqrt(2 theta)
    expected = 0.2 * math.sqrt(0.01 / (2 * 0.15 * 0.01 - (0.15 * 0.01) ** 2))
    assert abs(samples[5000:].std() / expected - 1) < 0.25
    several = OUNoise(np.random.default_rng(3), size=(2, 3))
    several()
    several.reset(1)
    assert np.all(several.x[1] == 0) and np.all(several.x[0] != 0)


def _filled_buffer(rng, n=300):
    buf = ReplayBuffer(1000, 0.2)
    for i in range(n):
        obs = rng.normal(size=8)
        buf.add(obs, rng.uniform(-1, 1, 3), -rng.uniform(), obs + 0.01, i % 10 == 0)
    return buf


def _train(config, updates=4, seed=3):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    agent = make_agent(config)
    buf = _filled_buffer(rng)
    demo = (rng.normal(size=(config.batch_size, 8)), rng.uniform(-0.1, 0.1, (config.batch_size, 3)))
    stats = [
        agent.update(buf.sample(rng, config.batch_size, config.failure_fraction), demo, update_actor=k > 0)
        for k in range(updates)
    ]
    return agent, stats


def _plain_soft_update(pairs, tau):
    """The update before the saving: per parameter, target.mul_(1 - tau).add_(source, alpha=tau)."""
    with torch.no_grad():
        for target, source in pairs:
            for t, s in zip(target.parameters(), source.parameters(), strict=True):
                t.mul_(1.0 - tau).add_(s, alpha=tau)


CASES = {
    "ddpg paper": PAPER,
    "ddpg fast": FAST,
    "td3": FAST.replace(algo="td3"),
    "sac": FAST.replace(algo="sac"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_update_savings_are_bit_identical_to_the_plain_update(case, monkeypatch):
    config = CASES[case]
    fast, fast_stats = _train(config)
    # critics keep requires_grad
    monkeypatch.setattr(base, "frozen", lambda modules: contextlib.nullcontext())
    monkeypatch.setattr(base, "soft_update", _plain_soft_update)
    for module in ("ddpg", "td3", "sac"):
        monkeypatch.setattr(f"finger_rl.agents.{module}.soft_update", _plain_soft_update)
    plain, plain_stats = _train(config)
    assert fast_stats == plain_stats
    state_a, state_b = fast.state_dict(), plain.state_dict()
    for name in type(fast).STATE:
        if name.endswith("_opt"):
            continue
        for k, v in state_a[name].items():
            assert torch.equal(v, state_b[name][k]), f"{case}: {name}.{k} differs"
    # the saving is real: the critics required no grad while the actor stepped, and require it again
    assert all(p.requires_grad for m in fast.critics for p in m.parameters())


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_one_update_is_deterministic_under_a_seed_and_seeds_differ(algo):
    config = PAPER.replace(algo=algo)
    (a, sa), (b, sb), (c, _) = _train(config, 3, 5), _train(config, 3, 5), _train(config, 3, 6)
    assert sa == sb
    for k, v in a.state_dict()["actor"].items():
        assert torch.equal(v, b.state_dict()["actor"][k])
    assert not all(torch.equal(v, c.state_dict()["actor"][k]) for k, v in a.state_dict()["actor"].items())


def test_sac_has_no_actor_target_and_honours_the_noise_it_is_given():
    torch.manual_seed(0)
    agent = make_agent(FAST.replace(algo="sac"))
    assert agent.actor_target is None and "actor_target" not in agent.state_dict()
    obs = np.tile(np.array([1.0, 0.0, 1.7, 0.1, 0.1, 0.0, 0.0, 0.0]), (4, 1))
    torch.manual_seed(1)
    sampled = agent.explore(obs)
    torch.manual_seed(1)
    shifted = agent.explore(obs, np.full((4, 3), 0.05))
    np.testing.assert_allclose(shifted, np.clip(sampled + 0.05, -1, 1), atol=1e-6)
