"""The batched task, FingerTrajectoryVectorEnv: N fingers of FingerTrajectoryEnv stepped together
by the batched step (batched.BatchedDynamics: the C++ step for all N in one call where it is
built, else pin.abaInParallel). This docstring is its manual (and the class's docstring at run
time).

The same task as FingerTrajectoryEnv, and the same numbers to 1e-12 (tests check): each
finger has its own selector (constant or stream) and scale. Arguments as the single env,
with `selectors` and `scales` lists (or one value for all), plus `num_envs` and
`autoreset_mode`. One (1000, 2) array is one stream for every finger; an (N, 1000, 2) array
or a list gives each finger its own (a list of N selectors is per finger, even 1000 weight
pairs for 1000 fingers).

Also as the single env: failure_cost, discount and gravity_compensation (the learnable
variant), observe_scale. num_envs must be a whole number >= 1. `backend="lagrange"` steps the
fingers with the paper's closed-form equations instead of ABA: the env 2.5-3.7x faster at
N = 1024 (slower below about 64 fingers), equal to the "aba" numbers to 1e-10 over closed-loop
episodes rather than bit for bit (batched.py).

The variation options of the single env (mass_factors, ..., action_delay, action_lag,
joint_friction, gravity_angle; finger_rl.sim.actuator) are one value or
range for every finger; each finger draws its ranges from its own generator (finger i of a
vector env reset with seed s draws as a single env reset with seed s + i). Per-finger
values: `finger_options`, a list of N dicts of those options (and "scale"), e.g.
`finger_options=[{"mass_factors": (1, 1, 1.2)}, {}, {"action_delay": 1}]`. The episode's
values are `variations` (a list) and `info["variation"]` at reset.

Autoreset follows Gymnasium 1.x. The default is AutoresetMode.NEXT_STEP, as SyncVectorEnv:
the step after a sub-env ends resets it and returns its first observation with reward 0 and
terminated = truncated = False. With AutoresetMode.SAME_STEP the reset happens in the step
that ends the episode: the returned observation is the new episode's first, and
info["final_obs"] / info["final_info"] (masked by info["_final_obs"]) hold the last one.
`reset(options={"selector": [...], "scale": [...], "reset_mask": [...], ...})` reconfigures
the fingers (the variation options and finger_options too).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import actuator as ac
from finger_rl.sim import variations as va
from finger_rl.sim.batched import BatchedDynamics
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import RESET_OPTIONS, FingerTrajectoryEnv
from finger_rl.tasks.env_checks import (
    TORQUE_SCALE,
    check_action,
    check_learnable,
    check_state,
    check_step_count,
    nonnegative,
    observation_space,
    start_state,
)
from finger_rl.tasks.reward import batch_reward
from finger_rl.tasks.trajectory import waypoint_targets


class FingerTrajectoryVectorEnv(VectorEnv):
    """N fingers stepped together by the batched step (batched.BatchedDynamics), the same
    task and numbers as FingerTrajectoryEnv. The manual is this module's docstring, which is
    also this class's at run time (set below the class).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs=1,
        selectors="sinusoidal",
        scales=1.0,
        inertia=None,
        integrator=DEFAULT_INTEGRATOR,
        finger: fg.Finger | None = None,
        damping=(0.0, 0.0, 0.0),
        stiffness=(0.0, 0.0, 0.0),
        init_noise=0.0,
        autoreset_mode=AutoresetMode.NEXT_STEP,
        threads=None,
        selector=None,
        scale=None,
        finger_options=None,
        observe_scale=False,
        failure_cost="paper",
        discount=0.99,
        gravity_compensation=False,
        render_mode=None,
        max_episode_steps=None,
        backend="aba",
        **variation,
    ):
        self.num_envs, self.autoreset_mode = _checked(
            num_envs, render_mode, max_episode_steps, autoreset_mode
        )
        self.render_mode = None
        self.failure_cost, self.discount = check_learnable(failure_cost, discount)
        self.gravity_compensation = bool(gravity_compensation)
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        selectors = selectors if selector is None else selector  # make_vec passes the single env's names
        scales = scales if scale is None else scale
        common = [va.VariationSpec(damping=damping, stiffness=stiffness, **variation)] * self.num_envs
        self._specs = reconfigured(
            common, range(self.num_envs), {"scale": scales, "finger_options": finger_options}
        )
        centers = [spec.center() for spec in self._specs]  # the finger before the first reset
        self.finger = fg.PAPER_FINGER if finger is None else finger
        self.dynamics = BatchedDynamics(
            self.num_envs,
            self.finger,
            inertia,
            integrator,
            [c.scale for c in centers],
            threads=threads,
            backend=backend,
        )
        self.variations = [None] * self.num_envs
        self._ideal_joints = np.ones(self.num_envs, dtype=bool)  # each finger's variations.ideal_joints
        self._joints = ac.Joints(self.num_envs)  # lag, friction, turned gravity (finger_rl.sim.actuator)
        self._apply(range(self.num_envs), centers)
        self.init_noise = nonnegative(init_noise, "init_noise")
        self.observe_scale = bool(observe_scale)
        self._env_kwargs = dict(
            inertia=inertia,
            integrator=integrator,
            finger=self.finger,
            init_noise=init_noise,
            observe_scale=self.observe_scale,
            failure_cost=failure_cost,
            discount=discount,
            gravity_compensation=gravity_compensation,
        )
        self.single_action_space = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
        self.single_observation_space = observation_space(self.observe_scale)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._selectors = [None] * self.num_envs
        self._streams = np.empty((self.num_envs, tr.EPISODE_STEPS, 2))
        self._targets = np.empty((self.num_envs, tr.EPISODE_STEPS, 2))
        self._set_selectors(np.arange(self.num_envs), per_finger(selectors, "selector", self.num_envs))
        self._refresh_targets(np.arange(self.num_envs))
        self._q = np.tile(fg.REST, (self.num_envs, 1))
        self._v = np.zeros((self.num_envs, 3))
        self._k = np.zeros(self.num_envs, dtype=np.int64)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._sensors = [None] * self.num_envs
        self._sensed = np.zeros(self.num_envs, dtype=bool)  # fingers with noisy or delayed sensors
        self._acting_late = np.zeros(self.num_envs, dtype=bool)  # fingers with an action delay
        self._rngs = None

    def _set_selectors(self, idx, selectors):
        for i in idx:
            self._selectors[i] = tr.selector_weights(selectors[i])
            self._streams[i] = tr.selector_stream(self._selectors[i])

    def _refresh_targets(self, idx):
        for i in idx:
            self._targets[i] = waypoint_targets(self._selectors[i], self.dynamics.lengths[i])

    def _apply(self, idx, variations) -> np.ndarray:
        """Make fingers idx the ones `variations` describe; which of them changed size."""
        scales = self.dynamics.scales.copy()
        for i, variation in zip(idx, variations, strict=True):
            if variation is self.variations[i]:
                continue  # the same fixed finger again
            scales[i] = variation.scale
            self.dynamics.set_finger(
                i, variation.mass_factors, variation.inertia_factors, variation.damping, variation.stiffness
            )
            self.variations[i] = variation
            self._joints.set(i, variation)
            self._ideal_joints[i] = variation.ideal_joints
        self._joints_on = not bool(self._ideal_joints.all())
        resized = scales != self.dynamics.scales
        if resized.any():
            self.dynamics.set_scales(scales)
        return resized

    @property
    def scales(self):
        return self.dynamics.scales.copy()

    @property
    def selectors(self):
        """Each finger's selector: an (N, 2) array of weights when all are constant, else a list
        of (2,) weights or (1000, 2) streams."""
        if any(tr.is_stream(w) for w in self._selectors):
            return [w.copy() for w in self._selectors]
        return np.stack(self._selectors)

    def sub_env(self, i) -> FingerTrajectoryEnv:
        """A single env configured like finger i (for the env checker and for comparisons)."""
        return FingerTrajectoryEnv(
            selector=self._selectors[i], **self._specs[i].given_options(), **self._env_kwargs
        )

    def get_state(self):
        return self._q.copy(), self._v.copy()

    def set_state(self, q, v, step_count=None):
        """Put the fingers at (q, v), each (N, 3), and with step_count (one or N whole numbers)
        at those steps of their episodes."""
        self._q, self._v = check_state(
            np.reshape(q, (self.num_envs, 3)), np.reshape(v, (self.num_envs, 3)), (self.num_envs, 3)
        )
        if step_count is not None:
            counts = np.broadcast_to(np.asarray(step_count, dtype=object), (self.num_envs,))
            self._k = np.array([check_step_count(k) for k in counts], dtype=np.int64)
        for i, sensors in enumerate(self._sensors):
            if sensors is not None:
                self._sensors[i] = va.Sensors(self.variations[i], self._rngs[i], self._q[i], self._v[i])

    @property
    def step_counts(self):
        return self._k.copy()

    def _obs(self):
        weights = self._streams[np.arange(self.num_envs), np.minimum(self._k, tr.EPISODE_STEPS - 1)]
        reading = np.concatenate([self._q, self._v], axis=1)
        if self._sensed.any():
            sensed = np.flatnonzero(self._sensed)
            reading[sensed] = [self._sensors[i].reading for i in sensed.tolist()]
        extra = (self.dynamics.scales[:, None],) if self.observe_scale else ()
        return np.concatenate([weights, reading, *extra], axis=1)

    def _reset_envs(self, idx, options=None):
        options = dict(options or {})
        resized = np.zeros(self.num_envs, dtype=bool)
        self._specs = reconfigured(self._specs, idx, options)
        if "selector" in options:
            self._set_selectors(idx, per_finger(options["selector"], "selector", self.num_envs))
            resized[idx] = True
        noise = nonnegative(options.get("init_noise", self.init_noise), "init_noise")
        drawn = []
        for i in idx:  # each finger's draws in the single env's order: variation, start, sensors
            rng = self._rngs[i]
            drawn.append(self._specs[i].draw(rng))
            self._q[i] = start_state(rng, noise)
            self._sensors[i] = (
                None if drawn[-1].ideal_sensors else va.Sensors(drawn[-1], rng, self._q[i], np.zeros(3))
            )
            self._sensed[i] = self._sensors[i] is not None
            self._acting_late[i] = self._sensed[i] and drawn[-1].action_delay > 0
        resized |= self._apply(idx, drawn)
        self._v[idx] = 0.0
        self._joints.restart(idx)
        self._refresh_targets(np.flatnonzero(resized))
        self._k[idx] = 0
        self._needs_reset[idx] = False

    def reset(self, *, seed=None, options=None):
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS) - {"reset_mask", "finger_options"}
        if unknown:
            raise FingerRLError(
                f"unknown reset options {sorted(unknown)}; use "
                f"{', '.join(RESET_OPTIONS)}, finger_options, reset_mask"
            )
        if seed is not None or self._rngs is None:
            self._rngs = generators(seed, self.num_envs)
            self._np_random = self._rngs[0]
        mask = options.pop("reset_mask", None)
        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(np.asarray(mask, bool))
        self._reset_envs(idx, options)
        return self._obs(), {"variation": [self.variations[i].as_dict() for i in range(self.num_envs)]}

    def step(self, actions):
        a = check_action(actions, (self.num_envs, 3))
        resetting = self._needs_reset.copy()
        active = ~resetting
        delayed = np.flatnonzero(self._sensed & active) if self._sensed.any() else ()
        for i in np.flatnonzero(self._acting_late & active):  # the others' delay_action returns a as it is
            a[i] = self._sensors[i].delay_action(a[i])
        tau = TORQUE_SCALE * a
        joints = self._joints if self._joints_on else None
        if joints is not None:  # the actuator's lag acts on the command, before the compensation
            tau = joints.lagged(tau, active)
        if self.gravity_compensation:
            g = (
                self.dynamics.gravity(self._q)
                if joints is None
                else joints.gravity(self.dynamics.gravity, self._q)
            )
            tau = np.clip(tau + g, -TORQUE_SCALE, TORQUE_SCALE)
        if joints is None:
            q, v = self.dynamics.step(self._q, self._v, tau)
        else:
            d = self.dynamics
            q, v = joints.step(d.step, d.aba, d.damping, d.stiffness, self._q, self._v, tau)
        self._q[active], self._v[active] = q[active], v[active]
        self._k[active] += 1
        if len(delayed):
            va.Sensors.observe_all(
                [self._sensors[i] for i in delayed.tolist()], self._q[delayed], self._v[delayed]
            )
        k = np.maximum(self._k, 1)
        tip = self.dynamics.fingertip(self._q)
        target = self._targets[np.arange(self.num_envs), k - 1]
        error = target - tip
        error_norm = np.hypot(error[:, 0], error[:, 1])
        failure, excess_norm, reward = batch_reward(
            self._q, error_norm, active, self._k, self.failure_cost, self.discount
        )
        terminated = failure.copy()
        truncated = (self._k >= tr.EPISODE_STEPS) & ~terminated & active
        t = self._k * tr.CONTROL_DT
        info = {
            "time": t,
            "fingertip": tip,
            "target": target,
            "error": error_norm,
            "torque": tau,
            "failure": failure,
            "range_excess": np.where(failure, excess_norm, 0.0),
        }
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            if resetting.any():
                self._reset_envs(np.flatnonzero(resetting))
                reward[resetting] = 0.0
                info["error"] = np.where(resetting, 0.0, error_norm)
            self._needs_reset = done
            return self._obs(), reward, terminated, truncated, info
        # SAME_STEP
        if done.any():
            final_obs = self._obs()
            info["final_obs"] = final_obs
            info["_final_obs"] = done
            info["final_info"] = {
                key: value.copy() for key, value in info.items() if isinstance(value, np.ndarray)
            }
            self._reset_envs(np.flatnonzero(done))
        return self._obs(), reward, terminated, truncated, info


