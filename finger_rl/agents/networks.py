"""The paper's networks (§2.2): the actor mu(i, s), the critic Q(i, s, a), and SAC's
tanh-Gaussian actor on the same trunk.

Module attribute names (norm, selector_branch, trunk, state_branch, action_branch, head,
action_scale) are the keys of every saved state_dict: the shipped policies and the C exporter
read them, so they do not change.

`network_input` is the one place where the finger scale is appended to the paper's 8 numbers
(observe_scale); training, load_policy and export all go through it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from finger_rl.model import finger as fg

OBS_DIM, SELECTOR_DIM, STATE_DIM, ACTION_DIM = 8, 2, 6, 3
INIT_RANGE = 0.05  # all initial weights uniform in [-0.05, 0.05]
LEAK = 0.3  # LeakyReLU slope
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SAC

# Affine observation normalisation (used when config.observation_norm): angles to about [-1, 1]
# over the joint range, velocities divided by 10 rad/s. Selector weights pass through.
_CENTER = np.concatenate([[0.0, 0.0], (fg.JOINT_LOWER + fg.JOINT_UPPER) / 2, np.zeros(3)])
_SPREAD = np.concatenate([[1.0, 1.0], (fg.JOINT_UPPER - fg.JOINT_LOWER) / 2, np.full(3, 10.0)])


def network_input(obs, scale, observe_scale: bool):
    """What the networks see: the env's observation, plus the finger scale if observe_scale.
    One observation (8,) with its scale, or a batch (N, 8) with one scale or N scales.

    An observation that already holds the scale (OBS_DIM + 1 columns, from an env built with its
    own observe_scale option) passes as it is: TrainConfig.env_kwargs() hands observe_scale to
    every env training builds (RL, demonstrations, evaluation), so there the scale is the env's
    9th number and this only appends it for envs built without the option."""
    obs = np.asarray(obs, dtype=float)
    if not observe_scale or obs.shape[-1] == OBS_DIM + 1:
        return obs
    column = np.broadcast_to(np.asarray(scale, dtype=float), obs.shape[:-1])[..., None]
    return np.concatenate([obs, column], axis=-1)


def mlp(sizes, out_act=None):
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.LeakyReLU(LEAK))
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


def uniform_init(module, bound=INIT_RANGE):
    for p in module.parameters():
        nn.init.uniform_(p, -bound, bound)


def _selector_branch():
    """i -> 8 -> 4 -> 4, with a LeakyReLU after its last layer too (before the concatenation)."""
    return nn.Sequential(mlp([SELECTOR_DIM, 8, 4, 4]), nn.LeakyReLU(LEAK))


class ObservationNorm(nn.Module):
    """extra: inputs appended after the paper's 8 (the finger scale, centred on 1, spread 0.2)."""

    def __init__(self, enabled: bool, extra: int = 0):
        super().__init__()
        self.enabled = enabled
        self.register_buffer(
            "center", torch.tensor(np.concatenate([_CENTER, np.ones(extra)]), dtype=torch.float32)
        )
        self.register_buffer(
            "spread", torch.tensor(np.concatenate([_SPREAD, np.full(extra, 0.2)]), dtype=torch.float32)
        )

    def forward(self, obs):
        return (obs - self.center) / self.spread if self.enabled else obs


class Actor(nn.Module):
    """mu(i, s): i -> 8 -> 4 -> 4; concat s -> 256 -> 256 -> 128 -> 32 -> 3, tanh.

    The output is the env action in [-1, 1] (times action_scale per joint); the env's x0.1
    makes it torque in N m. Hidden activations LeakyReLU(0.3)."""

    def __init__(self, observation_norm=False, action_scale=(1.0, 1.0, 1.0), extra_inputs=0):
        super().__init__()
        self.norm = ObservationNorm(observation_norm, extra_inputs)
        self.selector_branch = _selector_branch()
        self.trunk = mlp([4 + STATE_DIM + extra_inputs, 256, 256, 128, 32, ACTION_DIM], nn.Tanh())
        self.register_buffer("action_scale", torch.tensor(action_scale, dtype=torch.float32))
        uniform_init(self)

    def forward(self, obs):
        x = self.norm(obs)
        i, s = x[..., :SELECTOR_DIM], x[..., SELECTOR_DIM:]
        return self.trunk(torch.cat([self.selector_branch(i), s], dim=-1)) * self.action_scale


class SACActor(nn.Module):
    """i -> 8 -> 4 -> 4; concat s -> 256 -> 256 -> 128 -> 32 -> (mean 3, log-std 3).

    forward() is the deterministic action tanh(mean) x action_scale, so evaluation, cloning,
    load_policy and export treat it like the DDPG actor; sample() explores."""

    def __init__(
        self, observation_norm=False, action_scale=(1.0, 1.0, 1.0), init_log_std=-3.0, extra_inputs=0
    ):
        super().__init__()
        self.norm = ObservationNorm(observation_norm, extra_inputs)
        self.selector_branch = _selector_branch()
        self.trunk = mlp([4 + STATE_DIM + extra_inputs, 256, 256, 128, 32, 2 * ACTION_DIM])
        self.register_buffer("action_scale", torch.tensor(action_scale, dtype=torch.float32))
        uniform_init(self)
        with torch.no_grad():  # start narrow: std e^-3 ~ 5 % of each joint's range before tanh
            self.trunk[-1].bias[ACTION_DIM:] = init_log_std

    def _head(self, obs):
        x = self.norm(obs)
        i, s = x[..., :SELECTOR_DIM], x[..., SELECTOR_DIM:]
        out = self.trunk(torch.cat([self.selector_branch(i), s], dim=-1))
        mean, log_std = out[..., :ACTION_DIM], out[..., ACTION_DIM:]
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, obs):
        mean, _ = self._head(obs)
        return torch.tanh(mean) * self.action_scale

    def sample(self, obs):
        """A reparameterised sample and its log-probability (tanh change of variables)."""
        mean, log_std = self._head(obs)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        a = torch.tanh(u)
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - torch.log((1 - a.pow(2)).clamp_min(1e-6)).sum(-1)
        return a * self.action_scale, log_prob


class Critic(nn.Module):
    """Q(i, s, a): i -> 8 -> 4 -> 4, concat s -> 64 -> 64; a -> 64 -> 64; concat -> 256 -> 256 -> 256 -> 1."""

    def __init__(self, observation_norm=False, extra_inputs=0):
        super().__init__()
        self.norm = ObservationNorm(observation_norm, extra_inputs)
        self.selector_branch = _selector_branch()
        self.state_branch = nn.Sequential(mlp([4 + STATE_DIM + extra_inputs, 64, 64]), nn.LeakyReLU(LEAK))
        self.action_branch = nn.Sequential(mlp([ACTION_DIM, 64, 64]), nn.LeakyReLU(LEAK))
        self.head = mlp([128, 256, 256, 256, 1])

    def forward(self, obs, action):
        x = self.norm(obs)
        i, s = x[..., :SELECTOR_DIM], x[..., SELECTOR_DIM:]
        state = self.state_branch(torch.cat([self.selector_branch(i), s], dim=-1))
        return self.head(torch.cat([state, self.action_branch(action)], dim=-1)).squeeze(-1)


def make_actor(config) -> nn.Module:
    """A fresh actor of the config's algorithm and shape (for loading saved weights)."""
    extra = int(config.observe_scale)
    if config.algo == "sac":
        return SACActor(config.observation_norm, config.action_scale, config.sac.init_log_std, extra)
    return Actor(config.observation_norm, config.action_scale, extra)
