"""The generalist's teacher: computed torque made robust at the range edges, for N fingers.

Rest and both paths' ends lie on the range edges, and at rest the distal torque mostly drags the
distal phalanx along with joint 1 (M31, M32 >> M33), so a 20 % inertia error in the model flips
the distal's first acceleration negative and the finger leaves its range at step 1. Three changes
to finger_rl.control.controllers.ComputedTorqueController make the start robust to the model:

- per-joint time warp: joint j follows theta_d(te_j(t)), te_j = T_j u(t / T_j) for t < T_j with
  u(x) = 3x^2 - 3x^3 + x^4 (u(0) = u'(0) = 0, u(1) = u'(1) = 1, u''(1) = 0), te_j = t after. At
  small t every term of the commanded acceleration scales as 1/T_j, so the launch direction is
  (1/T1, 1/T2, 1/T3) = (1, 2.5, 10) for LAUNCH_S = (50, 20, 5) ms, which gives every joint a
  positive start acceleration for every mass/inertia error within +-25 %; the longer launch
  (against 30/10/2.5 ms) also keeps the nominal-model teacher in range on all 64 fingers of
  +-20 % (mass and inertia independently, both paths, scales 0.9 and 1.25), where 30/10/2.5 ms
  lost 7 at steps 2-5;
- no soft clip at the lower edge (it does not help), upper margins that brake a few mrad early;
- higher gains (omega_n = 250 rad/s), which keep the coupling from overshooting at the end.

The weights of a stream are interpolated linearly between steps, as trajectory.desired_joints,
and their rate enters the velocity and acceleration reference. The teacher acts on the true
state (a privileged teacher: the student gets the sensors), with either the nominal Table 1
model at the finger's scale ("nominal") or the true randomised finger's model ("true").
"""

from __future__ import annotations

import math

import numpy as np

from finger_rl.control.controllers import ComputedTorqueController, brake, sigmoid_1, softplus_1
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim.chain import ChainBatch
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE

# the student's tanh range per joint: the distal torques are small, but the physiological stiffness needs
# ~0.47 and ~0.26 of 0.1 N m
ACTION_SCALE = np.array([1.0, 0.6, 0.35])
LABEL_LIMIT = 0.9 * TORQUE_SCALE * ACTION_SCALE  # N m: labels stay inside the student's range
LAUNCH_S = (0.05, 0.02, 0.005)
UPPER_MARGIN_RAD = (1e-2, 1e-2, 1.5e-2)
OMEGA_N = 250.0  # rad/s
BRAKE_BETA = 2000.0  # 1/rad: the sharpness of the soft clip below the upper edge (controllers.brake)
OFFSET = (1.0, 0.0, 0.0)  # rad / (pi / 2): joint 1 starts at pi / 2
_UPPER, _LOWER = tuple(fg.JOINT_UPPER.tolist()), tuple(fg.JOINT_LOWER.tolist())
# nominal-masses: Table 1 masses, the finger's damping and stiffness
MODELS = ("true", "nominal", "nominal-masses")


def _warp(t, T):
    """te, dte/dt, d2te/dt2 of the launch warp at time t (scalar) for each joint's T (3,) > 0."""
    T = np.maximum(np.asarray(T, float), 1e-12)
    x = np.minimum(t / T, 1.0)
    inside = t < T
    te = np.where(inside, T * (3 * x**2 - 3 * x**3 + x**4), t)
    d1 = np.where(inside, 6 * x - 9 * x**2 + 4 * x**3, 1.0)
    d2 = np.where(inside, (6 - 18 * x + 12 * x**2) / T, 0.0)
    return te, d1, d2


def _warp_1(t, T):
    """_warp for one joint's T (a float), in plain floats: warped_reference_1's, where the (3,)
    arrays' overhead is most of a single finger's step (finger_rl.agents.generalist_step.FingerMemory)."""
    T = max(float(T), 1e-12)
    if not t < T:
        return t, 1.0, 0.0
    x = min(t / T, 1.0)
    return T * (3 * x**2 - 3 * x**3 + x**4), 6 * x - 9 * x**2 + 4 * x**3, (6 - 18 * x + 12 * x**2) / T


