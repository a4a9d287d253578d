"""TD3 (Fujimoto et al. 2018) on the paper's networks: twin critics (the target takes the
smaller), target-policy smoothing noise, and delayed actor and target updates. Buffer,
exploration noise, BC anchor and checkpoints are those every agent shares (base.py).
"""

from __future__ import annotations

import torch

from finger_rl.agents.base import Agent, as_tensors, soft_update
from finger_rl.agents.networks import Actor


class TD3(Agent):
    STATE = Agent.STATE + ("critic2", "critic2_target")

    def __init__(self, config):
        super().__init__(config)
        c = config
        self._make_networks(
            lambda: Actor(c.observation_norm, c.action_scale, int(c.observe_scale)),
            actor_target=True,
            twin=True,
        )

    def update(self, batch, demo_batch=None, update_actor=True):
        c, t = self.config, self.config.td3
        obs, action, reward, next_obs, failure = as_tensors(batch)
        scale = self.actor.action_scale
        with torch.no_grad():
            # target-policy smoothing: clipped Gaussian noise in the actor's output units
            noise = (torch.randn_like(action) * t.policy_noise).clamp(-t.noise_clip, t.noise_clip) * scale
            next_action = torch.maximum(torch.minimum(self.actor_target(next_obs) + noise, scale), -scale)
            y = self._target(
                torch.minimum(
                    self.critic_target(next_obs, next_action), self.critic2_target(next_obs, next_action)
                ),
                reward,
                failure,
            )
        info = self._critic_step(
            ((y - self.critic(obs, action)) ** 2).mean() + ((y - self.critic2(obs, action)) ** 2).mean()
        )
        self.updates += 1
        if self.updates % t.policy_delay == 0:  # delayed: the actor and all targets
            pairs = list(self.critic_pairs)
            if update_actor:
                self._actor_step(obs, demo_batch, info)
                pairs.append((self.actor_target, self.actor))
            soft_update(pairs, c.tau)
        return info
