"""The hardware policy's C step (finger_rl.deploy.hwcsource for the default base, hwcpredicted for
base "computed-torque-predicted") run from Python, and held against the Python HardwarePolicy.

CHardware calls finger_hardware_reset/step/features through ctypes, its state a ctypes Structure
here of its base's layout (what `finger-rl serve` runs per 1 kHz step for a hardware policy). The
comparisons, on the same readings:

- replayed(..., forced=True): each C step starts from the Python policy's own state (load_state
  from its HardwareMemory), so each step's arithmetic is compared alone;
- replayed(..., forced=False): the C keeps its own state on the recorded readings (what it carries
  between steps); `check` (the export, serve's start-up) holds both to TOLERANCE_NM over
  CHECK_STEPS steps, the second at CHECK_TOLD;
- driven_episode against recorded_episode: each drives its own finger (closed loop).

recorded_episode(..., driver=...) records the policy on the readings of a finger another controller
drives; in_range_recording does so where the policy would leave the range (the predictor policy at
size 2, or with a 30 ms lag), with the default base's step as the driver unless told another.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from finger_rl.agents import hardware_policy as hp
from finger_rl.deploy import cstep, hwcpredicted
from finger_rl.deploy.hwcsource import FEATURES, HISTORY, RAW_DIM, STATE_FIELDS, STATUS
from finger_rl.errors import ExportError, FingerRLError
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import TORQUE_SCALE

CHECK_STEPS = 200
CHECK_TOLD = (1.0, 3, 10.0)  # the export's check: size 1, a 3 ms late encoder, a 10 ms lag
TOLERANCE_NM = 1e-5
_CTYPES = {"double": ctypes.c_double, "int": ctypes.c_int}


def _fields(fields) -> list:
    return [(name, _CTYPES[kind] * n if n > 1 else _CTYPES[kind]) for name, kind, n, _ in fields]


class HardwareState(ctypes.Structure):
    """finger_hardware_state of the default base, field for field (hwcsource.STATE_FIELDS)."""

    _fields_ = _fields(STATE_FIELDS)


class PredictedState(ctypes.Structure):
    """finger_hardware_state of base computed-torque-predicted (hwcpredicted.STATE_FIELDS)."""

    _fields_ = _fields(hwcpredicted.STATE_FIELDS)


# per base with a C step: its state struct and the network input's size
LAYOUTS = {
    hp.DEFAULT_BASE: (HardwareState, FEATURES),
    hp.PREDICTED_BASE: (PredictedState, hwcpredicted.FEATURES),
}


class CHardware:
    """The C step in a shared library (cbuild.build_shared) of a policy on `base` (LAYOUTS), through
    ctypes, with its state here.

    step() is the control loop's allocation-free call: fill self.raw, read self.out (float64
    buffers bound once: neither the reading nor the command is rounded to float32, a rounding the
    closed loop's gains would amplify); it returns the C's status."""

    def __init__(self, library, base: str = hp.DEFAULT_BASE):
        if base not in LAYOUTS:
            raise ExportError(f"a hardware policy on the {base!r} base has no C step")
        self.library, lib = library, ctypes.PyDLL(str(library))
        state, self.n_features = LAYOUTS[base]
        self.state = state()
        self.raw, self.out, self.x = (
            np.zeros(RAW_DIM, np.float64),
            np.zeros(3, np.float64),
            np.zeros(self.n_features, np.float32),
        )
        self._reset, self._step, self._features = (
            lib.finger_hardware_reset,
            lib.finger_hardware_step,
            lib.finger_hardware_features,
        )
        self._reset.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_double]
        self._reset.restype = ctypes.c_int
        for fn in (self._step, self._features):
            fn.argtypes, fn.restype = [ctypes.c_void_p] * 3, ctypes.c_int
        self._s, self._raw, self._out, self._x = (
            ctypes.addressof(self.state),
            self.raw.ctypes.data,
            self.out.ctypes.data,
            self.x.ctypes.data,
        )
        self.told = None  # (scale, delay, lag) of the last reset

    def reset(self, scale: float, observation_delay: int = 0, action_lag: float = 0.0):
        """A new episode; FingerRLError (one line) where the C refuses the values."""
        ok = isinstance(observation_delay, (int, np.integer)) and not isinstance(observation_delay, bool)
        if not ok or self._reset(self._s, float(scale), int(observation_delay), float(action_lag)) != 0:
            raise FingerRLError(
                f"the C hardware policy refuses scale {scale!r}, observation_delay "
                f"{observation_delay!r}, action_lag {action_lag!r}"
            )
        self.told = (float(scale), int(observation_delay), float(action_lag))

    def step(self) -> int:
        return self._step(self._s, self._raw, self._out)

    def __call__(self, raw) -> np.ndarray:
        """The torque (3,) N m for the raw observation (8,); NaN where the C refuses the step."""
        self.raw[:] = raw
        return self.out.astype(float) if self.step() == STATUS["OK"] else np.full(3, np.nan)

    def features(self, raw) -> np.ndarray:
        """The network input this step would use (not committed); NaN where refused."""
        self.raw[:] = raw
        if self._features(self._s, self._raw, self._x) != STATUS["OK"]:
            return np.full(self.n_features, np.nan)
        return self.x.astype(float)

    def load_state(self, snapshot: dict):
        """Set the state to a policy memory's (snapshot()), to start a step where it stands."""
        st = self.state
        for name, value in snapshot.items():
            if isinstance(value, np.ndarray):
                getattr(st, name)[:] = [float(v) for v in value.ravel()]
            else:
                setattr(st, name, value)


