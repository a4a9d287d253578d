"""DDPG as the paper describes it (§2.2, Algorithm 1): networks, replay with a failure quota,
Ornstein-Uhlenbeck exploration and the update. Reads top to bottom; the training loop that
drives it is finger_rl/train.py.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from finger_rl import finger as fg

OBS_DIM, SELECTOR_DIM, STATE_DIM, ACTION_DIM = 8, 2, 6, 3
INIT_RANGE = 0.05  # all initial weights uniform in [-0.05, 0.05]
LEAK = 0.3  # LeakyReLU slope

# Affine observation normalisation (used when config.observation_norm): angles to about [-1, 1]
# over the joint range, velocities divided by 10 rad/s. Selector weights pass through.
_CENTER = np.concatenate([[0.0, 0.0], (fg.JOINT_LOWER + fg.JOINT_UPPER) / 2, np.zeros(3)])
_SPREAD = np.concatenate([[1.0, 1.0], (fg.JOINT_UPPER - fg.JOINT_LOWER) / 2, np.full(3, 10.0)])


def _mlp(sizes, out_act=None):
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.LeakyReLU(LEAK))
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


def _uniform_init(module, bound=INIT_RANGE):
    for p in module.parameters():
        nn.init.uniform_(p, -bound, bound)


class ObservationNorm(nn.Module):
    """extra: inputs appended after the paper's 8 (the finger scale, centred on 1, spread 0.2)."""

    def __init__(self, enabled: bool, extra: int = 0):
        super().__init__()
        self.enabled = enabled
        self.register_buffer("center", torch.tensor(np.concatenate([_CENTER, np.ones(extra)]), dtype=torch.float32))
        self.register_buffer("spread", torch.tensor(np.concatenate([_SPREAD, np.full(extra, 0.2)]), dtype=torch.float32))

    def forward(self, obs):
        return (obs - self.center) / self.spread if self.enabled else obs


class Actor(nn.Module):
    """mu(i, s): i -> 8 -> 4 -> 4; concat s -> 256 -> 256 -> 128 -> 32 -> 3, tanh.

    The output is the env action in [-1, 1] (times action_scale per joint); the env's x0.1
    makes it torque in N m. Hidden activations LeakyReLU(0.3); a LeakyReLU also follows the
    selector branch's last layer before the concatenation."""

    def __init__(self, observation_norm=False, action_scale=(1.0, 1.0, 1.0), extra_inputs=0):
        super().__init__()
        self.norm = ObservationNorm(observation_norm, extra_inputs)
        self.selector_branch = nn.Sequential(_mlp([SELECTOR_DIM, 8, 4, 4]), nn.LeakyReLU(LEAK))
        self.trunk = _mlp([4 + STATE_DIM + extra_inputs, 256, 256, 128, 32, ACTION_DIM], nn.Tanh())
        self.register_buffer("action_scale", torch.tensor(action_scale, dtype=torch.float32))
        _uniform_init(self)

    def forward(self, obs):
        x = self.norm(obs)
        i, s = x[..., :SELECTOR_DIM], x[..., SELECTOR_DIM:]
        return self.trunk(torch.cat([self.selector_branch(i), s], dim=-1)) * self.action_scale


class Critic(nn.Module):
    """Q(i, s, a): i -> 8 -> 4 -> 4, concat s -> 64 -> 64; a -> 64 -> 64; concat -> 256 -> 256 -> 256 -> 1."""

    def __init__(self, observation_norm=False, extra_inputs=0):
        super().__init__()
        self.norm = ObservationNorm(observation_norm, extra_inputs)
        self.selector_branch = nn.Sequential(_mlp([SELECTOR_DIM, 8, 4, 4]), nn.LeakyReLU(LEAK))
        self.state_branch = nn.Sequential(_mlp([4 + STATE_DIM + extra_inputs, 64, 64]), nn.LeakyReLU(LEAK))
        self.action_branch = nn.Sequential(_mlp([ACTION_DIM, 64, 64]), nn.LeakyReLU(LEAK))
        self.head = _mlp([128, 256, 256, 256, 1])

    def forward(self, obs, action):
        x = self.norm(obs)
        i, s = x[..., :SELECTOR_DIM], x[..., SELECTOR_DIM:]
        state = self.state_branch(torch.cat([self.selector_branch(i), s], dim=-1))
        return self.head(torch.cat([state, self.action_branch(action)], dim=-1)).squeeze(-1)


