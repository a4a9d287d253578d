"""The generalist's C step (finger_rl.deploy.ccontroller) run from Python, and held against the
Python policy.

CController calls finger_controller_reset/step/inputs through ctypes, its state a ctypes
Structure here (what `finger-rl serve` runs per 1 kHz step for a generalist). The comparisons:

- replayed(..., forced=True): on a recording of the Python policy's episode, each C step starts
  from the Python policy's own state (the struct is the caller's: load_state), so each step's
  arithmetic is compared alone; what `check` (the export, serve's start-up) holds to 1e-5 N m;
- replayed(..., forced=False): the C keeps its own state on the same readings. The disturbance
  estimate then integrates the two's float32-level action differences with nothing to pull it
  back (the readings do not answer the torque), and a policy with a high gain on its own state
  runs away from the recording: this shows the estimate's open loop, it is no parity test;
- saved_state after a forced step against the Python policy's next state: the state update
  (clock, last action, last observation, disturbance estimate) step by step;
- driven_episode against recorded_episode: each drives its own finger (closed loop); the
  finger's response closes the estimate's loop, and the two fingers move alike.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np

from finger_rl.deploy.ccontroller import INPUTS, RAW_DIM, STATE_FIELDS, STATUS
from finger_rl.errors import ExportError, ScaleError
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import TORQUE_SCALE

CHECK_STEPS = 200
TOLERANCE_NM = 1e-5
_CTYPES = {"float": ctypes.c_float, "int": ctypes.c_int}


class ControllerState(ctypes.Structure):
    """finger_controller_state, field for field (STATE_FIELDS)."""

    _fields_ = [(name, _CTYPES[kind] * n if n > 1 else _CTYPES[kind]) for name, kind, n, _ in STATE_FIELDS]


class CController:
    """The C step in a shared library (cbuild.build_shared), through ctypes, with its state here.

    step() is the control loop's allocation-free call: fill self.raw, read self.out (float32
    buffers bound once); it returns the C's status. Loaded as a PyDLL, as cbuild.CPolicy."""

    def __init__(self, library):
        lib = ctypes.PyDLL(str(library))
        self.state = ControllerState()
        self.raw, self.out, self.x = (
            np.zeros(RAW_DIM, np.float32),
            np.zeros(3, np.float32),
            np.zeros(INPUTS, np.float32),
        )
        self._reset, self._step, self._inputs = (
            lib.finger_controller_reset,
            lib.finger_controller_step,
            lib.finger_controller_inputs,
        )
        self._reset.argtypes, self._reset.restype = [ctypes.c_void_p, ctypes.c_float], ctypes.c_int
        for fn in (self._step, self._inputs):
            fn.argtypes, fn.restype = [ctypes.c_void_p] * 3, ctypes.c_int
        self._s, self._raw, self._out, self._x = (
            ctypes.addressof(self.state),
            self.raw.ctypes.data,
            self.out.ctypes.data,
            self.x.ctypes.data,
        )

    def reset(self, scale: float):
        if self._reset(self._s, float(scale)) != STATUS["OK"]:
            raise ScaleError(f"the C controller refuses the scale {scale!r}")

    def step(self) -> int:
        return self._step(self._s, self._raw, self._out)

    def __call__(self, raw) -> np.ndarray:
        """The torque (3,) N m for the raw observation (8,); NaN where the C refuses the step."""
        self.raw[:] = raw
        return self.out.astype(float) if self.step() == STATUS["OK"] else np.full(3, np.nan)

    def load_state(self, scale, step, previous_action, previous_obs, disturbance):
        """Set the state (as the caller of the C may): to start a step where another implementation stands."""
        st = self.state
        st.scale, st.step = float(scale), int(step)
        for name, values in (
            ("previous_action", previous_action),
            ("previous_obs", previous_obs),
            ("disturbance", disturbance),
        ):
            getattr(st, name)[:] = [float(v) for v in values]

    def saved_state(self) -> tuple:
        """The state, as load_state's arguments (scale, step, previous action, previous observation,
        disturbance estimate)."""
        st = self.state
        return (
            float(st.scale),
            int(st.step),
            np.array(st.previous_action[:], float),
            np.array(st.previous_obs[:], float),
            np.array(st.disturbance[:], float),
        )

    def inputs(self, raw) -> np.ndarray:
        """The network input this step would use (not committed)."""
        self.raw[:] = raw
        if self._inputs(self._s, self._raw, self._x) != STATUS["OK"]:
            return np.full(INPUTS, np.nan)
        return self.x.astype(float)