def snapshot(memory) -> dict:
    """A one-finger HardwareMemory's state as the C struct's fields (its history as the ring:
    the last d + 1 applied torques in slots 0..d, the newest in slot d); a PredictedMemory's as
    its struct's (predicted_snapshot)."""
    if isinstance(memory, hp.PredictedMemory):
        return predicted_snapshot(memory)
    d = int(memory.delays[0])
    ring = np.zeros((HISTORY, 3))
    ring[: d + 1] = memory.history[0, -(d + 1) :]
    none = memory.k == 0  # before the first step the memory has no observation yet
    return {
        "scale": float(memory.scales[0]),
        "delay": d,
        "lag_ms": float(memory.lags[0]),
        "alpha": float(memory.alpha[0]),
        "gain": float(memory.gain[0]),
        "fade_s": float(memory.fade_s[0]),
        "step": int(memory.k),
        "newest": d,
        "applied": memory.applied[0].copy(),
        "history": ring,
        "disturbance": memory.disturbance[0].copy(),
        "start": np.zeros(3) if none else memory.start[0].copy(),
        "previous_obs": np.zeros(RAW_DIM) if none else memory.previous_obs[0].copy(),
        "previous_weights": np.zeros(2) if none else memory.weights[0].copy(),
    }


def predicted_snapshot(memory) -> dict:
    """A one-finger PredictedMemory's state as hwcpredicted's struct fields (its histories newest
    first; the last observation, clipped, is what the estimate and the velocity changes read)."""
    none = memory.k == 0  # before the first step the memory has no observation yet
    return {
        "scale": float(memory.scales[0]),
        "delay": int(memory.delays[0]),
        "lag_ms": float(memory.lags[0]),
        "alpha": float(memory.alpha[0]),
        "step": int(memory.k),
        "applied": memory.applied[0].copy(),
        "history": memory.history[0, ::-1].copy(),
        "commands": memory.commands[0].copy(),
        "estimate": memory.estimate[0].copy(),
        "correction": memory.correction[0].copy(),
        "previous_obs": np.zeros(RAW_DIM) if none else memory.raw_previous[0].copy(),
        "changes": memory.changes.changes[:, 0].copy(),
    }


