"""The DDPG building blocks of finger_rl/agents/ddpg.py against the paper (§2.2, Algorithm 1)."""

import math

import numpy as np
import pytest
import torch

from finger_rl.agents.ddpg import DDPG, INIT_RANGE, Actor, Critic, OUNoise, ReplayBuffer, soft_update
from finger_rl.config import FAST, PAPER


def _linear_sizes(module):
    return [(m.in_features, m.out_features) for m in module.modules() if isinstance(m, torch.nn.Linear)]


def test_actor_architecture_and_init():
    actor = Actor()
    assert _linear_sizes(actor.selector_branch) == [(2, 8), (8, 4), (4, 4)]
    assert _linear_sizes(actor.trunk) == [(10, 256), (256, 256), (256, 128), (128, 32), (32, 3)]
    for p in actor.parameters():
        assert p.abs().max().item() <= INIT_RANGE
    out = actor(torch.randn(7, 8) * 10)
    assert out.shape == (7, 3) and out.abs().max().item() <= 1.0
    slopes = {m.negative_slope for m in actor.modules() if isinstance(m, torch.nn.LeakyReLU)}
    assert slopes == {0.3}


def test_critic_architecture():
    critic = Critic()
    assert _linear_sizes(critic.selector_branch) == [(2, 8), (8, 4), (4, 4)]
    assert _linear_sizes(critic.state_branch) == [(10, 64), (64, 64)]
    assert _linear_sizes(critic.action_branch) == [(3, 64), (64, 64)]
    assert _linear_sizes(critic.head) == [(128, 256), (256, 256), (256, 256), (256, 1)]
    assert critic(torch.randn(5, 8), torch.randn(5, 3)).shape == (5,)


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
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    before = [p.clone() for p in a.parameters()]
    soft_update(a, b, 0.25)
    for t, s, old in zip(a.parameters(), b.parameters(), before):
        torch.testing.assert_close(t, 0.25 * s + 0.75 * old)


def test_ou_noise_reverts_to_zero_mean():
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


@pytest.mark.parametrize("config", [PAPER, FAST])
def test_one_update_is_deterministic_under_a_seed(config):
    def run():
        torch.manual_seed(3)
        rng = np.random.default_rng(3)
        agent = DDPG(config)
        buf = ReplayBuffer(1000, 0.2)
        for i in range(300):
            obs = rng.normal(size=8)
            buf.add(obs, rng.uniform(-1, 1, 3), -rng.uniform(), obs + 0.01, i % 10 == 0)
        demo = (rng.normal(size=(32, 8)), rng.uniform(-0.1, 0.1, (32, 3)))
        stats = agent.update(buf.sample(rng, config.batch_size, config.failure_fraction), demo)
        return stats, [p.detach().clone() for p in agent.actor.parameters()]

    (s1, p1), (s2, p2) = run(), run()
    assert s1 == s2
    for a, b in zip(p1, p2):
        assert torch.equal(a, b)