class OUNoise:
    """Ornstein-Uhlenbeck: x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1)."""

    def __init__(self, rng: np.random.Generator, theta=0.15, sigma=0.2, dt=0.01, size=ACTION_DIM):
        self.rng, self.theta, self.sigma, self.dt = rng, theta, sigma, dt
        self.x = np.zeros(size)

    def reset(self):
        self.x = np.zeros_like(self.x)

    def __call__(self):
        self.x = self.x + self.theta * (0.0 - self.x) * self.dt + self.sigma * math.sqrt(self.dt) * self.rng.standard_normal(self.x.shape)
        return self.x


class ReplayBuffer:
    """Transitions (obs, action, reward, next_obs, failure) with a failure quota.

    Failures (transitions that ended with a joint out of range) live in their own ring of
    failure_cap x capacity (2e4 of 1e5 in the paper), the rest in a ring of the remainder, so the
    20 % cap holds on insertion. A minibatch draws round(failure_fraction x batch) failures (6 of
    32) and fills the rest with others. Fallback while fewer failures exist: every failure there
    is, once, and the rest from the others.
    """

    def __init__(self, capacity=100_000, failure_cap=0.2, obs_dim=OBS_DIM):
        self.fail_capacity = int(round(capacity * failure_cap))
        self.other_capacity = capacity - self.fail_capacity
        self.rings = {
            True: _Ring(self.fail_capacity, obs_dim),
            False: _Ring(self.other_capacity, obs_dim),
        }

    def __len__(self):
        return len(self.rings[True]) + len(self.rings[False])

    @property
    def failures(self):
        return len(self.rings[True])

    def add(self, obs, action, reward, next_obs, failure: bool):
        self.rings[bool(failure)].add(obs, action, reward, next_obs, float(failure))

    def sample(self, rng: np.random.Generator, batch_size: int, failure_fraction: float):
        fails, others = self.rings[True], self.rings[False]
        n_fail = min(int(round(failure_fraction * batch_size)), len(fails))
        n_other = batch_size - n_fail
        if len(others) == 0:
            n_fail, n_other = batch_size, 0
        parts = []
        if n_fail:
            replace = n_fail > len(fails)
            parts.append(fails.take(rng.choice(len(fails), n_fail, replace=replace)))
        if n_other:
            replace = n_other > len(others)
            parts.append(others.take(rng.choice(len(others), n_other, replace=replace)))
        return tuple(np.concatenate(cols) for cols in zip(*parts))

    def state_dict(self):
        return {str(k): r.state_dict() for k, r in self.rings.items()}

    def load_state_dict(self, state):
        for k, r in self.rings.items():
            r.load_state_dict(state[str(k)])


class _Ring:
    NAMES = ("obs", "action", "reward", "next_obs", "failure")

    def __init__(self, capacity, obs_dim=OBS_DIM):
        self.capacity = capacity
        self.FIELDS = tuple(zip(self.NAMES, (obs_dim, ACTION_DIM, None, obs_dim, None)))
        self.data = {name: np.zeros((capacity,) if dim is None else (capacity, dim)) for name, dim in self.FIELDS}
        self.size = 0
        self.pos = 0

    def __len__(self):
        return self.size

    def add(self, *values):
        if self.capacity == 0:
            return
        for (name, _), value in zip(self.FIELDS, values):
            self.data[name][self.pos] = value
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def take(self, idx):
        return tuple(self.data[name][idx] for name, _ in self.FIELDS)

    def state_dict(self):
        return {"size": self.size, "pos": self.pos, **{k: v[: self.size].copy() for k, v in self.data.items()}}

    def load_state_dict(self, state):
        self.size, self.pos = int(state["size"]), int(state["pos"])
        for k in self.data:
            self.data[k][: self.size] = state[k]


