"""A learned state predictor for a finger whose encoder reports d steps late: from what the policy
observes and what it has sent, the finger's current state (docs/hardware.md, "The predictor policy").

    net = StatePredictor()
    x = predictor_inputs(obs, applied_history, delays, scales, disturbance, k, changes)  # (N, N_INPUTS)
    now = predict(net, obs, x, delays)     # (N, 8): the observations with the current state's angles

Its inputs, per finger: the observed angles (about the range's centre) and velocities (/ 10), the
last PENDING torques the told lag filter applied (units of 0.1 N m, newest first), d / 5, the scale
- 1, the base's disturbance estimate, the clock (saturated at 50 steps) and the observed velocity's
last three changes (/ 0.2). Its output: the current state's difference from the observed one,
angles x ANGLE_SCALE (100) and velocities x VELOCITY_SCALE (0.5), which predict() adds back. Where d = 0 the
observation is the state, and predict() returns it unchanged.

It is trained by regression on the env's true state (finger_rl.learn.predictor): nothing in it is
told the masses, the friction or gravity; it learns what the hardware draws it saw have in common.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from finger_rl.model import finger as fg
from finger_rl.tasks.env_checks import TORQUE_SCALE

PENDING = 5  # applied torques the predictor sees (the training draws' largest delay)
CHANGES = 3  # observed velocity changes it sees
HIDDEN = (256, 256)
N_INPUTS = 3 + 3 + 3 * PENDING + 1 + 1 + 3 + 1 + 3 * CHANGES
ANGLE_SCALE, VELOCITY_SCALE = 100.0, 0.5  # target = ((q - q_obs) * 100, (v - v_obs) * 0.5)
CLOCK_STEPS = 50
CENTER = (fg.JOINT_LOWER + fg.JOINT_UPPER) / 2


class StatePredictor(nn.Module):
    """N_INPUTS, standardised (x_shift, x_scale), -> HIDDEN (tanh) -> 6, times y_scale: the current
    state's scaled difference from the observed one (module docstring)."""

    def __init__(self, n_inputs=N_INPUTS, hidden=HIDDEN):
        super().__init__()
        sizes, layers = [int(n_inputs), *(int(h) for h in hidden), 6], []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(a, b), nn.Tanh()]
        self.body = nn.Sequential(*layers[:-1])
        self.n_inputs, self.hidden = sizes[0], tuple(sizes[1:-1])
        self.register_buffer("x_shift", torch.zeros(sizes[0]))
        self.register_buffer("x_scale", torch.ones(sizes[0]))
        self.register_buffer("y_scale", torch.ones(6))

    def forward(self, x):
        return self.body((x - self.x_shift) / self.x_scale) * self.y_scale


def frozen(net: StatePredictor) -> StatePredictor:
    """A copy of `net` whose weights are buffers, not parameters: the same state_dict and outputs,
    but no optimiser, gradient or soft update sees them (the predictor inside a residual net)."""
    out = copy.deepcopy(net)
    for module in out.modules():
        for name, p in list(module._parameters.items()):
            del module._parameters[name]
            module.register_buffer(name, p.detach())
    return out


def trainable(net: StatePredictor) -> StatePredictor:
    """A copy of `net` whose weights are parameters again (frozen's inverse)."""
    out = copy.deepcopy(net)
    for layer in out.body:
        if isinstance(layer, nn.Linear):
            for name in ("weight", "bias"):
                value = layer._buffers.pop(name, None)
                if value is not None:
                    layer.register_parameter(name, nn.Parameter(value.clone()))
    return out


class VelocityChanges:
    """The last CHANGES changes of the observed velocities of N fingers, newest first."""

    def __init__(self, n):
        self.previous = None
        self.changes = np.zeros((CHANGES, n, 3))

    def see(self, velocities):
        v = np.asarray(velocities, float)
        if self.previous is not None:
            self.changes = np.concatenate([(v - self.previous)[None], self.changes[:-1]])
        self.previous = v.copy()


def predictor_inputs(obs, applied_history, delays, scales, disturbance, k, changes) -> np.ndarray:
    """The predictor's input rows (N, N_INPUTS): obs (N, 8) as observed, applied_history (N, H, 3)
    the applied torques in N m (newest last, H >= PENDING), the told delays and scales (N,), the
    base's disturbance estimate (N, 3, units of 0.1 N m), the step count k and the VelocityChanges
    (after it has seen this step's observation)."""
    n = len(obs)
    recent = applied_history[:, ::-1][:, :PENDING].reshape(n, -1) / TORQUE_SCALE
    return np.concatenate(
        [
            obs[:, 2:5] - CENTER,
            obs[:, 5:8] / 10.0,
            recent,
            np.asarray(delays, float)[:, None] / 5.0,
            (np.asarray(scales, float) - 1.0)[:, None],
            disturbance,
            np.full((n, 1), min(k, CLOCK_STEPS) / CLOCK_STEPS),
            *[c / 0.2 for c in changes.changes],
        ],
        axis=1,
    )


def target_of(obs, q, v) -> np.ndarray:
    """The regression target (N, 6) of true angles q and velocities v against the observations."""
    return np.concatenate([(q - obs[:, 2:5]) * ANGLE_SCALE, (v - obs[:, 5:8]) * VELOCITY_SCALE], axis=1)


def predict(net, obs, x, delays) -> np.ndarray:
    """The observations (N, 8) with the predicted current angles and velocities (none where d = 0;
    where every d is 0 the net is not run)."""
    late = np.asarray(delays) > 0
    if not late.any():
        return np.array(obs, float)
    with torch.no_grad():
        y = net(torch.as_tensor(x, dtype=torch.float32)).numpy().astype(float)
    y *= late[:, None]
    out = np.array(obs, float)
    out[:, 2:5] += y[:, :3] / ANGLE_SCALE
    out[:, 5:8] += y[:, 3:] / VELOCITY_SCALE
    return out
