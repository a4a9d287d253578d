"""A finger that is not quite the model: per-episode variations of the finger and its sensors.

Each option is a fixed value or a range drawn from at every reset (domain randomisation), from
the env's own generator (`self.np_random`; in the batched env each finger's own):

| option            | fixed value                     | range (drawn at reset)                   | unit      |
|-------------------|---------------------------------|------------------------------------------|-----------|
| scale             | s in [0.5, 2]                   | (lo, hi): U(lo, hi)                      | -         |
| mass_factors      | a factor or three (per phalanx) | (lo, hi): U(lo, hi) per phalanx or three | -         |
| inertia_factors   |   (proximal, medial, distal)    |   (lo, hi) pairs, shape (3, 2)           | -         |
| damping           | preset name, one value or three | (lo, hi), each end a preset, a value or  | N m s/rad |
| stiffness         |   (MCP, PIP, DIP)               |   three: U(lo_j, hi_j) per joint         | N m/rad   |
| angle_noise       | std >= 0                        | (lo, hi): U(lo, hi)                      | rad       |
| velocity_noise    | std >= 0                        | (lo, hi): U(lo, hi)                      | rad/s     |
| observation_delay | whole steps >= 0                | (lo, hi): integers lo..hi                | steps     |
| action_delay      | whole steps >= 0                | (lo, hi): integers lo..hi                | steps     |
| action_lag        | time constant in [0, 30]        | (lo, hi): U(lo, hi)                      | ms        |
| joint_friction    | one value or three, [0, 5e-3]   | (lo, hi) per joint, or three (lo, hi)    | N m       |
| gravity_angle     | angle in [-pi, pi]              | (lo, hi): U(lo, hi)                      | rad       |

A mass factor scales a phalanx's mass, its COM kept; an inertia factor scales its rotational
inertia about the COM. `("none", "physiological")` draws each joint's damping or stiffness
between zero and the physiological preset (finger.PASSIVE_PRESETS). Ranges are drawn in the
order of the table, and only ranges draw, so a finger without ranges draws nothing.

The sensors (class Sensors): each observed angle and velocity gets Gaussian noise of the
episode's std, then the observation is delayed by observation_delay steps (before the episode
the sensors read the start). The action of step k is applied at step k + action_delay; in the
steps before that the first action acts (the actuator holds the first command; zero torque
would let the finger, at rest on the lower edge, leave its range at step 1). observation_delay is
at most OBSERVATION_DELAY_MAX (10) steps, action_delay at most DELAY_MAX.

The actuator and the joints (finger_rl.sim.actuator; the envs apply them around the dynamics
step, so the C++ step is the same with or without them):
- action_lag tau (ms): a first-order motor and gearbox. Each 1 ms step the applied torque moves
  u <- u + (1 - exp(-1/tau)) (u_cmd - u), from u = 0 at reset; u_cmd is the command after
  action_delay, before the gravity compensation is added; tau = 0 is no lag (u = u_cmd).
- joint_friction f (N m per joint): Coulomb friction in the gearbox, stick-slip
  (coulomb_friction below).
- gravity_angle phi (rad): gravity turned by phi in the finger's plane (counterclockwise: 0 is
  along -y0, pi/2 along +x0). Every joint axis is normal to the plane, so the inertia and
  Coriolis terms do not depend on theta1, and the finger under the turned gravity is the model
  at theta1 - phi: the step runs there and adds phi back (the joint-1 stiffness, which would
  see the shift, gets the constant torque -k1 phi that undoes it).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg

FACTOR_MAX = 10.0  # mass and inertia factors in (0, FACTOR_MAX]
DELAY_MAX = 100  # steps
OBSERVATION_DELAY_MAX = 10  # steps: an encoder's few ms, and the calibration's largest
LAG_MAX_MS = 30.0  # a DC motor and gearbox: 10-30 ms
FRICTION_MAX = 5e-3  # N m, gearbox Coulomb friction (5 % of the 0.1 N m effort limit)
# std, rad and rad/s: far inside the observation bounds
NOISE_MAX = {"angle_noise": 0.1, "velocity_noise": 100.0}
OPTIONS = (
    "scale",
    "mass_factors",
    "inertia_factors",
    "damping",
    "stiffness",
    "angle_noise",
    "velocity_noise",
    "observation_delay",
    "action_delay",
    "action_lag",
    "joint_friction",
    "gravity_angle",
)


class VariationError(FingerRLError, ValueError):
    """A finger or sensor variation option that is not a valid value or range."""


@dataclass(frozen=True)
class Variation:
    """One episode's finger and sensors: the values drawn at reset (or the fixed ones)."""

    scale: float = 1.0
    mass_factors: np.ndarray = field(default_factory=lambda: np.ones(3))
    inertia_factors: np.ndarray = field(default_factory=lambda: np.ones(3))
    damping: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N m s/rad
    stiffness: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N m/rad
    angle_noise: float = 0.0  # rad, std
    velocity_noise: float = 0.0  # rad/s, std
    observation_delay: int = 0  # steps
    action_delay: int = 0  # steps
    action_lag: float = 0.0  # ms, the actuator's time constant (0: none)
    joint_friction: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N m, Coulomb
    gravity_angle: float = 0.0  # rad, gravity turned in the plane

    @property
    def ideal_joints(self) -> bool:
        """No actuator lag, no friction and gravity along -y0: the env can skip finger_rl.sim.actuator."""
        return self.action_lag == 0 and self.gravity_angle == 0 and not np.any(self.joint_friction)

    @property
    def ideal_sensors(self) -> bool:
        """No noise and no delay: the env can skip its sensor model."""
        return (
            self.angle_noise == 0
            and self.velocity_noise == 0
            and self.observation_delay == 0
            and self.action_delay == 0
        )

    def as_dict(self) -> dict:
        """Plain numbers and lists (for info, logs and JSON)."""
        return {
            f.name: (
                getattr(self, f.name).tolist()
                if isinstance(getattr(self, f.name), np.ndarray)
                else getattr(self, f.name)
            )
            for f in fields(self)
        }


