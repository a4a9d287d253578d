"""The model-based reference: computed torque (inverse dynamics by RNEA) plus PD feedback.

It acts through the env's public step like any policy: an observation in, an action in [-1, 1]
out. It keeps its own clock (one call per step), so call reset() with each env reset.

Both paths end exactly on the upper edge of all three joint ranges, the linear one still moving
at pi/2 rad/s (SPEC §4). Tracked exactly, the finger grazes the edge and "fails" in the last
steps. So the reference is the desired path pulled smoothly inside the edge,

    theta_ref = U - m - softplus_beta(U - m - theta_d),

which equals theta_d away from the edge and brakes to rest m + ln2/beta below it; its
derivatives follow by the chain rule. The start, on the lower edge, is treated the same way.

A selector stream is followed as finger_rl.tasks.trajectory defines it: the weights interpolated
linearly between the steps, and the reference's velocity and acceleration those of the blended
angle, the weights' own change included (theta_d' = w' theta + w theta'). A step stream's jump
is then a 1 ms spike in the velocity reference; the torque limit bounds what it does.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE

# braked_reference at the middle of each control step, per (selector, margin, beta): computed once,
# and shared by the controllers that follow it (a selector's demonstrations at several noise
# levels and sizes, the DAgger rounds); the most recent SHARED_REFERENCES of them are kept
SHARED_REFERENCES = 16
_shared = {}
_shared_lock = threading.Lock()


def step_references(selector, margin, beta):
    """(references (EPISODE_STEPS, 3, 3), computed (EPISODE_STEPS,) bool) for these settings:
    row k is braked_reference at (k + 0.5) CONTROL_DT once computed[k] (ComputedTorqueController)."""
    key = (np.shape(selector), np.asarray(selector, float).tobytes(), _margin_key(margin), float(beta))
    with _shared_lock:
        table = _shared.pop(key, None) or (
            np.zeros((tr.EPISODE_STEPS, 3, 3)),
            np.zeros(tr.EPISODE_STEPS, bool),
        )
        _shared[key] = table  # the most recent last
        while len(_shared) > SHARED_REFERENCES:
            del _shared[next(iter(_shared))]
    return table


def _margin_key(margin) -> tuple:
    return tuple(np.atleast_1d(np.asarray(margin, float)).tolist())


def _frozen(weights):
    """A read-only copy of selector weights: a controller's reference table is keyed by them."""
    weights = np.array(weights, float)
    weights.setflags(write=False)
    return weights


def _softplus(x, beta):
    return np.logaddexp(0.0, beta * x) / beta


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def softplus_1(x, beta):
    """_softplus of a float, in math: np.logaddexp(0, y)'s own branches, so the two agree bit for bit."""
    y = beta * x
    if y == 0.0:
        return math.log(2.0) / beta
    return (math.log1p(math.exp(y)) if y < 0 else y + math.log1p(math.exp(-y))) / beta


def sigmoid_1(x):
    """_sigmoid of a float, in math (math.tanh may differ from np.tanh in the last bit)."""
    return 0.5 * (1.0 + math.tanh(0.5 * x))


def braked_reference(selector, t, margin=1e-3, beta=2000.0):
    """The desired joint path pulled inside both edges: (theta, theta_dot, theta_ddot).

    margin is one number for both edges or a pair (lower, upper), in rad.

    theta_ref = L + m + sp(U - L - 2m - sp(U - m - theta_d)) ... is more than needed; the two
    edges are far apart (>= pi/2), so the soft clips are applied one after the other."""
    q, v, a = tr.desired_joints(selector, t)
    lower, upper = np.broadcast_to(np.asarray(margin, float), (2,))
    for edge, sign in ((fg.JOINT_UPPER - upper, 1.0), (fg.JOINT_LOWER + lower, -1.0)):
        q, v, a = brake(q, v, a, edge, sign, beta)
    return q, v, a


def brake(q, v, a, edge, sign, beta, sigmoid=_sigmoid, softplus=_softplus):
    """(q, v, a) softly clipped at `edge`, v and a by its slope: sign 1 below an upper edge,
    q <- edge - sp(edge - q); sign -1 above a lower one, q <- edge + sp(q - edge). Arrays, or
    one joint's floats with sigmoid_1 and softplus_1 (finger_rl.control.demonstrator)."""
    gap = sign * (edge - q)
    s = sigmoid(beta * gap)  # d softplus / dx
    q = edge - sign * softplus(gap, beta)
    a = s * a - beta * s * (1.0 - s) * v * v * sign
    v = s * v
    return q, v, a