def stream_weights(streams, k):
    """The weights w and their rate w' (1/s), (N, 2) each, in force mid-step k (t = (k + 0.5) ms):
    w(k) + (w(k+1) - w(k)) / 2 between the steps, w(1) and no rate during the first step."""
    if k == 0:
        return streams[:, 0], np.zeros_like(streams[:, 0])
    lo, hi = streams[:, k - 1], streams[:, min(k, tr.EPISODE_STEPS - 1)]
    return 0.5 * (lo + hi), (hi - lo) / tr.CONTROL_DT


def warped_reference(w, dw, t, launch=LAUNCH_S, margin=UPPER_MARGIN_RAD, beta=BRAKE_BETA, lower_margin=None):
    """(theta, theta_dot, theta_ddot), each (N, 3), at time t (s) for weights w and rates dw (N, 2):
    the desired path with the per-joint launch warp (launch 0: none), softly clipped below the
    upper edge (and above the lower one by lower_margin, as controllers.braked_reference)."""
    te, d1, d2 = _warp(t, launch)
    h = math.pi / 2
    sine = np.sin(h * te), h * np.cos(h * te), -h * h * np.sin(h * te)  # (3,), per joint
    ws, wl, dws, dwl = (a[:, None] for a in (w[:, 0], w[:, 1], dw[:, 0], dw[:, 1]))
    q, v, a = _path(np.array(OFFSET), ws, wl, dws, dwl, sine, (te, np.ones(3), np.zeros(3)), d1, d2)
    for edge, sign in _edges(margin, lower_margin):
        q, v, a = brake(q, v, a, np.array(edge), sign, beta)
    return q, v, a


def warped_reference_1(
    w, dw, t, launch=LAUNCH_S, margin=UPPER_MARGIN_RAD, beta=BRAKE_BETA, lower_margin=None
):
    """warped_reference for one finger (w, dw: 2 floats each), as three tuples of 3 floats: the
    same formulas (_warp_1, _path, controllers.brake) joint by joint in plain floats and math, for a
    single controller's step (finger_rl.agents.generalist_step.FingerMemory); math.tanh may differ
    from np.tanh in the last bit (tests hold the two to 1e-12)."""
    (ws, wl), (dws, dwl), h = w, dw, math.pi / 2
    edges = _edges(margin, lower_margin)
    rows = []
    for j in range(3):
        te, d1, d2 = _warp_1(t, launch[j])
        sine = math.sin(h * te), h * math.cos(h * te), -h * h * math.sin(h * te)
        q, v, a = _path(OFFSET[j], ws, wl, dws, dwl, sine, (te, 1.0, 0.0), d1, d2)
        for edge, sign in edges:
            q, v, a = brake(q, v, a, edge[j], sign, beta, sigmoid_1, softplus_1)
        rows.append((q, v, a))
    return tuple(zip(*rows, strict=True))


def _path(offset, ws, wl, dws, dwl, sine, linear, d1, d2):
    """The desired (theta, theta_dot, theta_ddot) of the warped path from the weights, their rates,
    the sinusoidal and linear shapes at the warped time (each: value, d/dte, d2/dte2) and the
    warp's derivatives: arrays (warped_reference) or one joint's floats (warped_reference_1)."""
    h = math.pi / 2
    (us, dus, ddus), (ul, dul, ddul) = sine, linear
    q = h * (offset * (ws + wl) + ws * us + wl * ul)
    v = h * (offset * (dws + dwl) + dws * us + dwl * ul + (ws * dus + wl * dul) * d1)
    a = h * (
        2 * (dws * dus + dwl * dul) * d1 + ws * (ddus * d1**2 + dus * d2) + wl * (ddul * d1**2 + dul * d2)
    )
    return q, v, a


def _edges(margin, lower_margin):
    """The soft clips: (edge per joint (3 floats), sign: 1 below the upper edge, -1 above the lower)."""
    edges = [(tuple(u - m for u, m in zip(_UPPER, _per_joint(margin), strict=True)), 1.0)]
    if lower_margin is not None:
        edges.append((tuple(lo + m for lo, m in zip(_LOWER, _per_joint(lower_margin), strict=True)), -1.0))
    return edges


def _per_joint(margin) -> tuple:
    """A margin (one number, or one per joint) as 3 floats."""
    return (float(margin),) * 3 if np.ndim(margin) == 0 else tuple(float(m) for m in margin)