def _array(value, what):
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise VariationError(f"{what} must be numbers or a range (lo, hi), got {value!r}") from None


def _per_joint_option(value, what, one, in_bounds, bounds):
    """One value or three (per joint or phalanx), a range (lo, hi) or three ranges, each within
    in_bounds (bounds: its words for the error): a (3,) array or a _range of (3,) arrays."""
    arr = _array(value, what)
    if arr.shape not in ((), (3,), (2,), (3, 2)):
        raise VariationError(f"{what} must be {one}, a range (lo, hi) or three ranges, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or not np.all(in_bounds(arr)):
        raise VariationError(f"{what} must be {bounds}, got {value!r}")
    if arr.shape in ((), (3,)):
        return np.broadcast_to(arr, (3,)).copy()
    lo, hi = (
        (np.full(3, arr[0]), np.full(3, arr[1]))
        if arr.shape == (2,)
        else (arr[:, 0].copy(), arr[:, 1].copy())
    )
    return _range(lo, hi, what, value)


def _factor_option(value, what):
    return _per_joint_option(
        value,
        what,
        "one factor, three (per phalanx)",
        lambda a: (a > 0) & (a <= FACTOR_MAX),
        f"finite factors in (0, {FACTOR_MAX:g}]",
    )


def _range(lo, hi, what, value):
    if np.any(np.asarray(lo) > np.asarray(hi)):
        raise VariationError(f"{what} range must have lo <= hi, got {value!r}")
    return (lo, hi)


def _passive_option(value, what):
    is_pair = isinstance(value, (list, tuple)) and len(value) == 2
    if not is_pair:
        return fg.passive_values(value, what)
    lo, hi = (fg.passive_values(end, what) for end in value)
    return _range(lo, hi, what, value)


def _noise_option(value, what, unit):
    arr = _array(value, what)
    if (
        arr.shape not in ((), (2,))
        or not np.all(np.isfinite(arr))
        or np.any(arr < 0)
        or np.any(arr > NOISE_MAX[what])
    ):
        raise VariationError(
            f"{what} must be a std in [0, {NOISE_MAX[what]:g}] "
            f"{unit} or a range (lo, hi) of them, got {value!r}"
        )
    return float(arr) if arr.shape == () else _range(float(arr[0]), float(arr[1]), what, value)


def _delay_option(value, what, most=DELAY_MAX):
    ends = value if isinstance(value, (list, tuple)) and len(value) == 2 else None
    for x in ends or (value,):
        if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or not 0 <= x <= most:
            raise VariationError(
                f"{what} must be whole steps in [0, {most}] or a range (lo, hi) of them, got {value!r}"
            )
    return int(value) if ends is None else _range(int(ends[0]), int(ends[1]), what, value)


def _bounded_option(value, what, lo, hi, unit):
    """One number in [lo, hi] or a range (lo, hi) of them (action_lag, gravity_angle)."""
    arr = _array(value, what)
    if arr.shape not in ((), (2,)) or not np.all(np.isfinite(arr)) or np.any(arr < lo) or np.any(arr > hi):
        raise VariationError(
            f"{what} must be a number in [{lo:g}, {hi:g}] {unit} or a range (lo, hi) of them, got {value!r}"
        )
    return float(arr) if arr.shape == () else _range(float(arr[0]), float(arr[1]), what, value)


def _friction_option(value):
    """joint_friction: one value or three (per joint), a range (lo, hi) or three, in [0, FRICTION_MAX] N m."""
    return _per_joint_option(
        value,
        "joint_friction",
        "one value, three (per joint)",
        lambda a: (a >= 0) & (a <= FRICTION_MAX),
        f"finite values in [0, {FRICTION_MAX:g}] N m",
    )


def _scale_option(value):
    if isinstance(value, (list, tuple, np.ndarray)) and np.shape(value) == (2,):
        lo, hi = (fg.validate_scale(x) for x in value)
        return _range(lo, hi, "scale", value)
    return fg.validate_scale(value)


_PARSERS = {
    "scale": _scale_option,
    "mass_factors": lambda v: _factor_option(v, "mass_factors"),
    "inertia_factors": lambda v: _factor_option(v, "inertia_factors"),
    "damping": lambda v: _passive_option(v, "damping"),
    "stiffness": lambda v: _passive_option(v, "stiffness"),
    "angle_noise": lambda v: _noise_option(v, "angle_noise", "rad"),
    "velocity_noise": lambda v: _noise_option(v, "velocity_noise", "rad/s"),
    "observation_delay": lambda v: _delay_option(v, "observation_delay", OBSERVATION_DELAY_MAX),
    "action_delay": lambda v: _delay_option(v, "action_delay"),
    "action_lag": lambda v: _bounded_option(v, "action_lag", 0.0, LAG_MAX_MS, "ms"),
    "joint_friction": _friction_option,
    "gravity_angle": lambda v: _bounded_option(v, "gravity_angle", -np.pi, np.pi, "rad"),
}


class VariationSpec:
    """The options as given, validated: for each, a fixed value or a (lo, hi) range."""

    def __init__(self, **options):
        unknown = set(options) - set(OPTIONS)
        if unknown:
            raise VariationError(f"unknown variation options {sorted(unknown)}; use {', '.join(OPTIONS)}")
        self._given = dict(options)
        self._parsed = {name: _PARSERS[name](value) for name, value in options.items()}
        self.randomized = any(isinstance(v, tuple) for v in self._parsed.values())
        self._fixed = None if self.randomized else self.center()

    def with_options(self, **options) -> VariationSpec:
        """A copy with some options replaced."""
        return VariationSpec(**{**self._given, **options})

    def given_options(self) -> dict:
        """The options as given (to build a single env like this finger)."""
        return dict(self._given)

    def draw(self, rng) -> Variation:
        """This episode's values: ranges drawn from rng (in OPTIONS order), fixed ones as they are.
        Without ranges it is the same Variation object at every draw (so a reset can skip it)."""
        if self._fixed is not None:
            return self._fixed
        out = {}
        for name in OPTIONS:
            if name not in self._parsed:
                continue
            value = self._parsed[name]
            if isinstance(value, tuple):
                lo, hi = value
                if name.endswith("delay"):
                    value = int(rng.integers(lo, hi + 1))
                elif np.ndim(lo):
                    value = rng.uniform(lo, hi)
                else:
                    value = float(rng.uniform(lo, hi))
            out[name] = value.copy() if isinstance(value, np.ndarray) else value
        return Variation(**out)

    def center(self) -> Variation:
        """The fixed values, and the middle of each range (the finger before the first reset)."""
        out = {}
        for name, value in self._parsed.items():
            if isinstance(value, tuple):
                mid = (np.asarray(value[0], float) + np.asarray(value[1], float)) / 2
                value = int(value[0]) if name.endswith("delay") else (mid if mid.ndim else float(mid))
            out[name] = value
        return Variation(**out)


class Sensors:
    """One finger's sensor noise and observation and action delays for one episode, on plain
    floats (a reading is a list of 6: theta then theta_dot)."""

    def __init__(self, variation: Variation, rng, q, v):
        self.rng = rng
        self.angle_noise, self.velocity_noise = variation.angle_noise, variation.velocity_noise
        # both noises: the six standard deviations, for Sensors.observe_all's one draw of six
        self._sigma = (
            np.array([self.angle_noise] * 3 + [self.velocity_noise] * 3)
            if self.angle_noise > 0 and self.velocity_noise > 0
            else None
        )
        first = self.measure(q, v)
        self._readings = deque(
            [first] * (variation.observation_delay + 1), maxlen=variation.observation_delay + 1
        )
        self._action_delay = variation.action_delay
        self._actions = None  # filled at the first action

    def measure(self, q, v) -> list:
        """(theta, theta_dot) as the sensors read them, 6 floats."""
        reading = np.asarray(q, float).tolist() + np.asarray(v, float).tolist()
        if self.angle_noise > 0:
            n0, n1, n2 = self.rng.normal(0.0, self.angle_noise, 3).tolist()
            reading[0] += n0
            reading[1] += n1
            reading[2] += n2
        if self.velocity_noise > 0:
            n0, n1, n2 = self.rng.normal(0.0, self.velocity_noise, 3).tolist()
            reading[3] += n0
            reading[4] += n1
            reading[5] += n2
        return reading

    def observe(self, q, v) -> list:
        """Record the state reached and return the reading the observation shows."""
        self._readings.append(self.measure(q, v))
        return self._readings[0]

    @property
    def reading(self) -> list:
        return self._readings[0]

    def delay_action(self, action) -> tuple:
        """The action to apply now: the one given action_delay steps ago. Before that the first
        action acts: the actuator holds the first command until the delayed ones arrive (zero
        torque would drop the finger out of its range at step 1, rest being on the edge)."""
        if not self._action_delay:
            return action
        action = tuple(np.asarray(action, float).tolist())  # a copy: the caller may reuse its array
        if self._actions is None:
            self._actions = deque([action] * self._action_delay)
        self._actions.append(action)
        return self._actions.popleft()

    @staticmethod
    def observe_all(sensors, q, v) -> None:
        """Sensors.observe(q[j], v[j]) for each of `sensors` (a list, one finger's Sensors each; q, v
        (M, 3)), with the same numbers: each finger's generator makes the draws its own observe
        would, in the same order. A finger with both noises takes its six as one standard-normal
        draw scaled by its deviations, 0 + sigma z, which is normal(0, sigma)'s arithmetic, and its
        reading is the state plus them, element by element as measure adds them; one numpy sum for
        all such fingers instead of a Python one per finger (the batched env's step)."""
        both = [j for j, s in enumerate(sensors) if s._sigma is not None]
        if both:
            z = np.empty((len(both), 6))
            for row, j in zip(z, both, strict=True):  # each generator draws its six into its row
                sensors[j].rng.standard_normal(out=row)
            sigma = np.array([sensors[j]._sigma for j in both])
            readings = (np.concatenate([q[both], v[both]], axis=1) + (0.0 + sigma * z)).tolist()
            for j, reading in zip(both, readings, strict=True):
                sensors[j]._readings.append(reading)
        if len(both) < len(sensors):
            chosen = set(both)
            for j, s in enumerate(sensors):
                if j not in chosen:
                    s.observe(q[j], v[j])