class ComputedTorqueController:
    """tau = RNEA(theta, theta_dot, a_ref), a_ref = theta_ddot_ref + Kd e_dot + Kp e, within 0.1 N m.

    Gains are in acceleration units (1/s^2, 1/s): omega_n = 150 rad/s, critically damped.
    Its model is the finger it is told: scale, mass and inertia factors, damping and stiffness
    (defaults the nominal finger). For the true finger of a randomised env episode, call
    `reset(selector=env.selector, variation=env.variation)` after env.reset(). It acts on the
    observation it is given, noisy or delayed as that may be. The reference at each step of its
    clock is computed once per (selector, margin, beta) and shared by the controllers with those
    settings (step_references), so it keeps its selector as a read-only copy.
    """

    def __init__(
        self,
        selector="sinusoidal",
        scale=1.0,
        finger: fg.Finger | None = None,
        inertia=None,
        omega_n: float = 150.0,
        margin=1e-3,
        beta: float = 2000.0,
        torque_limit=fg.EFFORT_LIMIT,
        damping="none",
        stiffness="none",
        mass_factors=1.0,
        inertia_factors=1.0,
    ):
        base = fg.PAPER_FINGER if finger is None else finger
        self.dynamics = dy.FingerDynamics(
            base.at_scale(scale), inertia, mass_factors=mass_factors, inertia_factors=inertia_factors
        )
        # the joints' passive torque -b v - k (q - rest), which the controller cancels
        self.damping, self.stiffness = (
            fg.passive_values(damping, "damping"),
            fg.passive_values(stiffness, "stiffness"),
        )
        self.selector = tr.selector_weights(selector)
        self.kp, self.kd = omega_n**2, 2.0 * omega_n
        self.margin, self.beta = margin, beta
        self.limit = np.broadcast_to(np.asarray(torque_limit, float), (3,)).copy()  # N m per joint
        self._k = 0
        self._settings = (None, None, None, None)  # what _reference's table is for

    @property
    def selector(self):
        """The selector weights (w_s, w_l) or stream, read-only: assigning one keeps a copy."""
        return self._selector

    @selector.setter
    def selector(self, weights):
        self._selector = _frozen(weights)

    def reset(self, selector=None, scale=None, variation=None):
        """Restart the clock; optionally a new selector, scale, or the whole finger of a
        finger_rl.sim.variations.Variation (scale, mass and inertia factors, damping, stiffness)."""
        if selector is not None:
            self.selector = tr.selector_weights(selector)
        if variation is not None:
            self.dynamics.set_scale(variation.scale)
            self.dynamics.set_factors(variation.mass_factors, variation.inertia_factors)
            self.damping, self.stiffness = (
                np.array(variation.damping, float),
                np.array(variation.stiffness, float),
            )
        if scale is not None:
            self.dynamics.set_scale(scale)
        self._k = 0

    def torque(self, q, v, t, reference=None):
        """The torque (N m) at state (q, v) and time t; reference: braked_reference at t, if known."""
        qr, vr, ar = (
            braked_reference(self.selector, t, self.margin, self.beta) if reference is None else reference
        )
        a_ref = ar + self.kd * (vr - v) + self.kp * (qr - q)
        # Saturate in acceleration space: tau(alpha) = bias + alpha D a_ref, with the largest
        # alpha in [0, 1] that keeps every joint within 0.1 N m. Clipping each torque instead
        # would break the coupling terms and throw the light distal joints out of range.
        bias = self.dynamics.bias(q, v) + self.damping * v + self.stiffness * (q - fg.REST)
        push = self.dynamics.mass_matrix(q) @ a_ref
        limit = self.limit
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(
                push > 0, (limit - bias) / push, np.where(push < 0, (-limit - bias) / push, np.inf)
            )
        alpha = float(np.clip(np.min(room), 0.0, 1.0))
        return np.clip(bias + alpha * push, -limit, limit)

    def __call__(self, obs):
        obs = np.asarray(obs, float)
        q, v = obs[2:5], obs[5:8]
        k = self._k
        t = (k + 0.5) * tr.CONTROL_DT  # the middle of the step this torque is held for
        self._k += 1
        return self.torque(q, v, t, self._reference(k, t)) / TORQUE_SCALE

    def _reference(self, k, t):
        """braked_reference at step k's t, from the table shared by these settings (step_references)."""
        if k >= tr.EPISODE_STEPS:
            return None
        settings, margin = self._settings, _margin_key(self.margin)
        if not (settings[0] is self.selector and settings[1] == margin and settings[2] == self.beta):
            self._settings = settings = (
                self.selector,
                margin,
                self.beta,
                step_references(self.selector, margin, self.beta),
            )
        references, computed = settings[3]
        if not computed[k]:
            references[k] = braked_reference(self.selector, t, self.margin, self.beta)
            computed[k] = True
        return references[k]
