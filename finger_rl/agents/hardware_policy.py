"""The hardware policy: a model-based base that knows the finger's told delay and lag, plus a
residual network, for a finger with a late encoder, a lagging actuator and a model it does not
quite match (docs/hardware.md, "The hardware policy").

    policy = finger_rl.load_policy("runs/hardware.pt")
    policy.reset(scale=1.0, observation_delay=3, action_lag=10.0)   # what the data sheet gives
    action = policy(obs)                                            # the env's 8 numbers -> 3 actions

It is never told the masses, the friction, the passive joints or the direction of gravity. It
keeps its own history: its clock, its last commands (the torques the lag filter has applied, which
it computes exactly from its own commands), the first observation (the start of the catch-up
reference) and a disturbance estimate. Each step, for N fingers at once (HardwareMemory):

1. the disturbance estimate of finger_rl.control.hardware (the newest observation against the
   nominal step from the one before, over the torque applied then; gain 0.3, 0.1 with delay or lag);
2. the Smith predictor: the nominal Table 1 model at the policy's scale (plus the estimate) rolled
   from the observed state over its own last d applied torques, to the state the next torque acts on;
3. the reference: the desired path of the observed weights, softly clipped 1 mrad inside the upper
   edge, faded in from the first observation over 30 ms + tau (control.hardware.fade);
4. computed torque on the predicted state (omega_n 150 rad/s), saturated in acceleration space
   within the torque the lag can reach this step: the base torque;
5. the residual network's output (FEATURES, below, standardised; tanh times RESIDUAL_SCALE of
   0.1 N m per joint, times residual_gate: 1 in the start window of 30 ms + tau, where
   computed-torque-hw's edge guard acts, faded to 0 over GATE_RAMP_S; past it the policy is its
   base exactly); where a joint's predicted angle, run ahead at its velocity for EDGE_LOOKAHEAD_S
   plus the lag, is within EDGE_ZONE of an edge, the residual's acceleration of that joint (through
   the nominal D(q)) may only point inward; the residual torque is then scaled by one factor
   (reachable_fraction) so that base plus residual is a torque the lag can reach this step;
6. the exact inversion of the lag: the command whose filtered torque is that one, in [-1, 1].

There is no edge guard (computed-torque-hw's linear programmes are kept out of the base, for speed):
keeping the finger inside the range at the start, where the model is wrong, is the residual's job. A network
with zero output is the base alone (`HardwarePolicy.base_only`).

The base above is BASES[0], "computed-torque-hw-unguarded" (the default, and the base of every
file without a "base" field). The other, "computed-torque" (ComputedTorqueMemory), is the shipped
generalist's base (finger_rl.agents.generalist_step.EpisodeMemory, base
"computed-torque+disturbance"): computed torque on the observed state with its disturbance
estimate, knowing nothing of the delay or the lag. Its residual (CT_FEATURES, CT_REACH) acts over
the whole episode (no gate) and is added to the base's command, held to the edge rule on the
observed state and scaled into [-1, 1] (ComputedTorqueMemory.command). The third,
"computed-torque-predicted" (PredictedMemory), runs that base on a prediction of the finger's
current state, the nominal model's Smith prior plus a learned correction of it
(finger_rl.agents.state_predictor, trained by finger_rl.learn.predictor), through the told lag's
exact inversion; its residual (PREDICTED_REACH) corrects the torque wanted.

The file holds only tensors and JSON-able metadata (FORMAT; io.load_safe reads it).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from finger_rl.agents import state_predictor as sp
from finger_rl.agents.generalist_step import EpisodeMemory, disturbance_update
from finger_rl.control.demonstrator import LAUNCH_S, UPPER_MARGIN_RAD, warped_reference
from finger_rl.control.hardware import CATCH_UP_S, checked_delay, checked_lag, fade
from finger_rl.errors import ActionError, CheckpointError, FingerRLError
from finger_rl.io import atomic_torch_save, first_line, load_safe
from finger_rl.model import finger as fg
from finger_rl.sim.actuator import lag_gain
from finger_rl.sim.chain import ChainBatch
from finger_rl.sim.variations import OBSERVATION_DELAY_MAX
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE, input_bounds

FORMAT = "finger_rl/hardware-policy-v2"
# a "computed-torque-predicted" file's "predictor" field: its state predictor corrects the Smith prior
PREDICTOR_KIND = "smith-corrected"
OMEGA_N = 150.0  # rad/s, the base's computed-torque bandwidth (computed-torque-hw's)
UPPER_MARGIN = 1e-3  # rad: the reference stops this far inside the upper edge
RESIDUAL_SCALE = (0.5, 0.2, 0.05)  # the residual's reach per joint, in units of 0.1 N m
GATE_RAMP_S = 0.010  # s: the residual fades out over this after the start window (residual_gate)
HIDDEN = (64, 64)
EDGE_ZONE = 2e-3  # rad: within this of an edge, the residual may only accelerate a joint inward
EDGE_LOOKAHEAD_S = 0.005  # s, plus the lag: how far ahead at its velocity a joint is held to the zone
FEATURES = (
    "w_s w_l theta1 theta2 theta3 theta_dot1 theta_dot2 theta_dot3 "
    "pred_theta1 pred_theta2 pred_theta3 pred_theta_dot1 pred_theta_dot2 pred_theta_dot3 "
    "err_theta1 err_theta2 err_theta3 err_theta_dot1 err_theta_dot2 err_theta_dot3 "
    "applied1 applied2 applied3 disturbance1 disturbance2 disturbance3 base1 base2 base3 "
    "above_lower1 above_lower2 above_lower3 below_upper1 below_upper2 below_upper3 "
    "delay lag scale time"
).split()
N_FEATURES = len(FEATURES)
BASES = ("computed-torque-hw-unguarded", "computed-torque", "computed-torque-predicted")
DEFAULT_BASE, CT_BASE, PREDICTED_BASE = BASES
CT_HISTORY = OBSERVATION_DELAY_MAX + 1  # the "computed-torque" base's residual sees its last commands
CT_FEATURES = (
    "w_s w_l theta1 theta2 theta3 theta_dot1 theta_dot2 theta_dot3 "
    + " ".join(f"command{k}_{j}" for k in range(1, CT_HISTORY + 1) for j in (1, 2, 3))
    + " applied1 applied2 applied3 base1 base2 base3 disturbance1 disturbance2 disturbance3 "
    "err_theta1 err_theta2 err_theta3 err_theta_dot1 err_theta_dot2 err_theta_dot3 "
    "delay lag scale time"
).split()
# the "computed-torque" residual's reach per joint (units of 0.1 N m, as the command): computed-torque-hw's
# command minus this base's reaches 2.3, 1.05 and 0.35 over hardware draws, 99.9 % of it within 2.1, 0.91
# and 0.27 (scripts/bench/hardware_ct_labels.py)
CT_REACH = (2.0, 1.2, 0.5)
# the "computed-torque-predicted" residual's reach (units of 0.1 N m): the default base's, gated to the
# same start window, a correction to the torque the base wants (docs/hardware.md, "The predictor policy")
PREDICTED_REACH = RESIDUAL_SCALE
# s: the "computed-torque" residual's clock input saturates here; past the start (the teacher's fade-in
# of 30 ms + the lag) the clock tells it nothing, and an episode's later times lie outside training's
CT_CLOCK_S = 0.1
_TIME, _LAG = FEATURES.index("time"), FEATURES.index("lag")
_CT_TIME, _CT_LAG = CT_FEATURES.index("time"), CT_FEATURES.index("lag")
_DT = tr.CONTROL_DT
_CENTER = (fg.JOINT_LOWER + fg.JOINT_UPPER) / 2


def residual_gate(time_s, lag_ms):
    """The residual's gate (torch tensors of N, out (N, 1)): 1 in the start window, the first
    CATCH_UP_S + lag (the catch-up reference's fade-in, where computed-torque-hw's edge guard acts),
    then 1 - (3x^2 - 2x^3) of x = (t - window) / GATE_RAMP_S, and 0 from GATE_RAMP_S after it on:
    past the start the policy is its base exactly."""
    x = ((time_s - (CATCH_UP_S + lag_ms / 1000.0)) / GATE_RAMP_S).clamp(0.0, 1.0)
    return (1.0 - x * x * (3.0 - 2.0 * x))[:, None]


def gate_end_steps(lag_ms) -> int:
    """The first step at which the gate is 0 for a lag of lag_ms."""
    return int(math.ceil(round((CATCH_UP_S + lag_ms / 1000.0 + GATE_RAMP_S) / _DT, 9)))


def checked_base(base) -> str:
    if base not in BASES:
        raise FingerRLError(f"unknown hardware policy base {base!r}; use one of {', '.join(BASES)}")
    return base


def features_of(base) -> list:
    """The network's input names for `base` (BASES)."""
    return list(FEATURES if checked_base(base) == DEFAULT_BASE else CT_FEATURES)