@dataclass
class Recording:
    """A Python HardwarePolicy's episode: what it read, gave and kept, step by step."""

    raw: np.ndarray  # (n, 8) the readings
    torques: np.ndarray  # (n, 3) N m
    states: list  # per step, its state before the step (snapshot)


def recorded_episode(
    policy, env, told: tuple, seed: int = 0, steps: int | None = None, driver=None
) -> Recording:
    """The Python HardwarePolicy driving `env`, told (scale, observation_delay, action_lag): its
    readings (float64, what the C is given), torques and states. driver: a callable raw (8,) ->
    action that drives the env instead (reset by the caller); the policy then steps on the
    readings of a finger it does not drive (its history is its own commands), all the same."""
    scale, delay, lag = told
    policy.reset(scale=scale, observation_delay=delay, action_lag=lag)
    rec = Recording(None, [], [])

    def act(raw):
        rec.states.append(snapshot(policy.memory))
        action = policy(raw)
        rec.torques.append(TORQUE_SCALE * action)
        return action if driver is None else driver(raw)

    rec.raw = cstep.episode(env, seed, steps or tr.EPISODE_STEPS, act, np.float64)
    rec.torques = np.array(rec.torques)
    return rec


def recorded_readings(policy, raw, told: tuple) -> Recording:
    """The Python HardwarePolicy, reset and told (scale, observation_delay, action_lag), stepping on
    the given readings (n, 8): e.g. a stream's from mid-episode, the finger moving at the first step
    (serve resets the policy at each cycle's start, wherever the finger is)."""
    scale, delay, lag = told
    policy.reset(scale=scale, observation_delay=delay, action_lag=lag)
    rec = Recording(np.array(raw, np.float64), [], [])
    for r in rec.raw:
        rec.states.append(snapshot(policy.memory))
        rec.torques.append(TORQUE_SCALE * policy(r))
    rec.torques = np.array(rec.torques)
    return rec


def driven_episode(controller: CHardware, env, told: tuple, seed: int = 0, steps: int | None = None):
    """The C step driving `env` on its own: (readings (n, 8), torques (n, 3) N m)."""
    controller.reset(*told)
    torques = []

    def act(raw):
        torques.append(controller(raw))
        return torques[-1] / TORQUE_SCALE

    return cstep.episode(env, seed, steps or tr.EPISODE_STEPS, act, np.float64), np.array(torques)


def replayed(controller: CHardware, rec: Recording, told: tuple, forced: bool = True) -> np.ndarray:
    """The C's torques (n, 3) on a recording's readings; forced: each step from the policy's state."""
    controller.reset(*told)
    torques = np.zeros((len(rec.raw), 3))
    for k, r in enumerate(rec.raw):
        if forced:
            controller.load_state(rec.states[k])
        torques[k] = controller(r)
    return torques


def in_range_recording(
    policy, make_env, told: tuple, steps: int | None = None, driver=None, seed: int = 0
) -> tuple[Recording, Recording]:
    """(a recording of `steps` steps, the policy's own episode): the Python policy driving the
    finger of make_env(), or, where it leaves the joint range first, stepping on the readings of a
    finger `driver` drives (a CHardware or a HardwarePolicy; default: the default base's Python
    step, HardwarePolicy.base_only(), which stays in range). The first is the second where the
    policy drove its own finger throughout; it is shorter than `steps` only where the driver's
    finger left the range too."""
    own = recorded_episode(policy, make_env(), told, seed, steps)
    if len(own.raw) == (steps or tr.EPISODE_STEPS):
        return own, own
    driver = hp.HardwarePolicy.base_only() if driver is None else driver
    if isinstance(driver, CHardware):
        driver.reset(*told)
        drive = lambda raw: driver(raw) / TORQUE_SCALE  # noqa: E731
    else:
        driver.reset(scale=told[0], observation_delay=told[1], action_lag=told[2])
        drive = driver
    return recorded_episode(policy, make_env(), told, seed, steps, driver=drive), own