@dataclass
class Recording:
    """A Python GeneralistPolicy's episode, step by step: what it read (float32), gave and kept."""

    raw: np.ndarray  # (n, 8) float32 sensor readings
    torques: np.ndarray  # (n, 3) N m
    inputs: np.ndarray  # (n, 28) its network inputs
    states: list  # per step, its state before the step, as load_state's arguments


def policy_state(policy) -> tuple:
    """A GeneralistPolicy's state as CController.load_state's arguments (scale, step, previous
    action, previous observation, disturbance estimate)."""
    m = policy.memory
    previous_obs = (
        np.zeros(RAW_DIM) if m.previous_obs is None else np.ravel(np.asarray(m.previous_obs, float))
    )
    return policy.scale, policy.step, np.ravel(m.previous), previous_obs, np.ravel(m.disturbance)


def episode(env, seed, steps, act, dtype=np.float32):
    """Run act(raw) -> action on env from reset(seed) for up to `steps` steps, each observation
    given as `dtype` (float32: what the generalist's C reads); the readings."""
    obs, _ = env.reset(seed=seed)
    raw = []
    for _ in range(steps):
        raw.append(np.asarray(obs, dtype))
        obs, _, terminated, truncated, _ = env.step(act(raw[-1]))
        if terminated or truncated:
            break
    return np.array(raw)


def recorded_episode(policy, env, scale: float, seed: int = 0, steps: int | None = None) -> Recording:
    """The Python GeneralistPolicy (torch actor) driving `env` (a FingerTrajectoryEnv of a finger
    of size `scale`), its sensors' readings rounded to float32: what the C is given."""

    policy.reset(scale=scale)
    rec = Recording(None, [], [], [])

    def act(raw):
        rec.states.append(policy_state(policy))
        action = policy(raw.astype(float))
        rec.torques.append(TORQUE_SCALE * action)
        rec.inputs.append(policy.last_input.copy())
        return action

    rec.raw = episode(env, seed, steps or tr.EPISODE_STEPS, act)
    rec.torques, rec.inputs = np.array(rec.torques), np.array(rec.inputs)
    return rec


def driven_episode(controller: CController, env, scale: float, seed: int = 0, steps: int | None = None):
    """The C step driving `env` on its own (closed loop): (readings (n, 8) float32, torques (n, 3) N m)."""
    controller.reset(scale)
    torques = []

    def act(raw):
        torques.append(controller(raw))
        return torques[-1] / TORQUE_SCALE

    return episode(env, seed, steps or tr.EPISODE_STEPS, act), np.array(torques)


def replayed(controller: CController, rec: Recording, scale: float, forced: bool = True):
    """The C's torques (n, 3) and network inputs (n, 28) on a recording's readings. forced: each
    step starts from the Python policy's state (rec.states), so each step's arithmetic is compared
    alone; else the C keeps its own state from the reset (its differences then feed back)."""
    controller.reset(scale)
    torques, inputs = np.zeros((len(rec.raw), 3)), np.zeros((len(rec.raw), INPUTS))
    for k, r in enumerate(rec.raw):
        if forced:
            controller.load_state(*rec.states[k])
        inputs[k] = controller.inputs(r)
        torques[k] = controller(r)
    return torques, inputs


def check(controller: CController, policy, scale: float = 1.0, steps: int = CHECK_STEPS) -> float:
    """max |C step - Python policy| (N m) over `steps` steps of the Python policy driving a swing
    stream at `scale`, each C step from the policy's state on the same float32 readings
    (replayed, forced). ExportError beyond TOLERANCE_NM."""

    rec = recorded_episode(policy, FingerTrajectoryEnv("swing", scale), scale, steps=steps)
    got, _ = replayed(controller, rec, scale)
    diff = float(np.abs(got - rec.torques).max())
    if not diff <= TOLERANCE_NM:
        raise ExportError(
            "the C controller disagrees with the Python generalist by "
            f"{diff:.3g} N m (> {TOLERANCE_NM:g}) over {len(rec.raw)} steps"
        )
    return diff
