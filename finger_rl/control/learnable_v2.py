"""The learnable variant, version 2 (finger_rl/FingerTrajectoryLearnable-v2): the agent's action is
an absolute joint-position target, normalised over the joint range, so following the path is the
agent's to learn.

v1's action was an offset from the paper's desired path, so its zero action already tracked the
path (0.13 mm) and training could only add noise. Here, as robosuite's joint-position controllers
and MyoSuite's normalised actions do, a in [-1, 1]^3 maps onto each joint's range shrunk by
`margin` rad at both edges,

    theta* = c + h a,  c the middle of the range, h its half-width less the margin.

The servo's reference moves toward theta* at `speed` rad/s at most, and the computed-torque
controller (ComputedTorqueController.torque, the true finger, the true joint state) drives the
joints to the reference at rest (no velocity or acceleration feedforward), critically damped at
omega_n, within the paper's 0.1 N m, each torque held for the 1 ms step. Without the rate limit a
full-range jump saturates the torque and overshoots the edge; with it, any action sequence keeps
the joints inside the box. The zero action holds the middle of the range: it completes the
episode and misses the path by centimetres.

Each action is held for `hold` 1 ms steps (10: the agent acts 100 times an episode, at 100 Hz, as
robot-learning suites run their policies slower than their simulators); the reward is the sum
over the hold of Eq. 14 against the desired fingertip of each step plus an alive bonus. Leaving
the range costs Eq. 11 and ends the episode.

Since the target does not carry the path, the policy has to know where the path is: the
observation (`observe="desired"`, the default) adds the episode phase k/T and the desired joint
angles, in the action's units, to the paper's 8 numbers (12 in all). The desired angles are those
a servo lag (2 / omega_n) past the middle of the coming hold, so the action equal to them tracks
the path to 0.1 mm; the policy has to learn that map. `observe="phase"` adds the phase alone (9),
`observe="paper"` keeps the paper's 8. With selector="paper" (the default) the env takes the
paper's two paths in turn, one per reset, since a library resets without options.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.control.learnable import checked
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import TORQUE_SCALE, action_floats
from finger_rl.tasks.reward import tracking_reward

MARGIN = 0.02  # rad inside each edge: the targets' box and the start
ALIVE_BONUS = 5.0  # per step in range: Eq. 14 + 5 is in (0, 5], so staying always beats Eq. 11's [-20, -10]
HOLD = 10  # 1 ms steps each action is held for: the agent acts every 10 ms, 100 times an episode
OMEGA_N = 150.0  # rad/s, the servo's critically damped bandwidth
SPEED = 10.0  # rad/s, the most the servo's reference moves toward the target (the path needs 2.5)
PAPER_PATHS = ("sinusoidal", "linear")  # selector="paper": these in turn, one per reset
OBSERVE = {"desired": 12, "phase": 9, "paper": 8}  # what the observation holds -> its width


class PositionTargetServo:
    """One finger's inner loop: a normalised target a in [-1, 1]^3 -> the step's torque (N m)."""

    def __init__(self, margin=MARGIN, omega_n=OMEGA_N, speed=SPEED):
        # at most a tenth of the narrowest range (pi/2): the box keeps most of the range
        self.margin = checked("margin", margin, 0.0, np.pi / 20)
        self.omega_n = checked("omega_n", omega_n, 0.0, 1e3, low_open=True)
        # a critically damped servo trails a ramp target by 2 / omega_n s: the desired angles that
        # far ahead are the target that keeps it on the path
        self.lead = 2.0 / self.omega_n
        self.speed = checked("speed", speed, 0.0, 100.0, low_open=True)
        self._step = self.speed * tr.CONTROL_DT
        self.controller = ComputedTorqueController(omega_n=self.omega_n)
        lower, upper = fg.JOINT_LOWER + self.margin, fg.JOINT_UPPER - self.margin
        self.center, self.half = (lower + upper) / 2, (upper - lower) / 2
        self._zero = np.zeros(3)

    def reset(self, variation, q):
        """The episode's true finger (a variations.Variation) and start angles q."""
        self.controller.reset(variation=variation)
        self.reference = np.array(q, float)

    def start(self, q):
        """A start `margin` inside the range: q raised by it, and kept that far below the top."""
        return np.clip(q + self.margin, self.center - self.half, self.center + self.half)

    def target(self, action):
        """theta* of an action already clipped to [-1, 1]."""
        return self.center + self.half * np.asarray(action, float)

    def normalised(self, q):
        """The action whose target is q (q inside the box)."""
        return (np.asarray(q, float) - self.center) / self.half

    def torque(self, q, v, action):
        """(torque (3,) in N m, theta*) at state (q, v)."""
        target = self.target(action)
        self.reference = self.reference + np.clip(target - self.reference, -self._step, self._step)
        reference = (self.reference, self._zero, self._zero)
        return self.controller.torque(np.asarray(q, float), np.asarray(v, float), 0.0, reference), target