def soft_update(target: nn.Module, source: nn.Module, tau: float):
    """theta' <- tau theta + (1 - tau) theta'."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(1.0 - tau).add_(s, alpha=tau)


class DDPG:
    """The agent: actor, critic, their targets and optimisers, and Algorithm 1's update."""

    def __init__(self, config):
        self.config = c = config
        extra = int(c.observe_scale)
        self.actor = Actor(c.observation_norm, c.action_scale, extra)
        self.critic = Critic(c.observation_norm, extra)
        self.actor_target = Actor(c.observation_norm, c.action_scale, extra)
        self.critic_target = Critic(c.observation_norm, extra)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        # fused Adam: the same algorithm, about 1.4x faster per update on CPU for these nets
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=c.critic_lr, fused=True)
        self.updates = 0

    def act(self, obs) -> np.ndarray:
        """The deterministic policy mu(obs), an action in [-1, 1]^3."""
        with torch.no_grad():
            return self.actor(torch.as_tensor(np.asarray(obs), dtype=torch.float32)).numpy().astype(float)

    def explore(self, obs, noise) -> np.ndarray:
        """The exploring action: mu(obs) plus the loop's OU noise (already in action units)."""
        return np.clip(self.act(obs) + noise, -1.0, 1.0)

    def _actor_objective(self, obs, demo_batch):
        """The actor loss: -Q(s, mu(s)), or with a BC anchor q_weight -Q/|Q| + bc_weight BC."""
        q = self.critic(obs, self.actor(obs))
        return self._anchored(-q.mean(), q, demo_batch, {"q": float(q.detach().mean())})

    def _anchored(self, loss, q, demo_batch, info):
        """The actor loss with the optional BC anchor: q_weight loss/|Q| + bc_weight BC (TD3+BC:
        the Q term divided by its own scale, so both weights mean the same throughout training)."""
        c = self.config
        if c.bc_weight > 0 and demo_batch is not None:
            demo_obs, demo_action = (torch.as_tensor(x, dtype=torch.float32) for x in demo_batch)
            bc_loss = self._bc_loss(demo_obs, demo_action)
            loss = c.q_weight * loss / q.abs().mean().detach().clamp_min(1e-6) + c.bc_weight * bc_loss
            info["bc_loss"] = float(bc_loss.detach())
        return loss, info

    def _critic_step(self, critic_loss) -> dict:
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        return {"critic_loss": float(critic_loss.detach())}

    def _actor_step(self, obs, demo_batch, info):
        """One actor update on its objective; its figures go into info."""
        actor_loss, actor_info = self._actor_objective(obs, demo_batch)
        self.actor_opt.zero_grad()
        actor_loss.backward()
        self.actor_opt.step()
        info.update(actor_loss=float(actor_loss.detach()), **actor_info)
        return actor_info

    def update(self, batch, demo_batch=None, update_actor=True):
        """One critic and one actor update (Algorithm 1), then the soft target updates."""
        c = self.config
        obs, action, reward, next_obs, failure = (torch.as_tensor(x, dtype=torch.float32) for x in batch)
        # critic: y = r + gamma Q'(s', mu'(s')); the paper bootstraps failures too (no mask)
        with torch.no_grad():
            next_q = self.critic_target(next_obs, self.actor_target(next_obs))
            if c.mask_failures:
                next_q = next_q * (1.0 - failure)
            y = reward + c.gamma * next_q
        info = self._critic_step(((y - self.critic(obs, action)) ** 2).mean())
        if update_actor:
            # actor: maximise Q(s, mu(s)), plus an optional behaviour-cloning anchor
            self._actor_step(obs, demo_batch, info)
        soft_update(self.critic_target, self.critic, c.tau)
        soft_update(self.actor_target, self.actor, c.tau)
        self.updates += 1
        return info

    def _bc_loss(self, obs, action):
        """MSE on actions in units of each joint's action_scale, so the distal joint, whose torques
        are 20x smaller than the base joint's, weighs as much in the fit."""
        scale = self.actor.action_scale
        return (((self.actor(obs) - action) / scale) ** 2).mean()

    def behaviour_clone(self, demo_obs, demo_action, rng: np.random.Generator, updates: int, batch_size: int, lr: float,
                        check_stop=None, select=None, select_every=0):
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
        self.actor_target.load_state_dict(self.actor.state_dict())
        return float(loss.detach())

    def state_dict(self):
        return {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(), "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state):
        for key in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, key).load_state_dict(state[key])
        self.updates = int(state["updates"])