# the manual, as FingerTrajectoryEnv's (see the class's own above)
FingerTrajectoryVectorEnv.__doc__ = __doc__


def generators(seed, n):
    """Each finger's random generator for a reset with `seed`: None (fresh entropy), one whole
    number s (finger i draws as a single env reset with seed s + i), or a list of n seeds."""
    seeds = [None] * n if seed is None else (list(seed) if np.ndim(seed) else [seed + i for i in range(n)])
    return [np.random.default_rng(s) for s in seeds]


def reconfigured(specs, idx, options):
    """The specs with a reset's options in force for the fingers idx: "scale" (one or N values),
    the other variation options (one value for every finger) and finger_options (one dict each)."""
    specs, options = list(specs), dict(options)
    if "scale" in options:
        scales = per_finger(options.pop("scale"), "scale", len(specs))
        for i in idx:
            specs[i] = specs[i].with_options(scale=scales[i])
    varied = {k: options[k] for k in va.OPTIONS if k in options}
    if varied:
        for i in idx:
            specs[i] = specs[i].with_options(**varied)
    return with_finger_options(specs, idx, options.get("finger_options"))


def per_finger(value, what, n):
    """One value for every one of n fingers, or a list of n values. A selector is one value
    when it is a name or a pair of numbers."""
    # (no np.ndim on lists: a list mixing names and weight pairs is ragged)
    single = (
        isinstance(value, (str, Path))
        or not isinstance(value, (list, tuple, np.ndarray))
        or (isinstance(value, np.ndarray) and value.ndim == 0)
    )
    if what == "selector" and not single:
        # a list of n selectors is per finger even when it is also a (1000, 2) stream's shape
        # (1000 weight pairs for 1000 fingers); only an array of that shape is one stream
        listed = (
            isinstance(value, (list, tuple))
            and len(value) == n
            and all(isinstance(v, (str, Path)) or np.ndim(v) > 0 for v in value)
        )
        single = not listed and _one_selector(value)
    if single:
        return [value] * n
    value = list(value)
    if len(value) != n:
        raise FingerRLError(f"{what} must be one value or {n} values, got {len(value)}")
    return value


