"""What the serve loop applies each step: the policy (on its backend), the computed-torque
reference, or the safe hold. Each gives the joint torque in N m from the finger's state."""

from __future__ import annotations

import numpy as np

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.deploy import cstep, hwcstep
from finger_rl.errors import ConfigError
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE

HOLD_OMEGA_N = 150.0  # rad/s, as the computed-torque reference
HOLD_MARGIN = 1e-3  # rad inside the range edges


class SafeHold:
    """Hold a posture: tau = C(q, v) v + g(q) + D(q) (kp (q_hold - q) - kd v), clipped to +-limit;
    g(q_hold) if that is not finite, zero if that is not either (see finger_rl/deploy/serve.py)."""

    def __init__(self, dynamics, limit_nm: float):
        self.dynamics, self.limit = dynamics, float(limit_nm)
        self.lower, self.upper = fg.JOINT_LOWER + HOLD_MARGIN, fg.JOINT_UPPER - HOLD_MARGIN
        self.kp, self.kd = HOLD_OMEGA_N**2, 2.0 * HOLD_OMEGA_N
        self.q_hold = self.lower.copy()

    def engage(self, q):
        self.q_hold = np.clip(np.nan_to_num(q, nan=0.0), self.lower, self.upper)

    def torque(self, q, v) -> np.ndarray:
        d = self.dynamics
        with np.errstate(all="ignore"):
            tau = d.bias(q, v) + d.mass_matrix(q) @ (self.kp * (self.q_hold - q) - self.kd * v)
            if not np.all(np.isfinite(tau)):
                tau = d.gravity(self.q_hold)
        if not np.all(np.isfinite(tau)):
            return np.zeros(3)
        return np.clip(tau, -self.limit, self.limit)


class PolicyControl:
    """The policy on its backend: torque from (selector, angles, velocities[, scale])."""

    def __init__(self, backend, scale: float):
        self.backend, self.obs = backend, backend.obs
        self.name = f"policy via {backend.name}"
        if self.obs.size > 9:
            raise ConfigError(
                "serve feeds the selector, angles, velocities and "
                f"scale; this policy observes {self.obs.size} inputs"
            )
        if self.obs.size == 9:
            self.obs[8] = scale

    def select(self, weights):
        pass

    def torque(self, q, v, weights, t):
        o = self.obs
        o[0], o[1] = weights
        o[2:5], o[5:8] = q, v
        return np.array(self.backend.call(), dtype=float)


class GeneralistControl(PolicyControl):
    """A generalist (finger_rl.agents.generalist.GeneralistPolicy) on its backend: the policy builds its
    network input from the selector, angles, velocities and its own history (size, clock, past
    actions), and the backend computes the torque from that input. A cycle's first step (t
    within the first 1 ms) resets the policy's history; a safe hold pauses it with the cycle's clock."""

    def __init__(self, backend, policy, scale: float):
        self.backend, self.obs, self.scale = backend, backend.obs, float(scale)
        self.dt, self.torque_scale = tr.CONTROL_DT, TORQUE_SCALE  # looked up once: torque() runs at 1 kHz
        self.name = f"generalist via {backend.name}"
        self.policy = policy
        policy.actor = BackendActor(backend)  # the policy's own input building, the backend's arithmetic
        policy.base = (
            "none"  # the backend's torque already holds a residual generalist's base (deploy.residual)
        )
        policy.reset(scale=self.scale)
        self.observation = np.zeros(8)

    def torque(self, q, v, weights, t):
        if t < self.dt:
            self.policy.reset(scale=self.scale)
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            return np.full(3, np.nan)  # the policy refuses NaN; the loop holds on a non-finite torque
        o = self.observation
        o[0], o[1] = weights
        o[2:5], o[5:8] = q, v
        return self.torque_scale * self.policy(o)


