"""A learned correction of the nominal Smith prediction, for a finger whose encoder reports d steps
late: from what the policy observes and what it has sent, the finger's current state (docs/hardware.md,
"The predictor policy").

    net = StatePredictor()
    x = predictor_inputs(obs, applied_history, delays, scales, estimate, k, changes, prior)  # (N, N_INPUTS)
    y = correction(net, x, delays)     # (N, 6): the current state's scaled difference from the prior

The prior is the nominal model rolled from the observed state over the d torques applied since
(hardware_policy.smith_roll, with the policy's disturbance estimate); the memory that runs it
(hardware_policy.PredictedMemory) low-passes the correction (CORRECTION_GAIN per step) and adds it
to the prior. Its inputs, per finger: the observed angles (about the range's centre) and velocities
(/ 10), the last PENDING torques the told lag filter applied (units of 0.1 N m, newest first), d / 5,
the scale - 1, the disturbance estimate, the clock (saturated at 50 steps), the observed velocity's
last three changes (/ 0.2) and the prior's difference from the observation (scaled as the output).
Its output: the current state's difference from the prior, angles x ANGLE_SCALE (100) and
velocities x VELOCITY_SCALE (0.5). Where d = 0 the observation is the state, and the correction 0.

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
N_INPUTS = 3 + 3 + 3 * PENDING + 1 + 1 + 3 + 1 + 3 * CHANGES + 6
ANGLE_SCALE, VELOCITY_SCALE = 100.0, 0.5  # target = ((q - q_obs) * 100, (v - v_obs) * 0.5)
CLOCK_STEPS = 50
CORRECTION_GAIN = 0.1  # per step: the correction's low-pass (a time constant of about 10 ms)
CENTER = (fg.JOINT_LOWER + fg.JOINT_UPPER) / 2


class StatePredictor(nn.Module):
    """N_INPUTS, standardised (x_shift, x_scale), -> HIDDEN (tanh) -> 6, times y_scale: the current
    state's scaled difference from the Smith prior (module docstring)."""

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


def predictor_inputs(obs, applied_history, delays, scales, estimate, k, changes, prior) -> np.ndarray:
    """The predictor's input rows (N, N_INPUTS): obs (N, 8) as observed, applied_history (N, H, 3)
    the applied torques in N m (newest last, H >= PENDING), the told delays and scales (N,), the
    disturbance estimate (N, 3, units of 0.1 N m), the step count k, the VelocityChanges (after it
    has seen this step's observation) and the prior's (q, v) (N, 3) each."""
    n = len(obs)
    recent = applied_history[:, ::-1][:, :PENDING].reshape(n, -1) / TORQUE_SCALE
    return np.concatenate(
        [
            obs[:, 2:5] - CENTER,
            obs[:, 5:8] / 10.0,
            recent,
            np.asarray(delays, float)[:, None] / 5.0,
            (np.asarray(scales, float) - 1.0)[:, None],
            estimate,
            np.full((n, 1), min(k, CLOCK_STEPS) / CLOCK_STEPS),
            *[c / 0.2 for c in changes.changes],
            target_of(obs, *prior),
        ],
        axis=1,
    )


def target_of(obs, q, v) -> np.ndarray:
    """The scaled difference (N, 6) of angles q and velocities v from the states obs (N, 8): the
    regression target of the true state against the prior."""
    return np.concatenate([(q - obs[:, 2:5]) * ANGLE_SCALE, (v - obs[:, 5:8]) * VELOCITY_SCALE], axis=1)


def correction(net, x, delays) -> np.ndarray:
    """The net's correction (N, 6) of the prior for input rows x (0 where d = 0; where every d is 0
    the net is not run)."""
    late = np.asarray(delays) > 0
    if not late.any():
        return np.zeros((len(x), 6))
    with torch.no_grad():
        y = net(torch.as_tensor(x, dtype=torch.float32)).numpy().astype(float)
    return y * late[:, None]


def corrected(prior, y) -> np.ndarray:
    """The states (N, 8) of the prior (N, 8) moved by a scaled correction y (N, 6)."""
    out = np.array(prior, float)
    out[:, 2:5] += y[:, :3] / ANGLE_SCALE
    out[:, 5:8] += y[:, 3:] / VELOCITY_SCALE
    return out