@dataclass
class Check:
    """What `check` compared: at `told`, each C step from the Python policy's state (forced_nm)
    over `steps` steps; at CHECK_TOLD, the C on its own state over as many (own_state_nm)."""

    told: tuple
    steps: int
    own_steps: int  # the steps the Python policy drove its own finger at `told` before it left the range
    forced_nm: float
    own_state_nm: float

    @property
    def max_abs_diff_nm(self) -> float:
        return max(self.forced_nm, self.own_state_nm)

    def text(self) -> str:
        """What was compared and found, for the export's header and the messages."""
        s, d, lag = self.told
        readings = (
            "the policy driving its finger"
            if self.own_steps >= self.steps
            else f"the readings of a finger the default base drives (the policy's own left the range at step "
            f"{self.own_steps})"
        )
        cs, cd, clag = CHECK_TOLD
        own = "" if self.told == CHECK_TOLD else f" at size {cs:g}, delay {cd}, lag {clag:g} ms"
        return (
            f"{self.steps} steps of a swing stream at size {s:g}, delay {d}, lag {lag:g} ms, {readings}: "
            f"each C step from the Python policy's state max {self.forced_nm:.3g} N m; the C on its own "
            f"state{own} max {self.own_state_nm:.3g} N m"
        )


class UncheckedError(ExportError):
    """The C step could not be compared over enough steps at the told values (not a disagreement):
    the export refuses to write it; serve runs the Python policy instead (torque_sources)."""


def _compared(policy, told, steps, driver) -> tuple[Recording, Recording]:
    """in_range_recording on a swing stream at `told`; UncheckedError where it is shorter than `steps`."""
    scale, delay, lag = told
    make_env = lambda: FingerTrajectoryEnv("swing", scale, observation_delay=delay, action_lag=lag)  # noqa: E731
    rec, own = in_range_recording(policy, make_env, told, steps, driver)
    if len(rec.raw) < steps:
        raise UncheckedError(
            f"the C hardware policy could be compared over only {len(rec.raw)} of {steps} steps at size "
            f"{scale:g}, delay {delay}, lag {lag:g} ms (the policy's finger and the default base's leave "
            "the joint range); not checked"
        )
    return rec, own


def check(controller: CHardware, policy, told=CHECK_TOLD, steps: int = CHECK_STEPS, driver=None) -> Check:
    """The C step against the Python policy over `steps` steps of a swing stream with the told delay
    and lag (the env's too), on the policy's own finger or, where it leaves the range before, on
    the readings of the driver's (in_range_recording): each C step from the policy's state (replayed,
    forced), and, at CHECK_TOLD, the C on its own state (forced=False; at other told values the
    policy's own loop through its commands, on readings its commands do not move, can grow a
    float32 difference past TOLERANCE_NM, the Python policy's own too: the predictor policy's a
    1e-9 N m nudge to 0.1 N m at delays of 4 steps and more). ExportError (one line) beyond
    TOLERANCE_NM; UncheckedError (an ExportError) where fewer than `steps` steps could be compared."""
    told = (float(told[0]), int(told[1]), float(told[2]))
    rec, own = _compared(policy, told, steps, driver)
    forced = float(np.abs(replayed(controller, rec, told) - rec.torques).max())
    if told != CHECK_TOLD:
        rec = _compared(policy, CHECK_TOLD, steps, driver)[0]
    own_state = float(np.abs(replayed(controller, rec, CHECK_TOLD, forced=False) - rec.torques).max())
    result = Check(told, steps, len(own.raw), forced, own_state)
    if not (forced <= TOLERANCE_NM and own_state <= TOLERANCE_NM):
        raise ExportError(
            f"the C hardware policy disagrees with the Python one (> {TOLERANCE_NM:g} N m) over "
            f"{result.text()}"
        )
    return result
