"""One step of the generalist policy in Python: what it computes from an observation and the
history it keeps itself (finger_rl.agents.generalist's docstring says why each input is there).

network_input builds the INPUTS rows from the observation, the size, the clock, the last action,
the reference (reference_features), the previous velocities and the disturbance estimate
(disturbance_update); base_action is a residual actor's base, and act calls the actor on the
rows. EpisodeMemory keeps that history for N fingers on arrays; FingerMemory is the same for one finger in
plain floats, a control loop's step. GeneralistPolicy, BatchedStudent and the imitation training
(finger_rl.agents.generalist, finger_rl.learn.imitation) all step through these, and the exports compute the
same (finger_rl.deploy).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from finger_rl.control.demonstrator import (
    LAUNCH_S,
    UPPER_MARGIN_RAD,
    computed_torque,
    warped_reference,
    warped_reference_1,
)
from finger_rl.sim.chain import ChainBatch
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE

DISTURBANCE_GAIN = 0.1  # per step: the estimate's low-pass time constant is about 10 ms


def reference_features(weights, previous_weights, step, launch=LAUNCH_S, margin=UPPER_MARGIN_RAD):
    """(N, 9): the reference (theta, theta_dot, theta_ddot) mid-step `step`, from the weights
    observed now, w(k+1), and at the previous step, w(k) (ignored at step 0), as
    finger_rl.control.demonstrator.stream_weights reads them from the stream."""
    w = np.atleast_2d(np.asarray(weights, float))
    if step == 0:
        mid, rate = w, np.zeros_like(w)
    else:
        lo = np.atleast_2d(np.asarray(previous_weights, float))
        mid, rate = 0.5 * (lo + w), (w - lo) / tr.CONTROL_DT
    return np.concatenate(warped_reference(mid, rate, (step + 0.5) * tr.CONTROL_DT, launch, margin), axis=1)


def network_input(
    obs, scale, step, previous_action, previous_obs, reference=(LAUNCH_S, UPPER_MARGIN_RAD), disturbance=None
) -> np.ndarray:
    """The INPUTS vector(s), (N, 28): the env's observation (N, 8), then size, clock, last action,
    the reference features, the previous observation's velocities (previous_obs None at the
    start: the current ones) and the disturbance estimate (None: zeros)."""
    obs = np.atleast_2d(np.asarray(obs, float))
    n = obs.shape[0]
    prev = obs if previous_obs is None else np.atleast_2d(np.asarray(previous_obs, float))
    dist = np.zeros((n, 3)) if disturbance is None else np.broadcast_to(disturbance, (n, 3))
    return np.concatenate(
        [
            obs,
            np.broadcast_to(np.asarray(scale, float).reshape(-1, 1), (n, 1)),
            np.full((n, 1), step * tr.CONTROL_DT),
            np.broadcast_to(previous_action, (n, 3)),
            reference_features(obs[:, :2], prev[:, :2], step, *reference),
            prev[:, 5:8],
            dist,
        ],
        axis=1,
    )


def disturbance_update(
    model, disturbance, obs, previous_obs, previous_action, gain=DISTURBANCE_GAIN
) -> np.ndarray:
    """The policy's estimate of the torque its nominal model does not explain (N, 3), in action
    units (torque / TORQUE_SCALE), after observing obs: the last applied action minus what the
    nominal Table 1 finger at the policy's size (model, a chain.ChainBatch) needs for the
    observed motion, M(q) (theta_dot - previous theta_dot) / 1 ms + C v + g, at the interval's
    midpoint; low-passed with `gain` per step. A stiffer, damped or heavier finger shows in it
    (the stiffness as k (theta - rest), nearly all of it on the physiological preset); at the
    start (previous_obs None) it is zero."""
    if previous_obs is None:
        return np.zeros_like(np.atleast_2d(np.asarray(obs, float))[:, 2:5])
    o, p = np.atleast_2d(np.asarray(obs, float)), np.atleast_2d(np.asarray(previous_obs, float))
    q, v = 0.5 * (o[:, 2:5] + p[:, 2:5]), 0.5 * (o[:, 5:8] + p[:, 5:8])
    accel = (o[:, 5:8] - p[:, 5:8]) / tr.CONTROL_DT
    needed = np.einsum("nij,nj->ni", model.mass_matrix(q), accel) + model.bias(q, v)
    residual = np.asarray(previous_action, float) - needed / TORQUE_SCALE
    return disturbance + gain * (residual - disturbance)


def act(actor, x) -> np.ndarray:
    """The actor on input rows x (N, >= its inputs): it reads the first actor.n_inputs. A stand-in
    that is no nn.Module (a deployment backend, finger_rl.deploy.torque_sources) takes the numpy
    rows whole and returns numpy: no torch round trip on a control loop's step."""
    if not isinstance(actor, nn.Module):
        return actor(np.asarray(x))
    n = actor.n_inputs
    with torch.no_grad():
        return actor(torch.as_tensor(np.asarray(x)[:, :n], dtype=torch.float32)).numpy().astype(float)