def reach_of(base) -> tuple:
    """The residual's default reach per joint for `base` (units of 0.1 N m)."""
    return {DEFAULT_BASE: RESIDUAL_SCALE, CT_BASE: CT_REACH, PREDICTED_BASE: PREDICTED_REACH}[
        checked_base(base)
    ]


class ResidualNet(nn.Module):
    """FEATURES, standardised ((x - x_shift) / x_scale, buffers set from the training data by
    standardise), -> HIDDEN (tanh) -> 3, tanh times action_scale (RESIDUAL_SCALE) times residual_gate
    of the rows' raw time and lag features: the residual torque in units of 0.1 N m. The last layer
    starts at zero, so an untrained net is the base alone. For base "computed-torque" its inputs are
    CT_FEATURES, its reach CT_REACH and it has no gate (1 throughout). For base
    "computed-torque-predicted" its inputs are CT_FEATURES, its reach PREDICTED_REACH, it is gated as
    the default base's (on CT_FEATURES' time and lag), and the net holds the learned state predictor
    its memory runs (`predictor`, a state_predictor.StatePredictor of `predictor_hidden`, its weights
    buffers (state_predictor.frozen): no optimiser or soft update of the residual's training sees
    them). A new net's predictor is random until trained (finger_rl.learn.predictor); its residual
    is zero."""

    def __init__(
        self, n_inputs=None, hidden=HIDDEN, action_scale=None, base=DEFAULT_BASE, predictor_hidden=sp.HIDDEN
    ):
        super().__init__()
        self.base = checked_base(base)
        self.predictor = None
        if self.base == PREDICTED_BASE:
            self.predictor = sp.frozen(sp.StatePredictor(hidden=predictor_hidden))
        n_inputs = len(features_of(base)) if n_inputs is None else n_inputs
        action_scale = reach_of(base) if action_scale is None else action_scale
        sizes = [int(n_inputs), *(int(h) for h in hidden), 3]
        layers = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(a, b), nn.Tanh()]
        self.body = nn.Sequential(*layers[:-1])
        nn.init.zeros_(self.body[-1].weight)
        nn.init.zeros_(self.body[-1].bias)
        self.n_inputs, self.hidden = sizes[0], tuple(sizes[1:-1])
        self.register_buffer("action_scale", torch.tensor(action_scale, dtype=torch.float32))
        self.register_buffer("x_shift", torch.zeros(sizes[0]))
        self.register_buffer("x_scale", torch.ones(sizes[0]))

    def standardise(self, x):
        """Set x_shift and x_scale to the mean and std of the rows x (a std below 1e-6: 1)."""
        x = torch.as_tensor(np.asarray(x), dtype=torch.float32)
        std = x.std(dim=0) if len(x) > 1 else torch.ones(x.shape[1])
        self.x_shift.copy_(x.mean(dim=0))
        self.x_scale.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)))

    def forward(self, x):
        out = torch.tanh(self.body((x - self.x_shift) / self.x_scale)) * self.action_scale
        if self.base == CT_BASE:
            return out
        time, lag = (_TIME, _LAG) if self.base == DEFAULT_BASE else (_CT_TIME, _CT_LAG)
        return out * residual_gate(x[:, time], x[:, lag] * 20.0)  # (the lag feature is lag / 20 ms)

    def copy_empty(self):
        """A new net of the same shape, reach and base (its weights fresh)."""
        hidden = sp.HIDDEN if self.predictor is None else self.predictor.hidden
        return ResidualNet(self.n_inputs, self.hidden, tuple(self.action_scale.tolist()), self.base, hidden)