class FingerTrajectoryLearnableV2Env(FingerTrajectoryEnv):
    """finger_rl/FingerTrajectoryLearnable-v2: FingerTrajectoryEnv with a normalised joint-position
    target through PositionTargetServo, the desired joint angles and the phase in the observation,
    a start `margin` inside the range and an alive bonus (docs/learnable.md)."""

    def __init__(
        self,
        selector="paper",
        margin=MARGIN,
        alive_bonus=ALIVE_BONUS,
        omega_n=OMEGA_N,
        speed=SPEED,
        observe="desired",
        hold=HOLD,
        **kwargs,
    ):
        if "gravity_compensation" in kwargs:
            raise FingerRLError(
                "the learnable variant's servo compensates gravity itself; drop gravity_compensation"
            )
        if observe not in OBSERVE:
            raise FingerRLError(f"observe must be one of {', '.join(OBSERVE)}, got {observe!r}")
        self.observe = observe
        if isinstance(hold, bool) or not isinstance(hold, int | np.integer) or hold < 1 or 40 % hold:
            raise FingerRLError(
                f"hold must be a whole number of ms that divides the 40 ms waypoint period, got {hold!r}"
            )
        self.hold = int(hold)
        self.servo = PositionTargetServo(margin, omega_n, speed)
        self.alive_bonus = checked("alive_bonus", alive_bonus, 0.0, 100.0)
        # a library resets without options, so the env takes the paper's two paths in turn itself
        self.alternate = isinstance(selector, str) and selector == "paper"
        self._resets = 0
        super().__init__(selector=PAPER_PATHS[0] if self.alternate else selector, **kwargs)
        paper = self.observation_space
        low, high = paper.low, paper.high
        if observe != "paper":
            low, high = np.append(low, 0.0), np.append(high, 1.0)
        if observe == "desired":  # in the action's units: the range's edges are just past -1 and 1
            low = np.concatenate([low, self.servo.normalised(fg.JOINT_LOWER)])
            high = np.concatenate([high, self.servo.normalised(fg.JOINT_UPPER)])
        self.observation_space = spaces.Box(low, high, dtype=np.float64)

    def _extended(self, obs):
        if self.observe == "paper":
            return obs
        k = self._k
        extra = [k / tr.EPISODE_STEPS]
        if self.observe == "desired":
            extra.extend(self._desired_v2[min(k, tr.EPISODE_STEPS - 1)])
        return np.concatenate([obs, extra])

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._resets = 0  # a seed restarts the turns too, so a seeded reset repeats itself
        if self.alternate and "selector" not in (options or {}):
            options = {**(options or {}), "selector": PAPER_PATHS[self._resets % 2]}
            self._resets += 1
        _, info = super().reset(seed=seed, options=options)
        self.set_state(self.servo.start(self._q), np.zeros(3))  # the sensors read the start, as at any reset
        self.servo.reset(self.variation, self._q)
        times = np.arange(1, tr.EPISODE_STEPS + 1) * tr.CONTROL_DT
        self._path_tip = tr.desired_fingertip(self._selector, times, self.dynamics.lengths)
        # what the next action's target should be: the desired angles a servo lag past the middle
        # of the hold it starts (row k for the action taken after step k)
        ahead = times + (self.hold / 2 - 1) * tr.CONTROL_DT + self.servo.lead
        self._desired_v2 = self.servo.normalised(tr.desired_joints(self._selector, ahead)[0])
        info["fingertip"] = self.dynamics.fingertip(self._q)
        return self._extended(self._obs()), info

    def step(self, action):
        a = np.array(action_floats(action))
        if self._ended or self._k >= tr.EPISODE_STEPS:
            return super().step(a)  # raises
        total, tracking, alive = 0.0, 0.0, 0.0
        for _ in range(self.hold):
            tau, target = self.servo.torque(self._q, self._v, a)
            obs, reward, terminated, truncated, info = super().step(tau / TORQUE_SCALE)
            if not terminated:
                error = float(np.hypot(*(self._path_tip[self._k - 1] - info["fingertip"])))
                info["error_path"], reward = error, float(tracking_reward(error)) + self.alive_bonus
                tracking, alive = tracking + reward - self.alive_bonus, alive + self.alive_bonus
            total += reward
            if terminated or truncated:
                break
        info["reward_tracking"], info["reward_alive"] = tracking, alive  # over the hold
        info["joint_target"] = target
        return self._extended(obs), total, terminated, truncated, info