def base_action(model, x, base) -> np.ndarray:
    """A residual actor's base action (N, 3) for network inputs x (N, 28) on `model` (the nominal
    ChainBatch at the policy's sizes): computed_torque at q = x[2:5], v = x[5:8] for the reference
    x[13:22] with its default gains and limit, plus the disturbance estimate x[25:28] for base
    "computed-torque+disturbance". The exports compute the same (finger_rl.deploy.residual)."""
    x = np.asarray(x, float)
    action = computed_torque(model, x[:, 2:5], x[:, 5:8], (x[:, 13:16], x[:, 16:19], x[:, 19:22]))
    return action + x[:, 25:28] if base == "computed-torque+disturbance" else action


class EpisodeMemory:
    """What the policy keeps itself across the steps of an episode, for N fingers: its size,
    clock, last applied action, last observation and disturbance estimate (module docstring).
    inputs(obs, step) builds the step's INPUTS; advance(obs, applied) commits the step."""

    def __init__(self, scales, reference, base="none"):
        self.scales = np.atleast_1d(np.asarray(scales, float))
        self.reference, self.base_kind = reference, base
        self.residual = base != "none"
        self.model = ChainBatch(self.scales)  # the nominal Table 1 fingers at the policy's sizes
        self.previous = np.zeros((self.scales.size, 3))
        self.previous_obs = None
        self.disturbance = self.pending = np.zeros((self.scales.size, 3))
        self.base = np.zeros((self.scales.size, 3))

    def inputs(self, obs, step, pending=None):
        """The step's INPUTS rows; for a residual actor also the base action (self.base): the
        robust computed torque of finger_rl.control.demonstrator on the nominal model, from the observed
        state and the reference inputs (the nominal teacher's action, had it these sensors). A
        caller that keeps its own disturbance estimate passes it as `pending` (N, 3)."""
        if pending is None:
            pending = disturbance_update(self.model, self.disturbance, obs, self.previous_obs, self.previous)
        self.pending = pending
        x = network_input(
            obs, self.scales, step, self.previous, self.previous_obs, self.reference, self.pending
        )
        if self.residual:
            self.base = base_action(self.model, x, self.base_kind)
        return x

    def action(self, actor, x):
        """The policy's action for inputs x: the actor's, plus the base for a residual actor."""
        return np.clip(act(actor, x) + (self.base if self.residual else 0.0), -1.0, 1.0)

    def advance(self, obs, applied):
        self.previous, self.previous_obs = np.clip(applied, -1.0, 1.0), np.array(obs, float)
        self.disturbance = self.pending


class FingerMemory(EpisodeMemory):
    """EpisodeMemory for one finger (GeneralistPolicy's), in plain Python floats: the same input, to
    1e-12 (math.cos and math.tanh may differ from numpy's in the last bit), with a fraction of
    the (1, n) arrays' overhead, which was most of a 1 kHz control step's time. The formulas are
    the batch's own, in their single-finger forms: ChainBatch.mass_matrix_1 and bias_1,
    demonstrator.warped_reference_1. Same interface and shapes as EpisodeMemory with N = 1."""

    def __init__(self, scale, reference, base="none"):
        super().__init__([scale], reference, base)
        self.scale, self.previous_1, self.disturbance_1 = float(scale), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

    def inputs(self, obs, step):
        o = obs[0].tolist()
        p = o if self.previous_obs is None else self.previous_obs
        self.pending_1 = self._disturbance(o, p) if self.previous_obs is not None else (0.0, 0.0, 0.0)
        if step == 0:
            mid, rate = o[:2], (0.0, 0.0)
        else:
            mid, rate = (
                [0.5 * (lo + w) for lo, w in zip(p[:2], o[:2], strict=True)],
                [(w - lo) / tr.CONTROL_DT for lo, w in zip(p[:2], o[:2], strict=True)],
            )
        q, v, a = warped_reference_1(mid, rate, (step + 0.5) * tr.CONTROL_DT, *self.reference)
        x = np.array(
            [o + [self.scale, step * tr.CONTROL_DT, *self.previous_1, *q, *v, *a, *p[5:8], *self.pending_1]]
        )
        if self.residual:
            self.base = base_action(self.model, x, self.base_kind)
        return x

    def _disturbance(self, o, p, gain=DISTURBANCE_GAIN):
        """disturbance_update for this finger, in floats (same formula; see its docstring)."""
        q = [0.5 * (a + b) for a, b in zip(o[2:5], p[2:5], strict=True)]
        v = [0.5 * (a + b) for a, b in zip(o[5:8], p[5:8], strict=True)]
        accel = [(a - b) / tr.CONTROL_DT for a, b in zip(o[5:8], p[5:8], strict=True)]
        rows, bias = self.model.mass_matrix_1(q), self.model.bias_1(q, v)
        needed = [
            m[0] * accel[0] + m[1] * accel[1] + m[2] * accel[2] + b for m, b in zip(rows, bias, strict=True)
        ]
        return tuple(
            d + gain * ((u - n / TORQUE_SCALE) - d)
            for d, u, n in zip(self.disturbance_1, self.previous_1, needed, strict=True)
        )

    def advance(self, obs, applied):
        a = np.minimum(np.maximum(applied, -1.0), 1.0)  # np.clip's, without its overhead
        self.previous, self.previous_1, self.previous_obs = a, tuple(a[0].tolist()), obs[0].tolist()
        self.disturbance_1 = self.pending_1
        self.disturbance = self.pending = np.array([self.pending_1])
