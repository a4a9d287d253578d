"""The task: fingertip trajectory tracking as a Gymnasium environment, FingerTrajectoryEnv (the
batched one is in finger_rl.tasks.vector_env). This docstring is its manual, in Gymnasium's form.

An agent drives the three joint torques of an index finger so its tip follows a desired path.

The planar three-phalanx finger of Rubio et al. (Robotics 2025) starts fully extended and
must flex along a sinusoidal or a linear joint path, or a blend of them, in 1 s. Every
40 ms the fingertip is given a new target, the desired position at the end of that window.

## Selector and selector streams
The selector weights (w_s, w_l) >= 0, w_s + w_l = 1, blend the two paths. They may move: a
stream gives w(k) for each step k = 1..1000 (t_k = k ms), and the desired angles are the
blend in force then, theta_d(t_k) = w_s(k) theta_sin(t_k) + w_l(k) theta_lin(t_k). The
target during step k is the desired fingertip at t_j = 40 ms ceil(k / 40), blended with the
weights w(j) of that instant. A stream is a (1000, 2) array (row k-1 = w(k)), a named stream
of finger_rl.tasks.trajectory.STREAMS ("ramp", "swing", "step", with ends and time, e.g.
"swing:linear->M5050@0.25"), or a CSV file path (1000 rows "w_s,w_l", optional header line
and '#' comments). A constant selector is the stream w(k) = w. Weights that are negative,
non-finite or do not sum to 1 (within 1e-6), and streams of another shape, raise
SelectorError (a ValueError) at construction or reset.

## Action space
Box(-1, 1, (3,), float32). Joint torque tau = 0.1 a N m, held for one 1 ms step.
Out-of-range actions are clipped to [-1, 1]; NaN or inf raises ValueError.

| index | action            | torque       |
|-------|-------------------|--------------|
| 0     | joint 1 (MCP)     | 0.1 a0 N m   |
| 1     | joint 2 (PIP)     | 0.1 a1 N m   |
| 2     | joint 3 (DIP)     | 0.1 a2 N m   |

## Observation space
Box(8), float64: exactly the paper's network inputs, unnormalized; Box(9) with
observe_scale=True.

| index | observation                               | range        | unit  |
|-------|-------------------------------------------|--------------|-------|
| 0     | w_s, selector weight of the sinusoidal path | [0, 1]      | -     |
| 1     | w_l, selector weight of the linear path   | [0, 1]       | -     |
| 2     | theta1, phalanx 1 from x0 (rest pi/2)     | [pi/2, pi]*  | rad   |
| 3     | theta2, relative to phalanx 1             | [0, pi/2]*   | rad   |
| 4     | theta3, relative to phalanx 2             | [0, pi/2]*   | rad   |
| 5-7   | theta_dot 1-3                             | +-2e4**      | rad/s |
| 8     | the finger's scale (observe_scale=True)   | [0.5, 2]     | -     |

(*) the joint range; leaving it ends the episode. The space's bounds are the range +-20 rad,
since the failing step is observed: one 1 ms step at under 2e4 rad/s moves less than that.
(**) VELOCITY_BOUND, a physical bound: no finger within the 0.1 N m effort limit came near
it (the fastest found, bang-bang at scale 0.5, reached 8.9e3 rad/s). The weights are those of the current
step, the one the next action is held for: w(k+1) after k steps, w(1) at reset and w(1000)
after the last step. Angles and velocities are what the sensors read (below).

## A finger that is not quite the model
Options (constructor arguments and reset options) for a finger and sensors unlike Table 1;
each is a fixed value or a range (lo, hi) drawn from `self.np_random` at every reset. The
table, the units and the forms are in finger_rl.sim.variations. In short:
- mass_factors, inertia_factors: per phalanx (proximal, medial, distal), e.g. (1, 1, 1.2)
  for a distal phalanx 20 % heavier, or (0.8, 1.2) for U(0.8, 1.2) per phalanx;
- damping, stiffness: as below, or a range such as ("none", "physiological");
- angle_noise (rad), velocity_noise (rad/s): the std of Gaussian noise on each observed
  angle and velocity, drawn at every step;
- observation_delay: the observation returned at step k holds the angles and velocities
  after step k - d (the start before the episode), d in 0-10 whole steps; action_delay: an
  action acts that many steps later (the first action acts until then), in whole steps;
- action_lag (ms, 0-30): a first-order actuator; each 1 ms step the applied torque moves
  u <- u + (1 - exp(-1/tau)) (u_cmd - u), from u = 0 at reset, u_cmd the command after
  action_delay and before the gravity compensation is added; 0 is none;
- joint_friction (N m, 0-5e-3, one value or three): Coulomb friction, stick-slip: at each
  step's start a joint that the other torques cannot move sticks (and ends the step where it
  began), else it slides against -f sign(v), never reversed within the step
  (finger_rl.sim.actuator);
- gravity_angle (rad, -pi to pi): gravity turned in the plane, counterclockwise (pi/2: +x0);
  info["torque"] is the actuator's torque applied (after the lag and any compensation), the
  friction's not included;
- scale: also a range, e.g. (0.9, 1.25).
The episode's values are `env.variation` (a variations.Variation) and `info["variation"]`
at reset: a computed-torque demonstrator for the true finger is
`ComputedTorqueController(...).reset(selector=env.selector, variation=env.variation)`.
Before the first reset the finger has the middle of each range.

## Rewards
In range (SPEC Eq. 14): r = 5 exp(ln(0.001)/0.2 |e|) - 5, e = target - fingertip in m, so
r = 0 at zero error and r -> -5 far away. When any joint leaves its range (Eq. 11):
r = 10 exp(ln(0.001)/0.5 |E|) - 20, E the per-joint excess in rad, in [-20, -10], and the
episode terminates. `info` carries the terms. The reward uses the true state.
A joint has left its range when it is beyond an edge by more than reward.RANGE_TOLERANCE
(1e-9 rad), the same in every env, the batched path, the hand and the robustness table: rest
lies on the lower edges, so a zero action there lands a round-off (about 4e-21 rad) beyond.

With failure_cost="steps_left" (the learnable variant) a failure also costs the worst
in-range reward for each step it cut off, discounted: r = Eq. 11 - 5 (1 - gamma^left) /
(1 - gamma), left = 1000 - k, gamma = `discount` (0.99). Leaving the range on purpose then
never pays, even for an agent that masks the value of terminal states (SPEC §7).

## Starting state
theta = (pi/2, 0, 0), theta_dot = 0: at rest, on the lower edge of all three ranges. With
`init_noise` > 0, each angle is raised by U(0, min(init_noise, w)) rad, w the width of its
range, so it stays in range (at most on the upper edge).

## Episode end
terminated: a joint left its range (`info["failure"]` is True).
truncated: 1000 steps (1 s) completed.
step() after either raises FingerRLError until reset().

## Rendering
render_mode="rgb_array": render() returns a 320x320 RGB frame of the finger, its desired
fingertip path and the current target (matplotlib, no window). metadata["render_fps"] is 50,
so a video of every 1 ms step (gymnasium.wrappers.RecordVideo) plays 20x slowed down.

## Arguments
- selector: "sinusoidal", "linear", "M2575", "M5050", "M7525", weights (w_s, w_l) >= 0
  summing to 1, or a stream (above) (default "sinusoidal").
- scale: uniform finger scale, 0.5-2.0 (default 1.0; the paper used 0.9-1.25).
- inertia: "paper" (Table 1) or "mesh" (trimesh), default the finger's own.
- integrator: finger_rl.sim.dynamics.DEFAULT_INTEGRATOR or "paper" (RK 5(4) at 1e-5 s).
- finger: a finger_rl.model.finger.Finger (default the paper preset).
- damping, stiffness: the passive joint torque -b theta_dot - k (theta - rest). Each is three
  values (MCP, PIP, DIP), in N m s/rad and N m/rad about rest, one value for all joints, or a
  preset name from finger_rl.model.finger.PASSIVE_PRESETS: "none" (0, the paper's setting and the
  default) or "physiological" (the relaxed human index finger; sources in finger.py), e.g.
  `damping="physiological", stiffness="physiological"`. Negative or non-finite values raise
  finger_rl.model.finger.PassiveError.
- init_noise: rad, default 0.
- mass_factors, inertia_factors, angle_noise, velocity_noise, observation_delay,
  action_delay, action_lag, joint_friction, gravity_angle: above (defaults 1, 1, 0, 0, 0, 0, 0,
  0, 0: the model itself, ideal sensors and actuator). A bad value is a one-line VariationError.
- observe_scale: append the scale to the observation (default False).
- failure_cost: "paper" (Eq. 11, default) or "steps_left" (above); discount: its gamma.
- gravity_compensation: add the finger's own gravity torque g(q) (N m, the current
  episode's finger) to the action's 0.1 a N m; the sum is clipped to +-0.1 N m. Zero action
  then holds the finger still (default False).
- render_mode: None or "rgb_array".
`reset(options={...})` takes selector, init_noise and any of the variation options; they
replace the constructor's from then on.

## The learnable variants
finger_rl/FingerTrajectoryLearnable-v2 (finger_rl.LEARNABLE_ENV_ID) is the one for standard
RL libraries: normalised absolute joint-position targets through a rate-limited computed-torque
servo, each action held 10 ms, the phase and desired angles observed
(finger_rl.control.learnable_v2; docs/learnable.md). v1 (superseded; its zero action already
tracks the path) is:
For standard RL libraries (SB3, rl-zoo3, CleanRL), whose uniform exploration a raw torque of
0.1 N m throws out of the range within a few ms. finger_rl.control.learnable.FingerTrajectoryLearnableEnv,
this env with (user's page: docs/learnable.md):
- action: Box(-1, 1, (3,)), a joint-position target theta* = theta_d(t) + target_scale a rad
  around the desired angles of the step (t its middle), softly clipped `margin` rad inside both
  edges; the computed-torque controller (finger_rl.control.controllers, omega_n 150 rad/s, the desired
  path's velocity and acceleration as feedforward, the episode's true finger and state) turns it
  into the step's torque, within 0.1 N m. a = 0 tracks the desired path (about 0.13 mm).
- start: rest raised by `margin` on every joint (with init_noise, then up to init_noise more).
- reward: Eq. 14 against the desired fingertip at the step ("path"; `tracking="waypoint"`: the
  paper's 40 ms target, whose lead a policy that sees no clock can only chase by running ahead)
  plus alive_bonus in range, so each step in range earns (0, 5]; a failure earns Eq. 11 (failure_cost
  "steps_left" also works) and ends the episode, so leaving the range never pays.
- observation: the paper's 8 numbers (observe_scale as here); info adds joint_target,
  reward_alive and error_path (m).
- arguments: target_scale (rad, in (0, pi/2], default 0.25), margin (rad, [0, pi/20], 0.01),
  alive_bonus ([0, 100], 5), omega_n (rad/s, (0, 1000], 150), tracking ("path"), and this env's
  others but gravity_compensation (the servo compensates gravity); bad values raise FingerRLError.
  reward_threshold is 4350 (SPEC §5's -650 plus 5 a step).
finger_rl/FingerTrajectoryLearnable-v0 stays as it was: this env with failure_cost="steps_left"
and gravity_compensation=True (raw torques; uniform random actions end its episodes at step 1).

## Version history
- v0: the paper's task (Rubio et al. 2025), 8-number observation, waypoints every 40 ms.
  Later additions keep the default task's numbers: selector streams; mass and inertia
  factors, sensor noise, delays and ranges of them (domain randomisation); actuator lag,
  joint friction and turned gravity; observe_scale;
  set_state(q, v, step_count); step() after termination raises; init_noise clipped to the
  range; finite observation bounds; rgb_array rendering; the learnable variant's options.
- Learnable-v0: the learnable options above (raw torques). Learnable-v1: its action interface,
  start, reward and threshold changed (the section above), so a new version, as Gymnasium's
  versioning asks of changes that change results; v0 is kept and warns that it is out of date.
- Learnable-v2: an action that does not carry the path (absolute joint targets in the shrunk
  range), 10 ms action hold, phase and desired angles in the observation; v1 kept.

## Where the parts are
The reward (SPEC §5) and the range rule are functions in finger_rl.tasks.reward that work on a scalar
or on a batch, so the single env, the batched env, evaluation and tests all use the same ones;
they are importable from here too. The observation space, the start state and the checks
of what both envs are given are in finger_rl.tasks.env_checks (also importable from here); the target
schedule (waypoint_targets) is in finger_rl.tasks.trajectory.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import actuator as ac
from finger_rl.sim import dynamics as dy
from finger_rl.sim import variations as va
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import (
    TORQUE_SCALE,
    action_floats,
    check_learnable,
    check_state,
    check_step_count,
    clip_torque,
    nonnegative,
    observation_space,
    start_state,
)
from finger_rl.tasks.render import FingerRenderer
from finger_rl.tasks.reward import failure_charge, reward_1
from finger_rl.tasks.trajectory import waypoint_targets

RESET_OPTIONS = ("selector", "init_noise") + va.OPTIONS
_STEPS, _DT = tr.EPISODE_STEPS, tr.CONTROL_DT


class _FloatsAsArray:
    """An attribute read and written as an array (3,) that is kept as the list of floats named
    `floats` on the instance."""

    def __init__(self, floats: str):
        self.floats = floats

    def __get__(self, env, owner=None):
        return self if env is None else np.array(getattr(env, self.floats))

    def __set__(self, env, value):
        setattr(env, self.floats, np.asarray(value, float).tolist())


class FingerTrajectoryEnv(gym.Env):
    """Drive the three joint torques of an index finger so its tip follows a desired path.

    The manual (selector streams, the spaces, the finger's variations, rewards, start, episode
    end, rendering, arguments and version history) is this module's docstring, which is also
    this class's at run time (set below the class), so help() shows it on either.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        selector="sinusoidal",
        scale=1.0,
        inertia=None,
        integrator=DEFAULT_INTEGRATOR,
        finger: fg.Finger | None = None,
        damping=(0.0, 0.0, 0.0),
        stiffness=(0.0, 0.0, 0.0),
        init_noise=0.0,
        mass_factors=1.0,
        inertia_factors=1.0,
        angle_noise=0.0,
        velocity_noise=0.0,
        observation_delay=0,
        action_delay=0,
        action_lag=0.0,
        joint_friction=0.0,
        gravity_angle=0.0,
        observe_scale=False,
        failure_cost="paper",
        discount=0.99,
        gravity_compensation=False,
        render_mode=None,
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise FingerRLError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self._renderer = None
        self.failure_cost, self.discount = check_learnable(failure_cost, discount)
        self.gravity_compensation = bool(gravity_compensation)
        self._spec = va.VariationSpec(
            scale=scale,
            mass_factors=mass_factors,
            inertia_factors=inertia_factors,
            damping=damping,
            stiffness=stiffness,
            angle_noise=angle_noise,
            velocity_noise=velocity_noise,
            observation_delay=observation_delay,
            action_delay=action_delay,
            action_lag=action_lag,
            joint_friction=joint_friction,
            gravity_angle=gravity_angle,
        )
        self.variation = self._spec.center()
        v = self.variation
        base = fg.PAPER_FINGER if finger is None else finger
        self.dynamics = dy.FingerDynamics(
            base.at_scale(v.scale),
            inertia,
            integrator,
            v.damping,
            v.stiffness,
            v.mass_factors,
            v.inertia_factors,
        )
        self.init_noise = nonnegative(init_noise, "init_noise")
        self.observe_scale = bool(observe_scale)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.observation_space = observation_space(self.observe_scale)
        self._set_selector(selector)
        self._q, self._v = fg.REST.copy(), np.zeros(3)
        self._k = 0
        self._sensors = None
        self._joints = None  # actuator lag, friction, turned gravity (finger_rl.sim.actuator), if any
        self._ended = False

    # -- configuration ------------------------------------------------------------------------
    @property
    def selector(self) -> np.ndarray:
        """The selector's weights: (w_s, w_l), or the (1000, 2) stream."""
        return self._selector.copy()

    @property
    def scale(self) -> float:
        return self.dynamics.scale

    def _set_selector(self, selector):
        self._selector = tr.selector_weights(selector)
        self._stream = tr.selector_stream(self._selector)
        self._stream_flat = self._stream.ravel().tolist()  # flat lists: a nested tolist costs ~1 ms
        self._refresh_targets()

    def _refresh_targets(self):
        """The schedule of the episode's selector and finger size, also as plain floats for step()."""
        self._targets = waypoint_targets(self._selector, self.dynamics.lengths)
        self._target_flat = self._targets.ravel().tolist()
        self._lengths = tuple(self.dynamics.lengths.tolist())
        self._desired = tr.desired_joints(self._selector, np.arange(1, tr.EPISODE_STEPS + 1) * tr.CONTROL_DT)[
            0
        ]
        self._desired_flat = self._desired.ravel().tolist()

    def _apply(self, variation: va.Variation) -> bool:
        """Make the finger the one `variation` describes; whether its size changed."""
        if variation is self.variation:
            return False
        resized = variation.scale != self.dynamics.scale
        if resized:
            self.dynamics.set_scale(variation.scale)
        if not (
            np.array_equal(variation.mass_factors, self.dynamics.mass_factors)
            and np.array_equal(variation.inertia_factors, self.dynamics.inertia_factors)
        ):
            self.dynamics.set_factors(variation.mass_factors, variation.inertia_factors)
        self.dynamics.set_passive(variation.damping, variation.stiffness)
        self.variation = variation
        return resized

    # -- state access for tests, analysis and checkpoints --------------------------------------
    # The state is kept as plain floats (step() works on them); _q and _v are array views of it.
    _q, _v = _FloatsAsArray("_qf"), _FloatsAsArray("_vf")

    def get_state(self):
        return self._q, self._v

    def set_state(self, q, v, step_count=None):
        """Put the finger at (q, v), and with step_count at that step of the episode (0-1000).
        The sensors then read the new state, as at a reset."""
        self._q, self._v = check_state(q, v, (3,))
        if step_count is not None:
            self._k = check_step_count(step_count)
        self._ended = self._k >= tr.EPISODE_STEPS
        if self._sensors is not None:
            self._sensors = va.Sensors(self.variation, self.np_random, self._q, self._v)

    @property
    def step_count(self) -> int:
        return self._k

    def _obs(self):
        reading = self._qf + self._vf if self._sensors is None else self._sensors.reading
        extra = (self.dynamics.scale,) if self.observe_scale else ()
        j = 2 * min(self._k, _STEPS - 1)
        return np.array((*self._stream_flat[j : j + 2], *reading, *extra))

    # -- the Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise FingerRLError(f"unknown reset options {sorted(unknown)}; use {', '.join(RESET_OPTIONS)}")
        varied = {k: options[k] for k in va.OPTIONS if k in options}
        if varied:
            self._spec = self._spec.with_options(**varied)
        if "selector" in options:
            self._selector = tr.selector_weights(options["selector"])
            self._stream = tr.selector_stream(self._selector)
            self._stream_flat = self._stream.ravel().tolist()
        if self._apply(self._spec.draw(self.np_random)) or "selector" in options:
            self._refresh_targets()
        noise = nonnegative(options.get("init_noise", self.init_noise), "init_noise")
        self._q = start_state(self.np_random, noise)
        self._v = np.zeros(3)
        self._k = 0
        self._ended = False
        self._sensors = (
            None
            if self.variation.ideal_sensors
            else va.Sensors(self.variation, self.np_random, self._q, self._v)
        )
        self._joints = None if self.variation.ideal_joints else ac.Joint(self.variation)
        info = {
            "fingertip": self.dynamics.fingertip(self._q),
            "time": 0.0,
            "variation": self.variation.as_dict(),
        }
        return self._obs(), info

    def step(self, action):
        if self._ended or self._k >= _STEPS:
            raise FingerRLError("step() after the episode ended (terminated or truncated); call reset()")
        # Plain floats from here: at three components, numpy's per-call cost is most of a step.
        a0, a1, a2 = action_floats(action)
        sensors = self._sensors
        if sensors is not None:
            a0, a1, a2 = sensors.delay_action((a0, a1, a2))
        t0, t1, t2 = TORQUE_SCALE * a0, TORQUE_SCALE * a1, TORQUE_SCALE * a2
        joints = self._joints  # lag, friction, turned gravity, on plain floats too
        if joints is not None:  # the actuator's lag acts on the command, before the compensation
            t0, t1, t2 = joints.lagged(t0, t1, t2)
        if self.gravity_compensation:
            q = self._qf if joints is None else joints.turned(self._qf)
            g0, g1, g2 = self.dynamics.gravity(q).tolist()
            t0, t1, t2 = clip_torque(t0 + g0), clip_torque(t1 + g1), clip_torque(t2 + g2)
        if joints is None:
            self._qf, self._vf = self.dynamics.step_floats(self._qf, self._vf, (t0, t1, t2))
        else:
            self._qf, self._vf = joints.step(self.dynamics, self._qf, self._vf, (t0, t1, t2))
        (q0, q1, q2), (v0, v1, v2) = self._qf, self._vf
        self._k = k = self._k + 1
        x, y = fg.fingertip_1(q0, q1, q2, self._lengths)  # SPEC §2, and the error against this step's target
        j = 2 * k - 2
        tx, ty = self._target_flat[j], self._target_flat[j + 1]
        ex, ey = tx - x, ty - y
        error_norm = math.hypot(ex, ey)
        # the range rule and Eq. 14 or 11 (SPEC §5)
        failure, excess_norm, reward = reward_1(q0, q1, q2, error_norm)
        if failure and self.failure_cost == "steps_left":
            reward += float(failure_charge(k, self.discount))
        truncated = k >= _STEPS and not failure
        self._ended = failure or truncated
        j = 3 * k - 3
        desired = self._desired_flat
        vectors = np.array((x, y, tx, ty, ex, ey, t0, t1, t2, desired[j], desired[j + 1], desired[j + 2]))
        info = _step_info(k * _DT, vectors, error_norm, failure, excess_norm, reward)
        if sensors is None and not self.observe_scale:
            j = 2 * k if k < _STEPS else 2 * _STEPS - 2
            w0, w1 = self._stream_flat[j], self._stream_flat[j + 1]
            return np.array((w0, w1, q0, q1, q2, v0, v1, v2)), reward, failure, truncated, info
        if sensors is not None:
            sensors.observe(self._qf, self._vf)
        return self._obs(), reward, failure, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None

        if self._renderer is None:
            self._renderer = FingerRenderer()
        key = (id(self._selector), self.dynamics.scale)
        if getattr(self, "_path_key", None) != key:  # the desired path, once per selector and size
            self._path = tr.desired_fingertip(
                self._selector, np.linspace(0.0, tr.DURATION, 201), self.dynamics.lengths
            )
            self._path_key = key
        target = self._targets[min(self._k, tr.EPISODE_STEPS - 1)]
        return self._renderer.draw(
            self._q, self.dynamics.lengths, self._path, target, self._k * tr.CONTROL_DT
        )


# the manual, as a Gymnasium env's docstring is (see the class's own above)
FingerTrajectoryEnv.__doc__ = __doc__


def _step_info(time_s, vectors, error_norm, failure, excess_norm, reward) -> dict:
    """FingerTrajectoryEnv.step's info. `vectors` holds the step's fingertip, target, error
    vector, torque and desired angles (x, y, tx, ty, ex, ey, tau0-2, theta_d1-3): one allocation
    per step, of which the entries are views, so each step's info has arrays of its own."""
    return {
        "time": time_s,
        "fingertip": vectors[0:2],
        "target": vectors[2:4],
        "error": error_norm,
        "error_vector": vectors[4:6],
        "desired_angles": vectors[9:12],
        "torque": vectors[6:9],
        "failure": failure,
        "range_excess": excess_norm,
        "reward_tracking": 0.0 if failure else reward,
        "reward_failure": reward if failure else 0.0,
    }
