"""The learnable variant's second version (finger_rl/FingerTrajectoryLearnable-v1, kept as it was;
superseded by finger_rl.control.learnable_v2, whose zero action does not already track the
path): a joint-position target around the paper's desired path, tracked by the project's
computed-torque controller within the paper's 0.1 N m.

The paper's action is a raw torque, and a torque of 0.1 N m leaves the range in a few ms, so a
standard library's random exploration never lives long enough to learn (docs/learnable.md).
Robot-learning suites put a servo under the agent instead; here the agent's a in [-1, 1]^3 is an
offset of `target_scale` a rad from the desired joint angles of the current step,

    theta* = brake(theta_d(t) + target_scale a),  t the middle of the step,

softly clipped `margin` rad inside both edges of the range (controllers.brake), with the desired
path's velocity and acceleration as feedforward. ComputedTorqueController.torque turns it into
the step's torque, held for the 1 ms step as the paper's is, saturated in acceleration space at
0.1 N m. The servo knows the episode's true finger and reads the true joint state, as a
simulated joint controller does. a = 0 tracks the paper's path (about 0.13 mm), and the agent
learns a residual on it. The reward scores Eq. 14 against the desired fingertip of the step
(tracking="path"), so the zero residual is also the best one. Against the paper's 40 ms
waypoints ("waypoint"), a policy that sees no clock does best by running ahead of the path.
"""

from __future__ import annotations

import math

import numpy as np

from finger_rl.control.controllers import ComputedTorqueController, brake
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import TORQUE_SCALE, action_floats
from finger_rl.tasks.reward import tracking_reward

TARGET_SCALE = 0.25  # rad of target offset per unit action (docs/learnable.md: why this much)
MARGIN = 0.01  # rad inside each edge: the start and the targets' soft clip
ALIVE_BONUS = 5.0  # per step in range: Eq. 14 + 5 is in (0, 5], so staying always beats Eq. 11's [-20, -10]
# what Eq. 14 scores: the desired fingertip at the step, or the paper's 40 ms waypoint
TRACKING = ("path", "waypoint")
OMEGA_N = 150.0  # rad/s, the servo's critically damped bandwidth (the controller's default)
BETA = 2000.0  # 1/rad, the soft clip's sharpness (the controller's default)


def checked(name, value, low, high, low_open=False):
    """A float in [low, high] ((low, high] with low_open), or a one-line FingerRLError."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise FingerRLError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(x) and (x > low if low_open else x >= low) and x <= high):
        raise FingerRLError(f"{name} must be in {'(' if low_open else '['}{low:g}, {high:g}], got {value!r}")
    return x


class JointTargetServo:
    """One finger's inner loop: action in [-1, 1]^3 -> torque (N m) for step k (0-based)."""

    def __init__(self, target_scale=TARGET_SCALE, margin=MARGIN, omega_n=OMEGA_N):
        self.target_scale = checked("target_scale", target_scale, 0.0, math.pi / 2, low_open=True)
        # at most a tenth of the narrowest range (pi/2): the start and the targets stay well inside
        self.margin = checked("margin", margin, 0.0, math.pi / 20)
        self.omega_n = checked("omega_n", omega_n, 0.0, 1e3, low_open=True)
        self.controller = ComputedTorqueController(omega_n=self.omega_n)
        self._lower, self._upper = fg.JOINT_LOWER + self.margin, fg.JOINT_UPPER - self.margin
        self._path = None

    def reset(self, selector, variation):
        """The episode's selector (weights or stream) and true finger (a variations.Variation)."""
        self.controller.reset(variation=variation)
        q, v, a = tr.desired_joints(selector, (np.arange(tr.EPISODE_STEPS) + 0.5) * tr.CONTROL_DT)
        self._path = np.stack([q, v, a], axis=1)  # (1000, 3 [q, v, a], 3 joints)

    def start(self, q):
        """A start `margin` inside the range: q raised by it, and kept that far below the top."""
        return np.clip(q + self.margin, self._lower, self._upper)

    def target(self, k, action):
        """(theta*, theta*_dot, theta*_ddot) of step k for an action already clipped to [-1, 1]."""
        qd, vd, ad = self._path[min(k, tr.EPISODE_STEPS - 1)]
        q, v, a = qd + self.target_scale * np.asarray(action, float), vd, ad
        for edge, sign in ((self._upper, 1.0), (self._lower, -1.0)):
            q, v, a = brake(q, v, a, edge, sign, BETA)
        return q, v, a

    def torque(self, q, v, k, action):
        """(torque (3,) in N m, the target (theta*, theta*_dot, theta*_ddot)) at state (q, v), step k."""
        target = self.target(k, action)
        t = (k + 0.5) * tr.CONTROL_DT
        return self.controller.torque(np.asarray(q, float), np.asarray(v, float), t, target), target


class FingerTrajectoryLearnableEnv(FingerTrajectoryEnv):
    """The learnable variant (finger_rl/FingerTrajectoryLearnable-v1): FingerTrajectoryEnv with a
    joint-target action through JointTargetServo, a start `margin` inside the range and an alive
    bonus. The manual is finger_rl.tasks.env's docstring (its learnable variant section)."""

    def __init__(
        self,
        selector="sinusoidal",
        target_scale=TARGET_SCALE,
        margin=MARGIN,
        alive_bonus=ALIVE_BONUS,
        omega_n=OMEGA_N,
        tracking="path",
        **kwargs,
    ):
        if "gravity_compensation" in kwargs:
            raise FingerRLError(
                "the learnable variant's servo compensates gravity itself; drop gravity_compensation"
            )
        if tracking not in TRACKING:
            raise FingerRLError(f"tracking must be one of {', '.join(TRACKING)}, got {tracking!r}")
        self.tracking = tracking
        self.servo = JointTargetServo(target_scale, margin, omega_n)
        self.alive_bonus = checked("alive_bonus", alive_bonus, 0.0, 100.0)
        super().__init__(selector=selector, **kwargs)

    def reset(self, *, seed=None, options=None):
        _, info = super().reset(seed=seed, options=options)
        self.servo.reset(self._selector, self.variation)
        self.set_state(self.servo.start(self._q), np.zeros(3))  # the sensors read the start, as at any reset
        if self.tracking == "path":
            times = np.arange(1, tr.EPISODE_STEPS + 1) * tr.CONTROL_DT
            self._path_tip = tr.desired_fingertip(self._selector, times, self.dynamics.lengths)
        info["fingertip"] = self.dynamics.fingertip(self._q)
        return self._obs(), info

    def step(self, action):
        a = np.array(action_floats(action))
        if self._ended or self._k >= tr.EPISODE_STEPS:
            return super().step(a)  # raises
        tau, target = self.servo.torque(self._q, self._v, self._k, a)
        obs, reward, terminated, truncated, info = super().step(tau / TORQUE_SCALE)
        bonus = 0.0 if terminated else self.alive_bonus
        if self.tracking == "path" and not terminated:
            info["error_path"] = error = float(np.hypot(*(self._path_tip[self._k - 1] - info["fingertip"])))
            info["reward_tracking"] = reward = float(tracking_reward(error))
        info["reward_alive"] = bonus
        info["joint_target"] = target[0]
        return obs, reward + bonus, terminated, truncated, info