def with_finger_options(specs, idx, finger_options):
    """The specs with finger i's own options (finger_options, a list of one dict per finger) for i in idx."""
    specs = list(specs)
    if finger_options is None:
        return specs
    if (
        not isinstance(finger_options, (list, tuple))
        or len(finger_options) != len(specs)
        or not all(isinstance(d, dict) for d in finger_options)
    ):
        raise va.VariationError(f"finger_options must be a list of {len(specs)} dicts of variation options")
    for i in idx:
        specs[i] = specs[i].with_options(**finger_options[i])
    return specs


def _checked(num_envs, render_mode, max_episode_steps, autoreset_mode):
    """(num_envs, autoreset_mode) of the vector env's constructor, or a one-line FingerRLError."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise FingerRLError(f"num_envs must be a whole number >= 1, got {num_envs!r}")
    if render_mode is not None:
        raise FingerRLError(
            f"the batched env does not render (render_mode={render_mode!r}); render a sub_env(i)"
        )
    if max_episode_steps not in (None, tr.EPISODE_STEPS):  # gymnasium.make_vec passes the spec's
        raise FingerRLError(
            f"an episode is {tr.EPISODE_STEPS} steps; "
            f"max_episode_steps={max_episode_steps!r} is not supported"
        )
    try:
        mode = AutoresetMode(autoreset_mode)
    except ValueError:
        mode = None
    if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
        raise FingerRLError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode!r}")
    return int(num_envs), mode


def _one_selector(value) -> bool:
    """Whether a list or array is one selector (two weights or a (1000, 2) stream) rather than
    one per finger. A list mixing names and weights is per finger."""
    try:
        shape = np.shape(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        return False
    return shape in ((2,), (tr.EPISODE_STEPS, 2))
