"""SAC (Haarnoja et al. 2018) on the paper's networks: the actor's trunk ends in a mean and a
log-std per joint (a tanh-squashed Gaussian, networks.SACActor), twin critics, and an entropy
temperature tuned to a target entropy of -3 (one per joint). No actor target: SAC's targets
sample the current policy.

Exploration samples the policy; the loop's OU noise is not added (ACTION_NOISE = False), but
explore(obs, noise) adds a noise it is given.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from finger_rl.agents.base import Agent, as_tensors, soft_update
from finger_rl.agents.networks import ACTION_DIM, SACActor


class SAC(Agent):
    ACTION_NOISE = False
    STATE = (
        "actor",
        "critic",
        "critic_target",
        "critic2",
        "critic2_target",
        "actor_opt",
        "critic_opt",
        "alpha_opt",
    )

    def __init__(self, config):
        super().__init__(config)
        c, s = config, config.sac
        self._make_networks(
            lambda: SACActor(c.observation_norm, c.action_scale, s.init_log_std, int(c.observe_scale)),
            actor_target=False,
            twin=True,
        )
        self.log_alpha = torch.tensor(math.log(s.alpha), requires_grad=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=s.alpha_lr)
        self.target_entropy = -float(ACTION_DIM)

    def explore(self, obs, noise=None) -> np.ndarray:
        with torch.no_grad():
            a, _ = self.actor.sample(torch.as_tensor(np.asarray(obs), dtype=torch.float32))
        a = a.numpy().astype(float)
        return np.clip(a if noise is None else a + noise, -1.0, 1.0)

    def _actor_objective(self, obs, demo_batch):
        alpha = self.log_alpha.exp().detach()
        a, log_prob = self.actor.sample(obs)
        q = torch.minimum(self.critic(obs, a), self.critic2(obs, a))
        info = {"q": float(q.detach().mean()), "alpha": float(alpha), "log_prob": log_prob.detach()}
        return self._anchored((alpha * log_prob - q).mean(), q, demo_batch, info)

    def update(self, batch, demo_batch=None, update_actor=True):
        c = self.config
        obs, action, reward, next_obs, failure = as_tensors(batch)
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_a, next_logp = self.actor.sample(next_obs)
            next_q = (
                torch.minimum(self.critic_target(next_obs, next_a), self.critic2_target(next_obs, next_a))
                - alpha * next_logp
            )
            y = self._target(next_q, reward, failure)
        info = self._critic_step(
            ((y - self.critic(obs, action)) ** 2).mean() + ((y - self.critic2(obs, action)) ** 2).mean()
        )
        if update_actor:
            self._actor_step(obs, demo_batch, info)
            log_prob = info.pop("log_prob")  # for the temperature, not a figure to report
            if c.sac.autotune:
                alpha_loss = -(self.log_alpha * (log_prob + self.target_entropy)).mean()
                self.alpha_opt.zero_grad()
                alpha_loss.backward()
                self.alpha_opt.step()
        soft_update(self.critic_pairs, c.tau)
        self.updates += 1
        return info

    def state_dict(self):
        return {**super().state_dict(), "log_alpha": self.log_alpha.detach().clone()}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
