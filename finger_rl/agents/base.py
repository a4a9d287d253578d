"""What DDPG, TD3 and SAC share: the optimisers, the critic step, the actor step with the
critics frozen, the behaviour-cloning anchor and pre-training, the soft target update and the
checkpoint layout. Each algorithm (ddpg.py, td3.py, sac.py) builds its own networks and writes
its own update() on top.

Two savings, bit-identical to the plain version (tests/agents/test_ddpg_parts.py checks it against a
reference update): the critics' parameters do not require grad during the actor's forward and
backward pass (no gradient of theirs is ever used there), and every target network follows its
source in one foreach soft update.
"""

from __future__ import annotations

import contextlib

import numpy as np
import torch

from finger_rl.agents.networks import Critic


@contextlib.contextmanager
def frozen(modules):
    """Parameters of `modules` do not require grad inside the block (the actor's backward
    then computes no critic weight gradients, which the actor's optimiser would never use)."""
    params = [p for m in modules for p in m.parameters()]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


def soft_update(pairs, tau: float):
    """theta' <- tau theta + (1 - tau) theta' for every (target, source) module pair, as one
    foreach multiply and one foreach add over all their parameters."""
    targets = [t for target, _ in pairs for t in target.parameters()]
    sources = [s for _, source in pairs for s in source.parameters()]
    with torch.no_grad():
        torch._foreach_mul_(targets, 1.0 - tau)
        torch._foreach_add_(targets, sources, alpha=tau)


def as_tensors(batch):
    return tuple(torch.as_tensor(x, dtype=torch.float32) for x in batch)