class ToldMemory:
    """What every base's memory keeps of N fingers: the told scales, delays and lags (checked), the
    lag's step gains, the step count and the torque the told lag filter has applied from the
    commands sent (N m, exact: the filter is known)."""

    def __init__(self, scales, delays, lags):
        self.scales = np.atleast_1d(np.asarray(scales, float))
        n = self.scales.size
        self.delays = np.array([checked_delay(d) for d in np.broadcast_to(np.asarray(delays, object), (n,))])
        self.lags = np.array([checked_lag(x) for x in np.broadcast_to(np.asarray(lags, object), (n,))])
        self.alpha = np.array([lag_gain(x) for x in self.lags])
        self.k = 0
        self.applied = np.zeros((n, 3))  # N m: the lag filter's state after the last command

    @property
    def n(self) -> int:
        return self.scales.size

    def reach(self) -> tuple:
        """The torques (N, 3, N m) the told lag filter can apply this step, from its last state:
        (lowest, highest), those of commands -1 and +1."""
        a = self.alpha[:, None]
        return (1 - a) * self.applied - a * TORQUE_SCALE, (1 - a) * self.applied + a * TORQUE_SCALE

    def lagged(self, command) -> np.ndarray:
        """The torque (N, 3, N m) the told lag filter applies this step for `command` (N, 3) in
        [-1, 1], from the last committed state: the command itself without lag."""
        a = self.alpha[:, None]
        u = np.asarray(command, float) * TORQUE_SCALE
        return np.where(a < 1.0, self.applied + a * (u - self.applied), u)