class CStepControl(PolicyControl):
    """A policy's whole step in C, through its ctypes runner (cstep.CController for a generalist,
    hwcstep.CHardware for a hardware policy): the selector, angles and velocities go in, the torque
    comes out; the history (and a hardware policy's lag state) lives in the C struct. Python does no
    per-step policy work. A cycle's first step resets it with what the policy is told: `told`, the
    runner's reset arguments (the scale; for a hardware policy also the delay and lag)."""

    def __init__(self, controller, told: tuple, name: str):
        self.controller, self.told, self.dt = controller, tuple(told), tr.CONTROL_DT
        self.raw, self.out, self.ok = controller.raw, controller.out, 0
        self.nan = np.full(3, np.nan)
        self.name = name
        controller.reset(*self.told)

    def torque(self, q, v, weights, t):
        if t < self.dt:
            self.controller.reset(*self.told)
        r = self.raw
        r[0], r[1] = weights
        r[2:5], r[5:8] = q, v
        if self.controller.step() != self.ok:  # a non-finite reading: NaN, and the loop holds
            return self.nan
        return self.out.astype(float)  # a new float64 array (the C's buffer is reused)


def generalist_control(backend, policy, scale: float):
    """The serve loop's control of a generalist: its whole step in C when the backend is its C
    build (checked first against the Python policy, cstep.check), else GeneralistControl (the
    policy's Python input building around the backend's network)."""
    if backend.controller_library is None:
        return GeneralistControl(backend, policy, scale)

    controller = cstep.CController(backend.controller_library)
    cstep.check(controller, policy, scale)  # ExportError (a FingerRLError) if it disagrees: not served
    return CStepControl(controller, (float(scale),), "generalist, whole step in C (ctypes)")


class BackendActor:
    """Stands in for a generalist's torch actor: its input (1, n), numpy -> the backend's action
    (1, 3), numpy (finger_rl.agents.generalist_step.act passes a stand-in numpy, no torch)."""

    def __init__(self, backend):
        self.backend, self.torque_scale = backend, TORQUE_SCALE

    def __call__(self, x):
        self.backend.obs[:] = x[0]
        return np.asarray(self.backend.call(), dtype=np.float64).reshape(1, 3) / self.torque_scale


class HardwareControl(PolicyControl):
    """A hardware policy (finger_rl.agents.hardware_policy) in Python: told the finger's scale,
    observation delay and actuator lag at each cycle's start (its reset), it keeps its own history."""

    def __init__(self, policy, scale: float, observation_delay: int, action_lag: float):
        self.policy, self.dt, self.torque_scale = policy, tr.CONTROL_DT, TORQUE_SCALE
        self.told = (float(scale), int(observation_delay), float(action_lag))
        self.name = "hardware policy in Python"
        self.policy.reset(scale=scale, observation_delay=observation_delay, action_lag=action_lag)
        self.observation = np.zeros(8)

    def torque(self, q, v, weights, t):
        if t < self.dt:
            s, d, lag = self.told
            self.policy.reset(scale=s, observation_delay=d, action_lag=lag)
        if not (np.isfinite(q).all() and np.isfinite(v).all()):
            return np.full(3, np.nan)  # the policy refuses NaN; the loop holds on a non-finite torque
        o = self.observation
        o[0], o[1] = weights
        o[2:5], o[5:8] = q, v
        return self.torque_scale * self.policy(o)


def hardware_control(policy, library, scale: float, observation_delay: int, action_lag: float):
    """The serve loop's control of a hardware policy: its whole step in C when `library` (its C
    build) is given, checked first against the Python policy with the told delay and lag
    (hwcstep.check; ExportError if it disagrees: not served), else the Python policy. Where the C
    step cannot be checked at the told values (hwcstep.UncheckedError: too few steps stay in the
    range), the Python policy, its name saying why."""
    told = (float(scale), int(observation_delay), float(action_lag))
    if library is None:
        return HardwareControl(policy, *told)
    controller = hwcstep.CHardware(library, policy.base)
    try:
        hwcstep.check(controller, policy, told)
    except hwcstep.UncheckedError as exc:
        control = HardwareControl(policy, *told)
        control.name = f"hardware policy in Python (its C step not served: {exc})"
        return control
    return CStepControl(controller, told, "hardware policy, whole step in C (ctypes)")


class ReferenceControl:
    """The computed-torque reference (finger_rl.control.controllers), at the cycle's time."""

    name = "computed-torque reference"

    def __init__(self, selector, scale: float):
        self.controller = ComputedTorqueController(selector, scale)

    def select(self, weights):
        self.controller.reset(selector=weights)

    def torque(self, q, v, weights, t):
        return self.controller.torque(q, v, t)