class Agent:
    """The shared part of an off-policy actor-critic agent.

    Subclasses build their networks with _make_networks, write update(), and list their saved
    parts in STATE (each with state_dict / load_state_dict)."""

    ACTION_NOISE = True  # explore() adds the loop's OU noise to the deterministic action
    STATE = ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt")

    def _make_networks(self, make_actor, actor_target: bool, twin: bool):
        """The actor, one or two critics, their targets (copies of them) and the optimisers.
        Created in the order the paper's DDPG always had (actor, critic, actor target, critic
        target, then the second critic), so seeded runs keep their initial weights."""
        c = self.config
        extra = int(c.observe_scale)
        self.actor = make_actor()
        self.critic = Critic(c.observation_norm, extra)
        self.actor_target = make_actor() if actor_target else None
        self.critic_target = Critic(c.observation_norm, extra)
        self.critics, self.critic_pairs = [self.critic], [(self.critic_target, self.critic)]
        if twin:
            self.critic2, self.critic2_target = (
                Critic(c.observation_norm, extra),
                Critic(c.observation_norm, extra),
            )
            self.critics.append(self.critic2)
            self.critic_pairs.append((self.critic2_target, self.critic2))
        for target, source in self.critic_pairs + ([(self.actor_target, self.actor)] if actor_target else []):
            target.load_state_dict(source.state_dict())
        # fused Adam: the same algorithm, about 1.4x faster per update on CPU for these nets
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(
            [p for m in self.critics for p in m.parameters()], lr=c.critic_lr, fused=True
        )

    def __init__(self, config):
        self.config = config
        self.updates = 0

    # -- acting ---------------------------------------------------------------------------------------
    def act(self, obs) -> np.ndarray:
        """The deterministic policy mu(obs), an action in [-1, 1]^3 (one obs or a batch)."""
        with torch.no_grad():
            return self.actor(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).numpy().astype(float)

    def explore(self, obs, noise=None) -> np.ndarray:
        """The exploring action: mu(obs) plus `noise` (in action units), clipped to [-1, 1]."""
        action = self.act(obs)
        return np.clip(action if noise is None else action + noise, -1.0, 1.0)

    # -- the update's parts ---------------------------------------------------------------------------
    def _critic_step(self, loss) -> dict:
        self.critic_opt.zero_grad()
        loss.backward()
        self.critic_opt.step()
        return {"critic_loss": float(loss.detach())}

    def _actor_step(self, obs, demo_batch, info) -> dict:
        """One actor update on its objective, the critics frozen; its figures go into info."""
        with frozen(self.critics):
            loss, actor_info = self._actor_objective(obs, demo_batch)
            self.actor_opt.zero_grad()
            loss.backward()
        self.actor_opt.step()
        info.update(actor_loss=float(loss.detach()), **actor_info)
        return actor_info

    def _actor_objective(self, obs, demo_batch):
        """-Q(s, mu(s)), the deterministic policy gradient of DDPG and TD3, with the optional BC
        anchor (SAC has its own)."""
        q = self.critic(obs, self.actor(obs))
        return self._anchored(-q.mean(), q, demo_batch, {"q": float(q.detach().mean())})

    def _anchored(self, loss, q, demo_batch, info):
        """The actor loss with the optional BC anchor: q_weight loss/|Q| + bc.weight BC (TD3+BC:
        the Q term divided by its own scale, so both weights mean the same throughout training)."""
        c = self.config
        if c.bc.weight > 0 and demo_batch is not None:
            demo_obs, demo_action = as_tensors(demo_batch)
            bc_loss = self._bc_loss(demo_obs, demo_action)
            loss = c.q_weight * loss / q.abs().mean().detach().clamp_min(1e-6) + c.bc.weight * bc_loss
            info["bc_loss"] = float(bc_loss.detach())
        return loss, info

    def _target(self, next_q, reward, failure):
        """y = r + gamma Q'(s', a'), masked on failures if mask_failures (the paper has no mask)."""
        c = self.config
        if c.mask_failures:
            next_q = next_q * (1.0 - failure)
        return reward + c.gamma * next_q

    # -- behaviour cloning ----------------------------------------------------------------------------
    def _bc_loss(self, obs, action):
        """MSE on actions in units of each joint's action_scale, so the distal joint, whose torques
        are 20x smaller than the base joint's, weighs as much in the fit."""
        scale = self.actor.action_scale
        return (((self.actor(obs) - action) / scale) ** 2).mean()

    def behaviour_clone(
        self,
        demo_obs,
        demo_action,
        rng: np.random.Generator,
        updates: int,
        batch_size: int,
        lr: float,
        check_stop=None,
        select=None,
        select_every=0,
    ):
        """Supervised pre-training of the actor on demonstrations (MSE on actions). check_stop,
        if given, is called every 100 updates and may raise to abandon the clone. select, if
        given, is called as select(actor, updates done) every select_every updates and after the
        last (it may keep a copy of the actor; it must not change it)."""
        opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        obs_t = torch.as_tensor(demo_obs, dtype=torch.float32)
        act_t = torch.as_tensor(demo_action, dtype=torch.float32)
        loss = torch.zeros(())
        for k in range(updates):
            if check_stop is not None and k % 100 == 0:
                check_stop()
            idx = torch.as_tensor(rng.integers(0, len(obs_t), batch_size))
            if k == int(0.75 * updates):
                for group in opt.param_groups:
                    group["lr"] = lr * 0.1
            loss = self._bc_loss(obs_t[idx], act_t[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            if select is not None and select_every and (k + 1) % select_every == 0 and k + 1 < updates:
                select(self.actor, k + 1)
        if select is not None:
            select(self.actor, updates)
        self.set_actor(self.actor.state_dict())
        return float(loss.detach())

    def set_actor(self, state):
        """Load actor weights (and into the actor target, where the algorithm has one)."""
        self.actor.load_state_dict(state)
        if self.actor_target is not None:
            self.actor_target.load_state_dict(self.actor.state_dict())

    # -- checkpoints ----------------------------------------------------------------------------------
    def state_dict(self):
        return {**{name: getattr(self, name).state_dict() for name in self.STATE}, "updates": self.updates}

    def load_state_dict(self, state):
        for name in self.STATE:
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])