def smith_roll(model, q, v, history, unseen, extra) -> tuple:
    """The Smith prediction (q, v), (N, 3) each: the model (a chain.ChainBatch) rolled from the
    observed (q, v) over each finger's last `unseen` (N,) torques of `history` (N, H, 3, N m,
    newest last), oldest first, each plus `extra` (N, 3, N m)."""
    rows = np.arange(len(q))
    for j in range(int(np.max(unseen, initial=0))):
        pending = (j < unseen)[:, None]
        u = history[rows, np.clip(-unseen + j, -history.shape[1], -1)]
        qn, vn = model.step(q, v, u + extra)
        q, v = np.where(pending, qn, q), np.where(pending, vn, v)
    return q, v


class HardwareMemory(ToldMemory):
    """The base and the history of N fingers (module docstring, steps 1-6), (N, ...) arrays.

    features(obs) computes steps 1-4 for the step's observations and returns the network's input
    rows; command(residual) takes the residual (N, 3, units of 0.1 N m) and returns the commands
    in [-1, 1], committing the step (its applied torques join the history)."""

    def __init__(self, scales, delays, lags):
        super().__init__(scales, delays, lags)
        n = self.n
        self.gain = np.where((self.delays > 0) | (self.lags > 0), 0.1, 0.3)
        self.fade_s = CATCH_UP_S + self.lags / 1000.0
        self.model = ChainBatch(self.scales)  # the nominal Table 1 fingers at the policy's sizes
        self.history = np.zeros((n, OBSERVATION_DELAY_MAX + 1, 3))  # applied torques, newest last
        self.disturbance = np.zeros((n, 3))  # N m
        self.previous_obs = None
        self.start = None
        self.weights = None  # the previous step's observed weights (the reference's rate)

    def features(self, obs) -> np.ndarray:
        obs = np.asarray(obs, float)
        q, v = obs[:, 2:5], obs[:, 5:8]
        k, d = self.k, self.delays
        if self.start is None:
            self.start = q.copy()
        rows = np.arange(self.n)
        if self.previous_obs is not None:  # step 1, where the observation shows a new state
            new = k - d >= 1
            if new.any():
                q0, v0 = self.previous_obs[:, 2:5], self.previous_obs[:, 5:8]
                u = self.history[rows, -1 - d]  # applied in the step the new observation shows
                _, v_pred = self.model.step(q0, v0, u + self.disturbance)
                residual = np.einsum("nij,nj->ni", self.model.mass_matrix(q0), v - v_pred) / _DT
                self.disturbance = np.where(
                    new[:, None], self.disturbance + self.gain[:, None] * residual, self.disturbance
                )
        # step 2: the torques applied since the observed state
        qh, vh = smith_roll(self.model, q, v, self.history, np.minimum(d, k), self.disturbance)
        qr, vr, ar = self._reference(obs[:, :2], k * _DT)  # step 3
        ar = self._reference(obs[:, :2], (k + 0.5) * _DT)[2]
        a_ref = ar + 2.0 * OMEGA_N * (vr - vh) + OMEGA_N**2 * (qr - qh)  # step 4
        mass = self.model.mass_matrix(qh)
        bias = self.model.bias(qh, vh) - self.disturbance
        push = np.einsum("nij,nj->ni", mass, a_ref)
        self.lo, self.hi = self.reach()
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(
                push > 0, (self.hi - bias) / push, np.where(push < 0, (self.lo - bias) / push, np.inf)
            )
        alpha = np.clip(room.min(axis=1, keepdims=True), 0.0, 1.0)
        self.base = np.clip(bias + alpha * push, self.lo, self.hi)
        # step 5's edge rule: where the nominal next angle is within EDGE_ZONE of an edge
        ahead = qh + (EDGE_LOOKAHEAD_S + self.lags[:, None] / 1000.0) * vh
        self.mass, self.near_lower, self.near_upper = (
            mass,
            ahead - fg.JOINT_LOWER < EDGE_ZONE,
            fg.JOINT_UPPER - ahead < EDGE_ZONE,
        )
        self.previous_obs = obs.copy()
        self.weights = obs[:, :2].copy()
        s = TORQUE_SCALE
        return np.concatenate(
            [
                obs[:, :2],
                q - _CENTER,
                v / 10.0,
                qh - _CENTER,
                vh / 10.0,
                100.0 * (qr - qh),
                (vr - vh) / 2.0,
                self.applied / s,
                self.disturbance / s,
                self.base / s,
                10.0 * (qh - fg.JOINT_LOWER),
                10.0 * (fg.JOINT_UPPER - qh),
                (d / 5.0)[:, None],
                (self.lags / 20.0)[:, None],
                (self.scales - 1.0)[:, None],
                np.full((self.n, 1), k * _DT),
            ],
            axis=1,
        )

    def _reference(self, weights, t):
        """The faded, braked reference (q, v, a), (N, 3) each, at time t, from the weights observed
        now and the previous step's (their rate)."""
        rate = (
            np.zeros_like(weights) if self.weights is None or self.k == 0 else (weights - self.weights) / _DT
        )
        mid = weights if self.weights is None or self.k == 0 else 0.5 * (weights + self.weights)
        qd, vd, ad = warped_reference(mid, rate, t, (0.0, 0.0, 0.0), UPPER_MARGIN, lower_margin=0.0)
        blend = np.array([fade(t, T) for T in self.fade_s])  # (N, 3): s, s', s''
        s, ds, dds = blend[:, :1], blend[:, 1:2], blend[:, 2:3]
        gap = qd - self.start
        return self.start + s * gap, ds * gap + s * vd, dds * gap + 2 * ds * vd + s * ad

    def command(self, residual) -> np.ndarray:
        """Steps 5-6 for the step whose features were computed last; commits it."""
        push = np.linalg.solve(self.mass, np.asarray(residual, float)[..., None] * TORQUE_SCALE)[..., 0]
        push = np.where(self.near_lower, np.maximum(push, 0.0), push)
        push = np.where(self.near_upper, np.minimum(push, 0.0), push)
        torque = self.base + reachable_fraction(
            self.base, np.einsum("nij,nj->ni", self.mass, push), self.lo, self.hi
        )
        torque = np.clip(torque, self.lo, self.hi)  # (rounding only)
        a = self.alpha[:, None]
        command = np.clip(self.applied + (torque - self.applied) / a, -TORQUE_SCALE, TORQUE_SCALE)
        return self.commit(command / TORQUE_SCALE)

    def label(self, commands, reach) -> np.ndarray:
        """The residual (N, 3), clipped to `reach`, that would make this step's command `commands`
        (a teacher's, in [-1, 1]): its torque after the lag minus the base's (before commit)."""
        applied = self.lagged(commands)
        return np.clip((applied - self.base) / TORQUE_SCALE, -np.asarray(reach), np.asarray(reach))

    def commit(self, command) -> np.ndarray:
        """Commit the step with the commands (N, 3) in [-1, 1] sent (the policy's, or a teacher's
        when the policy's memory follows it): the lag's applied torque joins the history."""
        command = np.clip(np.asarray(command, float), -1.0, 1.0)
        self.applied = self.lagged(command)
        self.history = np.concatenate([self.history[:, 1:], self.applied[:, None]], axis=1)
        self.k += 1
        return command


