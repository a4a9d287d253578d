"""DDPG as the paper describes it (§2.2, Algorithm 1): one critic, deterministic actor, OU
exploration (the loop's), soft targets. The networks are in networks.py, the buffer in
buffer.py, the noise in noise.py, the shared parts in base.py; the loop that drives it is
finger_rl/learn/loop.py.
"""

from __future__ import annotations

import torch

from finger_rl.agents.base import Agent, as_tensors, soft_update
from finger_rl.agents.networks import Actor


class DDPG(Agent):
    """Actor, critic, their targets and optimisers, and Algorithm 1's update."""

    def __init__(self, config):
        super().__init__(config)
        c = config
        self._make_networks(
            lambda: Actor(c.observation_norm, c.action_scale, int(c.observe_scale)),
            actor_target=True,
            twin=False,
        )
        self.target_pairs = self.critic_pairs + [(self.actor_target, self.actor)]

    def update(self, batch, demo_batch=None, update_actor=True):
        """One critic and one actor update (Algorithm 1), then the soft target updates."""
        obs, action, reward, next_obs, failure = as_tensors(batch)
        with torch.no_grad():  # y = r + gamma Q'(s', mu'(s')); the paper bootstraps failures too (no mask)
            y = self._target(self.critic_target(next_obs, self.actor_target(next_obs)), reward, failure)
        info = self._critic_step(((y - self.critic(obs, action)) ** 2).mean())
        if update_actor:  # maximise Q(s, mu(s)), plus an optional behaviour-cloning anchor
            self._actor_step(obs, demo_batch, info)
        soft_update(self.target_pairs, self.config.tau)
        self.updates += 1
        return info
