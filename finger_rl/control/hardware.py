"""computed-torque-hw: computed torque for a finger with a delayed encoder, a lagging actuator and
a model it does not quite match; the engineered bar that learning on such fingers is measured
against (docs/hardware.md).

It knows what the hardware's data sheet gives: the observation delay d (steps), the actuator
lag tau (ms), the finger's scale and its passive joints. It does not know the masses, the
friction or the direction of gravity. Each step, in order:

1. a one-step disturbance estimate: the newest observation against the nominal model's
   prediction of it from the one before (the commands in between are known), the velocity
   residual turned into a joint torque through D(q) and low-passed (gain 0.3, 0.1 with delay or
   lag). It absorbs friction, unknown gravity and most of a mass error;
2. a Smith-style predictor: the nominal model (plus the disturbance) rolled from the observed
   state over the d torques applied since, to the state the next torque acts on;
3. the reference: the desired path softly clipped about 1 mrad inside the upper edge
   (controllers.braked_reference), faded in from the start over 30 ms + tau with a blend of zero
   slope, curvature and jerk at t = 0, so the lagging torque can follow it from rest;
4. computed torque on the predicted state (omega_n 150 rad/s), saturated in acceleration space
   within the torque the lag can reach this step;
5. an edge guard: where the predicted next state of any corner of the mass range
   [0.7, 1.3]^3 (and the nominal finger; in the first steps, before the estimate has seen
   gravity, also the finger under gravity turned by 90, 180 and -90 degrees) would leave the
   joint range, a small linear programme picks the reachable torque nearest (in acceleration)
   to the computed one that keeps every model inside (or, where none can, the least outside);
6. the exact inversion of the first-order lag: the command whose filtered torque is the chosen one.

The controller is stateful (its clock, the applied torques, the lag state, the estimate):
reset() with each env reset. It assumes no action_delay and no gravity compensation in the env.
"""

from __future__ import annotations

import itertools
import math
from collections import deque

import numpy as np
from scipy.optimize import linprog

from finger_rl.control.controllers import braked_reference
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim.actuator import lag_gain
from finger_rl.sim.variations import LAG_MAX_MS, OBSERVATION_DELAY_MAX
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE

MASS_RANGE = (0.7, 1.3)  # the factors the edge guard is robust to, per phalanx
CATCH_UP_S = 0.030  # the fade-in from rest, plus the lag's time constant
EDGE_MARGIN = 3e-7  # rad: the guard keeps the predicted next state this far inside the edges
# until the disturbance estimate has had this many steps, the guard also keeps the finger in range
# under gravity turned by each of these angles (rad), the direction being unknown
GRAVITY_UNKNOWN_STEPS = 15
GRAVITY_TURNS = (math.pi / 2, math.pi, -math.pi / 2)
_DT = tr.CONTROL_DT
_LP = {
    "method": "highs",
    "options": {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
}


def fade(t, duration):
    """(s, s', s'') of the fade-in blend at time t: 35x^4 - 84x^5 + 70x^6 - 20x^7 of x = t / T,
    0 with its first three derivatives at x = 0, 1 with its first three at x = 1."""
    if t >= duration:
        return 1.0, 0.0, 0.0
    x = max(t, 0.0) / duration
    s = x**4 * (35 - 84 * x + 70 * x**2 - 20 * x**3)
    ds = 140 * x**3 * (1 - x) ** 3 / duration
    dds = 420 * x**2 * (1 - x) ** 2 * (1 - 2 * x) / duration**2
    return s, ds, dds


def checked_delay(value) -> int:
    """A told observation delay: whole 1 ms steps in [0, OBSERVATION_DELAY_MAX], else a one-line error."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, np.integer))
        or not 0 <= value <= OBSERVATION_DELAY_MAX
    ):
        raise FingerRLError(
            f"observation_delay must be whole steps in [0, {OBSERVATION_DELAY_MAX}], got {value!r}"
        )
    return int(value)


def checked_lag(value) -> float:
    """A told actuator lag: ms in [0, LAG_MAX_MS], else a one-line error."""
    lag = (
        float(value)
        if isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
        else math.nan
    )
    if not 0 <= lag <= LAG_MAX_MS:
        raise FingerRLError(f"action_lag must be in [0, {LAG_MAX_MS:g}] ms, got {value!r}")
    return lag


class HardwareComputedTorqueController:
    """The computed-torque-hw controller (module docstring): obs (8,) in, action (3,) out.

    observation_delay (whole steps, 0-10) and action_lag (ms, 0-30) are what it assumes of the
    env; damping and stiffness its passive joints (preset names or three values); upper_margin
    (rad) how far inside the upper edge the reference stops; gain the disturbance estimate's
    (default 0.3, 0.1 with delay or lag)."""

    def __init__(
        self,
        selector="sinusoidal",
        scale=1.0,
        observation_delay=0,
        action_lag=0.0,
        damping="none",
        stiffness="none",
        omega_n=150.0,
        upper_margin=1e-3,
        gain=None,
        finger: fg.Finger | None = None,
    ):
        self.delay, self.lag_ms = checked_delay(observation_delay), checked_lag(action_lag)
        self.alpha = lag_gain(self.lag_ms)
        self.gain = (0.1 if (self.delay or self.lag_ms) else 0.3) if gain is None else float(gain)
        self.kp, self.kd = omega_n**2, 2.0 * omega_n
        self.upper_margin = float(upper_margin)
        self.damping = fg.passive_values(damping, "damping")
        self.stiffness = fg.passive_values(stiffness, "stiffness")
        base = fg.PAPER_FINGER if finger is None else finger
        self.nominal = dy.FingerDynamics(base.at_scale(scale), damping=self.damping, stiffness=self.stiffness)
        self.corners = [
            dy.FingerDynamics(base.at_scale(scale), mass_factors=m)
            for m in itertools.product(MASS_RANGE, repeat=3)
        ]
        self.selector = tr.selector_weights(selector)
        self.guard_calls = 0  # steps at which the edge guard's programme ran (for the bench)
        self.reset()

    def reset(self, selector=None, scale=None, variation=None):
        """Restart for a new episode: the clock, the torques applied, the lag state and the
        disturbance estimate; optionally a new selector and scale (a variation's scale: the
        controller takes nothing else of it, the masses and gravity being what it must not know)."""
        if selector is not None:
            self.selector = tr.selector_weights(selector)
        if variation is not None:
            scale = variation.scale
        if scale is not None:
            for d in (self.nominal, *self.corners):
                d.set_scale(scale)
        self._k = 0
        self._applied = np.zeros(3)  # the lag filter's state: the torque applied in the last step
        self._history = deque()  # applied torques of the steps the newest observation has not seen
        self._observed = None  # the newest observation (q, v) and the step it shows
        self._shown = -1
        self._start = None
        self._disturbance = np.zeros(3)
        self._updates = 0  # disturbance updates so far

    def __call__(self, obs):
        obs = np.asarray(obs, float)
        q, v = obs[2:5].copy(), obs[5:8].copy()
        k = self._k
        if self._start is None:
            self._start = q.copy()
        shown = max(k - self.delay, 0)  # the step whose state the observation holds
        if shown > self._shown:
            if self._observed is not None:
                self._update_disturbance(q, v)
            self._history_seen(shown)
            self._observed, self._shown = (q, v), shown
        q_hat, v_hat = self._predict(q, v)
        torque = self._choose(q_hat, v_hat, k * _DT)
        command = np.clip(self._applied + (torque - self._applied) / self.alpha, -TORQUE_SCALE, TORQUE_SCALE)
        self._before = self._applied.copy()
        self._applied = self._applied + self.alpha * (command - self._applied)
        if self.alpha == 1.0:
            self._applied = command
        self._history.append(self._applied.copy())
        self._k += 1
        return command / TORQUE_SCALE

    def follow(self, action):
        """The step's action (3,) in [-1, 1] as sent, when another controller drove it (this one
        only labelled the step): the lag state and the torque history take it in place of this
        controller's own command, so its next steps start from the state the finger is in."""
        u = np.clip(np.asarray(action, float), -1.0, 1.0) * TORQUE_SCALE
        self._applied = u if self.alpha == 1.0 else self._before + self.alpha * (u - self._before)
        self._history[-1] = self._applied.copy()

    # -- estimate and prediction --------------------------------------------------------------
    def _update_disturbance(self, q, v):
        """The newest observation against the nominal step from the one before it."""
        (q0, v0), applied = self._observed, self._history[0]
        _, v_pred = self.nominal.step(q0, v0, applied + self._disturbance)
        residual = self.nominal.mass_matrix(q0) @ (v - v_pred) / _DT
        self._disturbance = self._disturbance + self.gain * residual
        self._updates += 1

    def _history_seen(self, shown):
        """Drop the applied torques up to step `shown` (the observation has seen their effect)."""
        while len(self._history) > self._k - shown:
            self._history.popleft()

    def _predict(self, q, v):
        for applied in self._history:
            q, v = self.nominal.step(q, v, applied + self._disturbance)
        return q, v

    # -- the torque ---------------------------------------------------------------------------
    def _reference(self, t):
        qd, vd, ad = braked_reference(self.selector, t, (0.0, self.upper_margin))
        s, ds, dds = fade(t, CATCH_UP_S + self.lag_ms / 1000.0)
        gap = qd - self._start
        return self._start + s * gap, ds * gap + s * vd, dds * gap + 2 * ds * vd + s * ad

    def _choose(self, q, v, t):
        """The applied torque wanted for the step from the state (q, v) at time t: feedback on
        the reference at t, the feed-forward acceleration of the step's middle."""
        qr, vr, _ = self._reference(t)
        ar = self._reference(t + 0.5 * _DT)[2]
        a_ref = ar + self.kd * (vr - v) + self.kp * (qr - q)
        mass = self.nominal.mass_matrix(q)
        base = self.nominal.bias(q, v) + self.damping * v + self.stiffness * (q - fg.REST) - self._disturbance
        push = mass @ a_ref
        # what the lag lets the applied torque reach in one step
        lo = (1 - self.alpha) * self._applied - self.alpha * TORQUE_SCALE
        hi = (1 - self.alpha) * self._applied + self.alpha * TORQUE_SCALE
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(push > 0, (hi - base) / push, np.where(push < 0, (lo - base) / push, np.inf))
        alpha = float(np.clip(np.min(room), 0.0, 1.0))
        wanted = np.clip(base + alpha * push, lo, hi)
        return self._guard(q, v, wanted, lo, hi, mass)

    def _next_states(self, q, v):
        """For the nominal finger and each mass corner (and, until the disturbance estimate has
        seen GRAVITY_UNKNOWN_STEPS steps, the nominal finger under gravity turned by each of
        GRAVITY_TURNS, without the estimate): (c, G) with the next angles c + G u for an applied
        torque u (to second order in the step), in two groups: the mass corners, which the guard
        keeps in range first, and the turned gravity."""
        passive = -self.damping * v - self.stiffness * (q - fg.REST)
        groups = [[(d, q, self._disturbance) for d in (self.nominal, *self.corners)]]
        if self._updates < GRAVITY_UNKNOWN_STEPS:  # (the inertia terms do not depend on theta1)
            groups.append([(self.nominal, q - np.array([phi, 0.0, 0.0]), 0.0) for phi in GRAVITY_TURNS])
        out = []
        for group in groups:
            out.append([])
            for d, qm, disturbance in group:
                minv = np.linalg.inv(d.mass_matrix(qm))
                acc0 = minv @ (passive + disturbance - d.bias(qm, v))
                out[-1].append((q + _DT * v + 0.5 * _DT**2 * acc0, 0.5 * _DT**2 * minv))
        return out

    def _guard(self, q, v, wanted, lo, hi, mass):
        lower, upper = fg.JOINT_LOWER + EDGE_MARGIN, fg.JOINT_UPPER - EDGE_MARGIN
        groups = self._next_states(q, v)
        if all(
            np.all((c + g @ wanted >= lower) & (c + g @ wanted <= upper))
            for group in groups
            for c, g in group
        ):
            return wanted
        self.guard_calls += 1
        # variables x = (a, t, s_1, ..., s_G), a = u / 0.1 N m: |minv (u - wanted)| <= t
        # (acceleration space), and the next angles of group i's models inside the range up to the
        # slack s_i >= 0; each row scaled to a largest coefficient of 1 (the solver's tolerances are
        # absolute). First each group's least violation in turn (none where the range can be
        # kept), then the nearest torque.
        n = 6 + 3 * len(groups)
        minv = np.linalg.inv(mass) * TORQUE_SCALE
        rows = [np.zeros((3, n)), np.zeros((3, n))]
        rows[0][:, :3], rows[0][:, 3:6], rows[1][:, :3], rows[1][:, 3:6] = minv, -np.eye(3), -minv, -np.eye(3)
        b_ub = [minv @ wanted / TORQUE_SCALE, -(minv @ wanted) / TORQUE_SCALE]
        for i, group in enumerate(groups):
            for c, g in group:
                for sign, bound in ((1.0, upper - c), (-1.0, c - lower)):
                    row = np.zeros((3, n))
                    row[:, :3], row[:, 6 + 3 * i : 9 + 3 * i] = sign * g * TORQUE_SCALE, -np.eye(3)
                    rows.append(row)
                    b_ub.append(bound)
        a_ub, b_ub = np.vstack(rows), np.concatenate(b_ub)
        norm = np.max(np.abs(a_ub[:, :3]), axis=1)
        a_ub, b_ub = a_ub / norm[:, None], b_ub / norm
        bounds = [(lo[j] / TORQUE_SCALE, hi[j] / TORQUE_SCALE) for j in range(3)] + [(0, None)] * (n - 3)
        best = None
        for i in [*range(len(groups)), None]:  # the groups' slacks, then the distance t
            cost = np.zeros(n)
            cost[slice(3, 6) if i is None else slice(6 + 3 * i, 9 + 3 * i)] = 1.0
            result = linprog(cost, a_ub, b_ub, bounds=bounds, **_LP)
            if result.status != 0:
                break
            best = result.x
            if i is not None:
                bounds[6 + 3 * i : 9 + 3 * i] = [(0, x + 1e-12) for x in best[6 + 3 * i : 9 + 3 * i]]
        return wanted if best is None else np.clip(best[:3] * TORQUE_SCALE, lo, hi)