class ComputedTorqueMemory(ToldMemory):
    """Base "computed-torque" for N fingers, with HardwareMemory's interface (features, command,
    commit, label). The base is the shipped generalist's step code (generalist_step.EpisodeMemory,
    base "computed-torque+disturbance") with the demonstrator's reference (LAUNCH_S,
    UPPER_MARGIN_RAD; the shipped generalist's upper_margin is thinner at MCP): computed torque on
    the observed state plus its disturbance estimate, which takes the last command as the torque
    applied. The policy's own bookkeeping beside it: its last CT_HISTORY commands and the torque
    the told lag filter has applied from them. The command is base + residual, the residual held
    to the edge rule and scaled into [-1, 1] (command)."""

    edge_rule = True

    def __init__(self, scales, delays, lags):
        super().__init__(scales, delays, lags)
        self.inner = EpisodeMemory(self.scales, (LAUNCH_S, UPPER_MARGIN_RAD), "computed-torque+disturbance")
        self.commands = np.zeros((self.n, CT_HISTORY, 3))  # the last commands, in [-1, 1], newest first
        self.obs = None

    def features(self, obs, pending=None) -> np.ndarray:
        """The residual's input rows for the observations `obs` (N, 8), computing the base's command
        (self.base); `pending` (N, 3): a disturbance estimate kept by the caller instead of the
        base's own."""
        obs = np.asarray(obs, float)
        x = self.inner.inputs(obs, self.k, pending)
        self.base, self.obs = self.inner.base, obs.copy()  # the base's command (N, 3), action units
        q, v = obs[:, 2:5], obs[:, 5:8]
        return np.concatenate(
            [
                obs[:, :2],
                q - _CENTER,
                v / 10.0,
                self.commands.reshape(self.n, -1),
                self.applied / TORQUE_SCALE,
                self.base,
                self.inner.pending,
                100.0 * (x[:, 13:16] - q),
                (x[:, 16:19] - v) / 2.0,
                (self.delays / 5.0)[:, None],
                (self.lags / 20.0)[:, None],
                (self.scales - 1.0)[:, None],
                np.full((self.n, 1), min(self.k * _DT, CT_CLOCK_S)),
            ],
            axis=1,
        )

    def label(self, commands, reach) -> np.ndarray:
        """The residual (N, 3), clipped to `reach`, that makes this step's command `commands`."""
        r = np.asarray(reach)
        return np.clip(np.asarray(commands, float) - self.base, -r, r)

    def command(self, residual) -> np.ndarray:
        """base + residual: the residual first held to the edge rule on the observed state (where a
        joint's angle, run ahead at its velocity for EDGE_LOOKAHEAD_S plus the lag, is within
        EDGE_ZONE of an edge, its acceleration through the nominal D(q) may only point inward),
        then scaled by one factor into [-1, 1] about the clipped base (reachable_fraction), so that
        clipping cannot turn a joint's acceleration."""
        residual = np.asarray(residual, float)
        base = np.clip(self.base, -1.0, 1.0)
        if self.edge_rule:
            residual = reachable_fraction(base, self.edge_ruled(residual), -1.0, 1.0)
        return self.commit(base + residual)

    def edge_ruled(self, torque) -> np.ndarray:
        """A residual torque (N, 3) held to the edge rule on the state the base ran on (the
        observed one here, the predicted one in PredictedMemory): where a joint's angle, run ahead
        at its velocity for EDGE_LOOKAHEAD_S plus the lag, is within EDGE_ZONE of an edge, its
        acceleration through the nominal D(q) may only point inward."""
        q, v = self.obs[:, 2:5], self.obs[:, 5:8]
        ahead = q + (EDGE_LOOKAHEAD_S + self.lags[:, None] / 1000.0) * v
        mass = self.inner.model.mass_matrix(q)
        push = np.linalg.solve(mass, torque[..., None])[..., 0]
        push = np.where(ahead - fg.JOINT_LOWER < EDGE_ZONE, np.maximum(push, 0.0), push)
        push = np.where(fg.JOINT_UPPER - ahead < EDGE_ZONE, np.minimum(push, 0.0), push)
        return np.einsum("nij,nj->ni", mass, push)

    def commit(self, command) -> np.ndarray:
        command = np.clip(np.asarray(command, float), -1.0, 1.0)
        applied = self.lagged(command)
        self.inner.advance(self.obs, self.estimate_told(command, applied))
        self.applied = applied
        self.commands = np.concatenate([command[:, None], self.commands[:, :-1]], axis=1)
        self.k += 1
        return command

    def estimate_told(self, command, applied) -> np.ndarray:
        """What the base's disturbance estimate takes as the torque applied (action units): the
        command sent, as the shipped generalist's step does."""
        return command