def computed_torque(model, q, v, reference, kp=OMEGA_N**2, kd=2.0 * OMEGA_N, limit=LABEL_LIMIT):
    """Actions (N, 3) of computed torque on `model` (a ChainBatch) at states q, v (N, 3) for the
    reference (theta, theta_dot, theta_ddot): bias + alpha M a_ref, alpha <= 1 the largest that
    keeps every joint within `limit` (N m; saturation in acceleration space, so the direction of
    the commanded acceleration, the launch direction, survives the torque limit)."""
    qr, vr, ar = reference
    a_ref = ar + kd * (vr - v) + kp * (qr - q)
    bias = model.bias(q, v)
    push = np.einsum("nij,nj->ni", model.mass_matrix(q), a_ref)
    lim = np.asarray(limit, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(push > 0, (lim - bias) / push, np.where(push < 0, (-lim - bias) / push, np.inf))
    alpha = np.clip(room.min(axis=1, keepdims=True), 0.0, 1.0)
    return np.clip(bias + alpha * push, -lim, lim) / TORQUE_SCALE


class Demonstrator:
    """Robust computed torque for a batch of the vector env (finger_rl.tasks.fleet.Batch):
    start(batch), then act(batch, obs) -> (N, 3) actions from the true state; label(q, v, k) for
    any state. It reads the finger from the episode's values the env documents (its
    `variations`): "true" all of them, "nominal-masses" the scale, damping and stiffness,
    "nominal" the scale."""

    def __init__(
        self,
        model="true",
        omega_n=OMEGA_N,
        launch=LAUNCH_S,
        margin=UPPER_MARGIN_RAD,
        limit=LABEL_LIMIT,
        lower_margin=None,
        observed=False,
    ):
        if model not in MODELS:
            raise FingerRLError(f"demonstrator model must be one of {', '.join(MODELS)}, got {model!r}")
        self.model_kind = model
        self.kp, self.kd = omega_n**2, 2.0 * omega_n
        self.launch, self.margin, self.limit = launch, margin, np.asarray(limit, float)
        self.lower_margin, self.observed = lower_margin, observed

    def start(self, batch):
        self.model = finger_models(batch.variations, self.model_kind)
        self.streams = batch.streams

    def label(self, q, v, k, reference=None):
        """Actions for states (N, 3) at step k (the torque is held from t_k to t_k+1). `reference`:
        the step's (theta, theta_dot, theta_ddot) where the caller has it already (computed as
        warped_reference's, with this teacher's launch and margins), else computed here."""
        if reference is None:
            w, dw = stream_weights(self.streams, k)
            reference = warped_reference(
                w, dw, (k + 0.5) * tr.CONTROL_DT, self.launch, self.margin, lower_margin=self.lower_margin
            )
        return computed_torque(self.model, q, v, reference, self.kp, self.kd, self.limit)

    def act(self, batch, obs):
        q, v = (obs[:, 2:5], obs[:, 5:8]) if self.observed else batch.state()
        return self.label(q, v, batch.k)


def finger_models(variations, kind="true") -> ChainBatch:
    """The closed-form chains a teacher computes with, from each finger's episode values
    (finger_rl.sim.variations.Variation, as the vector env's `variations`): "true" the finger
    as it is, "nominal-masses" Table 1 masses with its damping and stiffness, "nominal" Table 1
    at its scale."""
    if kind not in MODELS:
        raise FingerRLError(f"demonstrator model must be one of {', '.join(MODELS)}, got {kind!r}")
    scales = [v.scale for v in variations]
    col = lambda what: np.array([getattr(v, what) for v in variations], float)  # noqa: E731
    if kind == "nominal":
        return ChainBatch(scales)
    passive = {"damping": col("damping"), "stiffness": col("stiffness")}
    if kind == "nominal-masses":
        return ChainBatch(scales, **passive)
    return ChainBatch(scales, col("mass_factors"), col("inertia_factors"), **passive)


def nominal_reference():
    """Today's model-based reference, finger_rl.control.controllers.ComputedTorqueController (Table 1
    model at the finger's scale, omega_n 150, 1 mrad margins at both edges, 0.1 N m), for a
    batch and acting on what the sensors emit; tests hold the two to 1e-9."""
    ct = ComputedTorqueController()
    return Demonstrator(
        "nominal",
        omega_n=150.0,
        launch=(0.0, 0.0, 0.0),
        margin=ct.margin,
        limit=ct.limit,
        lower_margin=ct.margin,
        observed=True,
    )