class PredictedMemory(ComputedTorqueMemory):
    """Base "computed-torque-predicted": the "computed-torque" base (ComputedTorqueMemory: the shipped
    generalist's base and its reference) on a prediction of the finger's current state, through the
    told lag's exact inversion. Each step:

    1. the disturbance estimate (disturbance_update: the torque the nominal model does not explain,
       gain DISTURBANCE_GAIN), from the newest observation against the one before and the torque
       applied between them, d steps back: the base adds it to its command;
    2. the prior: the nominal model rolled from the observed state over the d torques applied
       since, each less the estimate (smith_roll); with `prior=False`, the observed state itself;
    3. with a predictor, its inputs (state_predictor.predictor_inputs, kept as `predictor_x`) and
       its correction of the prior, low-passed (state_predictor.CORRECTION_GAIN) and added to it
       (none where d = 0);
    4. the base's command on that state, taken as the torque it wants; its change from the torque
       applied now scaled by one factor into what the lag can reach this step (reachable_fraction);
    5. plus the residual (units of 0.1 N m), held to the edge rule on the predicted state
       (edge_ruled) and scaled by one factor into that reach;
    6. the command whose filtered torque is that one (the exact inversion, in [-1, 1]).

    Its history: the last CT_HISTORY commands (the residual's input) and applied torques (the
    prior's and the predictor's)."""

    def __init__(self, scales, delays, lags, predictor=None, prior=True):
        super().__init__(scales, delays, lags)
        self.predictor, self.use_prior = predictor, bool(prior)
        self.history = np.zeros((self.n, CT_HISTORY, 3))  # applied torques (N m), newest last
        self.changes = sp.VelocityChanges(self.n)
        self.estimate = np.zeros((self.n, 3))  # action units (disturbance_update's)
        self.raw_previous = None
        self.correction = np.zeros((self.n, 6))

    def features(self, obs) -> np.ndarray:
        obs = np.asarray(obs, float)
        rows, d, model = np.arange(self.n), self.delays, self.inner.model
        if self.raw_previous is not None:
            then = self.history[rows, -1 - d] / TORQUE_SCALE  # applied between the two observations
            update = disturbance_update(model, self.estimate, obs, self.raw_previous, then)
            self.estimate = np.where((self.k - d >= 1)[:, None], update, self.estimate)
        self.raw_previous = obs.copy()
        self.changes.see(obs[:, 5:8])
        q, v = obs[:, 2:5], obs[:, 5:8]
        if self.use_prior:
            unseen = np.minimum(d, self.k)
            q, v = smith_roll(model, q, v, self.history, unseen, -self.estimate * TORQUE_SCALE)
        self.prior_state = np.concatenate([obs[:, :2], q, v], axis=1)
        self.predictor_x = sp.predictor_inputs(
            obs, self.history, d, self.scales, self.estimate, self.k, self.changes, (q, v)
        )
        predicted = self.prior_state
        if self.predictor is not None:
            y = sp.correction(self.predictor, self.predictor_x, d)
            self.correction = self.correction + sp.CORRECTION_GAIN * (y - self.correction)
            predicted = sp.corrected(self.prior_state, self.correction)
        return super().features(predicted, self.estimate)

    def command(self, residual) -> np.ndarray:
        lo, hi = self.reach()
        want = np.clip(self.base, -1.0, 1.0) * TORQUE_SCALE
        target = np.clip(self.applied + reachable_fraction(self.applied, want - self.applied, lo, hi), lo, hi)
        extra = np.asarray(residual, float) * TORQUE_SCALE
        if self.edge_rule:
            extra = self.edge_ruled(extra)
        target = np.clip(target + reachable_fraction(target, extra, lo, hi), lo, hi)
        a = self.alpha[:, None]
        inverted = np.where(a < 1.0, self.applied + (target - self.applied) / a, target)
        return self.commit(np.clip(inverted / TORQUE_SCALE, -1.0, 1.0))

    def label(self, commands, reach) -> np.ndarray:
        raise FingerRLError(f"base {PREDICTED_BASE!r} has no teacher labels (finger_rl.learn.predictor)")

    def estimate_told(self, command, applied) -> np.ndarray:
        """The torque the told lag filter applied, in action units (the base's own estimate is not
        used: features passes the memory's)."""
        return applied / TORQUE_SCALE

    def commit(self, command) -> np.ndarray:
        command = super().commit(command)
        self.history = np.concatenate([self.history[:, 1:], self.applied[:, None]], axis=1)
        return command


def memory_of(base):
    """The memory class of `base` (BASES)."""
    return {DEFAULT_BASE: HardwareMemory, CT_BASE: ComputedTorqueMemory, PREDICTED_BASE: PredictedMemory}[
        checked_base(base)
    ]


def memory_for(net, scales, delays, lags, learned=True, prior=None):
    """A memory of net's base for N fingers; for base "computed-torque-predicted", running the net's
    predictor on its Smith prior (learned=False: neither, the learned part off, the base on the
    observed state; prior=True with learned=False: the prior alone)."""
    if net.base == PREDICTED_BASE:
        prior = learned if prior is None else prior
        return PredictedMemory(scales, delays, lags, net.predictor if learned else None, prior)
    return memory_of(net.base)(scales, delays, lags)


def reachable_fraction(base, torque, lo, hi) -> np.ndarray:
    """The residual torque (N, 3) scaled by the largest factor in [0, 1] that keeps base + it inside
    [lo, hi] on every joint (the base is inside): its direction, and so the sign of the acceleration
    the edge rule allowed, is kept, where clipping each joint alone could turn it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(torque > 0, (hi - base) / torque, np.where(torque < 0, (lo - base) / torque, np.inf))
    return np.clip(room.min(axis=1, keepdims=True), 0.0, 1.0) * torque


def residual_of(net, x) -> np.ndarray:
    """The network's residual (N, 3) for feature rows x (N, len(FEATURES)), numpy in and out."""
    with torch.no_grad():
        return net(torch.as_tensor(x, dtype=torch.float32)).numpy().astype(float)


class HardwarePolicy:
    """The hardware policy (module docstring): reset(scale=, observation_delay=, action_lag=) then
    one call per env step, obs (8,) -> action (3,) in [-1, 1]; batched(...) is the same for N
    fingers. residual=False gives the base alone: its learned parts off (the residual, and for base
    "computed-torque-predicted" the state predictor and its Smith prior too; with prior=True, the
    base on the Smith prior, the engineered part of the prediction alone)."""

    input_names = None  # it reads the env's observation
    told_hardware = True  # an evaluation tells it each finger's delay and lag (eval.robustness.Told)

    def __init__(
        self,
        net: ResidualNet | None = None,
        info: dict | None = None,
        source: str = "",
        residual=True,
        base=DEFAULT_BASE,
        prior=None,
    ):
        self.net = (net or ResidualNet(base=base)).eval()
        self.base = self.net.base
        if prior is not None and (self.base != PREDICTED_BASE or residual):
            raise FingerRLError(
                f"prior= is for base {PREDICTED_BASE!r} with residual=False (the base on the Smith prior "
                f"alone, or not), got base {self.base!r} with residual={residual!r}"
            )
        self.info, self.source, self.residual = dict(info or {}), source, bool(residual)
        self.prior = prior  # base "computed-torque-predicted" with residual=False: True runs the Smith prior
        self.reset()

    @property
    def config(self) -> dict:
        """The evaluation's view of the policy's finger (none of its keys: the paper's finger)."""
        return {}

    def trained_finger(self):
        """None: the paper's finger (a hardware policy is told its scale, not a finger file)."""
        return None

    @classmethod
    def base_only(cls, base=DEFAULT_BASE):
        return cls(residual=False, base=base)

    def reset(self, selector=None, scale=1.0, observation_delay=0, action_lag=0.0, variation=None):
        """A new episode of a finger of size `scale`, whose encoder is observation_delay whole steps
        late and whose actuator lags action_lag ms (selector: ignored, the policy reads the weights
        it observes; variation: an env variation's scale, delay and lag are taken from it)."""
        if variation is not None:
            scale = variation.scale
            observation_delay, action_lag = variation.observation_delay, variation.action_lag
        told = [scale], [observation_delay], [action_lag]
        self.memory = memory_for(self.net, *told, self.residual, self.prior)

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, float)
        if x.shape != (8,):
            raise ActionError(f"policy input must be one observation of shape (8,), got {x.shape}")
        return self.step(self.memory, x[None])[0]

    def step(self, memory, obs) -> np.ndarray:
        """One step of `memory`'s fingers: (N, 8) observations -> (N, 3) commands."""
        obs = np.asarray(obs, float)
        if not np.all(np.isfinite(obs)):
            raise ActionError("policy input holds NaN or inf")
        x = memory.features(np.clip(obs, *input_bounds(8)))
        residual = residual_of(self.net, x) if self.residual else np.zeros((memory.n, 3))
        return memory.command(residual)

    def batched(self, scales, observation_delay=0, action_lag=0.0):
        """A callable (N, 8) -> (N, 3) for N fingers of sizes `scales` with their delays and lags
        (one value or N each), its own history from its first call."""
        memory = memory_for(self.net, scales, observation_delay, action_lag, self.residual, self.prior)
        return lambda obs: self.step(memory, obs)

    def save(self, path, **info):
        """The policy file (module docstring), written atomically."""
        atomic_torch_save(
            path,
            {
                "format": FORMAT,
                "base": self.base,
                "features": features_of(self.base),
                "hidden": list(self.net.hidden),
                **(
                    {}
                    if self.net.predictor is None
                    else {"predictor": PREDICTOR_KIND, "predictor_hidden": list(self.net.predictor.hidden)}
                ),
                "action_scale": self.net.action_scale.tolist(),
                "net": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
                "info": {**self.info, **info},
            },
        )

    def __repr__(self):
        return f"HardwarePolicy({self.source!r}, residual={self.residual}, base={self.base!r})"


def is_hardware_data(data) -> bool:
    return isinstance(data, dict) and data.get("format") == FORMAT


def from_data(data, source="", residual=True) -> HardwarePolicy:
    """The policy of a loaded file's dict (residual=False: its base alone), or a one-line
    CheckpointError."""
    if not is_hardware_data(data):
        raise CheckpointError(f"{source} is no hardware policy file (format {FORMAT})")
    base = data.get("base", DEFAULT_BASE)
    if base not in BASES:
        raise CheckpointError(f"{source} has an unknown hardware policy base {base!r}")
    if base == PREDICTED_BASE and data.get("predictor") != PREDICTOR_KIND:
        raise CheckpointError(
            f"{source} holds a state predictor of an earlier kind (not {PREDICTOR_KIND!r}); "
            "retrain it: python -m finger_rl.learn.predictor"
        )
    try:
        features = features_of(base)
        if list(data["features"]) != features:
            raise ValueError("its features are not this version's")
        hidden = data.get("predictor_hidden", sp.HIDDEN)
        net = ResidualNet(len(features), data["hidden"], tuple(data["action_scale"]), base, hidden)
        net.load_state_dict(data["net"])
    except Exception as exc:
        raise CheckpointError(
            f"{source} does not hold a usable hardware policy ({type(exc).__name__}: {first_line(exc)})"
        ) from None
    return HardwarePolicy(net, data.get("info"), str(source), residual)


def load(path) -> HardwarePolicy:
    return from_data(load_safe(path), path)
