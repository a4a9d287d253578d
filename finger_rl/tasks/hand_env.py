"""`finger_rl/HandTrajectory-v0`: the paper's tracking task for every digit of a hand at once.

HandTrajectoryEnv is one hand; HandTrajectoryVectorEnv is N hands stepped by one
pin.abaInParallel call per RK stage. Both share the step's arithmetic (_terms), so a batched
step equals N single ones.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from finger_rl.errors import ActionError, FingerRLError
from finger_rl.model import finger as fg
from finger_rl.model import hand as an
from finger_rl.sim.hand_dynamics import BatchedHandDynamics, HandDynamics
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR
from finger_rl.tasks import hand_task as task
from finger_rl.tasks import trajectory as tr

TORQUE_SCALE = fg.EFFORT_LIMIT  # N m per unit action, every joint (the URDF's effort limit)
OBS_SIZE = 1 + 2 * len(an.DIGITS) + 2 * an.NQ  # 43
_OPTIONS = ("selector", "scale", "finger_scales")


class HandOptionError(FingerRLError, ValueError):
    """An unknown env option or argument."""


def _check_options(options):
    options = dict(options or {})
    unknown = set(options) - set(_OPTIONS)
    if unknown:
        raise HandOptionError(f"unknown reset options {sorted(unknown)}; use {', '.join(_OPTIONS)}")
    return options


def _check_action(action, shape):
    a = np.asarray(action, dtype=float)
    if a.shape != shape:
        raise ActionError(f"action must have shape {shape} (one per hand joint), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ActionError("action must be finite (it holds NaN or inf)")
    return np.clip(a, -1.0, 1.0)


def _observation_space():
    high = np.full(OBS_SIZE, np.inf)
    low = -high
    low[:11], high[:11] = 0.0, 1.0  # time (s) and the ten selector weights
    return spaces.Box(low, high, dtype=np.float64)


def _copy_table(selectors):
    """A copy of a task.selector_table result (a (5, 2) array or a list of five arrays)."""
    return selectors.copy() if isinstance(selectors, np.ndarray) else [w.copy() for w in selectors]


def _observed_weights(selectors) -> np.ndarray:
    """(1000, 10): row k holds the five digits' (w_s, w_l) in force during step k + 1, what the
    observation after k steps carries (row 999 after the last step, as the finger env)."""
    return task.selector_streams(selectors).transpose(1, 0, 2).reshape(tr.EPISODE_STEPS, 2 * len(an.DIGITS))


def _terms(q, k, targets, dynamics):
    """The step's outcome from the new angles q (..., 16) after step k (1-based, (...,)):
    fingertips, targets, per-digit errors, rewards, failures."""
    tips = dynamics.fingertips(q)
    target = (
        targets[np.arange(len(targets)), k - 1] if targets.ndim == 4 else targets[k - 1]
    )  # (N, 1000, 5, 3) or (1000, 5, 3)
    diff = target - tips
    errors = np.sqrt((diff * diff).sum(-1))
    rewards, failed, excess = task.digit_rewards(errors, task.range_excess(q))
    return {
        "fingertips": tips,
        "targets": target,
        "errors": errors,
        "rewards": rewards,
        "failed_digits": failed,
        "range_excess": excess,
    }


class HandTrajectoryEnv(gym.Env):
    """Drive the 16 joint torques of a hand so that each of its five fingertips follows its path.

    A fixed palm carries the thumb (CMC flexion and abduction, MCP, IP) and four long fingers
    (MCP, PIP, DIP), each a planar three-phalanx chain like the paper's index finger (the index
    at scale 1 is Table 1). Anthropometry and sources: finger_rl/model/hand.py. Every
    digit starts at rest and follows its own desired path for 1 s, with a new target every 40 ms.

    ## Action space
    Box(-1, 1, (16,), float32): joint torque tau = 0.1 a N m, held for one 1 ms step. Joints in
    anthropometry.JOINT_NAMES order: thumb_cmc_flexion, thumb_cmc_abduction, thumb_mcp,
    thumb_ip (0-3), then index, middle, ring, little, each mcp, pip, dip (4-6, 7-9, 10-12,
    13-15). Clipped to [-1, 1]; NaN or inf raises ActionError.

    ## Observation space
    Box(43), float64, unnormalized:

    | index | observation                                            | unit  |
    |-------|--------------------------------------------------------|-------|
    | 0     | t, time since the start of the command (k ms)          | s     |
    | 1-10  | (w_s, w_l) in force, thumb, index, middle, ring, little | -    |
    | 11-26 | joint angles, in action order                          | rad   |
    | 27-42 | joint velocities                                       | rad/s |

    Unlike the finger env's 8 numbers (the paper's), the hand's observation carries the time:
    there is no paper result to stay comparable with, and each digit's target is a function of it.

    ## Desired paths and ranges
    Long fingers: the paper's sinusoidal/linear joint paths and ranges (SPEC §2, §4), on the edge
    of the range at start and end. Thumb: an opposition sweep inside its ranges
    (finger_rl/tasks/hand_task.py documents path and ranges; anthropometry.py the ranges' sources).

    ## Rewards
    The paper's reward per fingertip (SPEC §5), summed over the five digits: in range
    5 exp(ln(0.001)/0.2 |e|) - 5, |e| the fingertip's distance to its target (m); a digit with a
    joint out of its range scores 10 exp(ln(0.001)/0.5 |E|) - 20 instead. `info` holds the
    per-digit terms: rewards, errors (m), fingertips and targets (5, 3), failed_digits.

    ## Starting state
    Every joint at rest (anthropometry.REST), zero velocity.

    ## Episode end
    terminated: any joint left its range (info["failure"]); truncated: 1000 steps (1 s).
    step() after either raises FingerRLError until reset() (set_state() continues a terminated
    episode from the state it sets, as the finger env's does).

    ## Selectors and selector streams
    Each digit has its own selector, constant or streamed, with exactly the finger env's
    meaning (finger_rl.tasks.env.FingerTrajectoryEnv, computed by finger_rl.tasks.trajectory): a stream
    gives w(k) = (w_s(k), w_l(k)) for each step k = 1..1000 (t_k = k ms); the digit's desired
    angles are the blend in force then, theta_d(t_k) = w_s(k) theta_sin(t_k) + w_l(k)
    theta_lin(t_k) (the thumb: THUMB_PATH_END (w_s(k) sin(pi t_k / 2) + w_l(k) t_k)); the
    target during step k is the desired fingertip at t_j = 40 ms ceil(k / 40) with the weights
    w(j) of that instant; between steps the weights are linear and the desired velocities and
    accelerations include their change. Observation entries 1-10 after k steps hold each
    digit's w(k + 1), the weights of the step about to be taken (w(1000) after the last), so
    a constant selector reads its own weights throughout. A stream is a (1000, 2) array (row k-1 = w(k)), a
    named stream of finger_rl.tasks.trajectory.STREAMS ("ramp", "swing", "step", e.g.
    "swing:linear->M5050@0.25") or a CSV path (1000 rows "w_s,w_l"). Negative or non-finite
    weights, pairs not summing to 1 (within 1e-6) and streams of another shape raise
    SelectorError (a ValueError, one line naming the digit when a dict gives it) at
    construction or reset.

    ## Arguments
    - selector: one selector for every digit (a name "sinusoidal", "linear", "M2575",
      "M5050", "M7525", weights (w_s, w_l), or a stream, above), a dict {digit: selector}
      (unnamed digits: sinusoidal), five (w_s, w_l) pairs or a (5, 1000, 2) array.
    - scale: the hand's scale, 0.5-2.0 (palm and every digit; default 1).
    - finger_scales: {digit: scale} overriding the hand's scale per digit.
    - inertia: "paper" (Table 1 carried over, default) or "mesh"; integrator: "rk4-N".
    `reset(options={"selector": ..., "scale": ..., "finger_scales": ...})` changes them.

    ## Version history
    - v0: five digits, the paper's reward per fingertip, waypoints every 40 ms.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        selector="sinusoidal",
        scale=1.0,
        finger_scales=None,
        inertia=None,
        integrator=DEFAULT_INTEGRATOR,
    ):
        self.dynamics = HandDynamics(an.Hand(scale, finger_scales), inertia, integrator)
        self.action_space = spaces.Box(-1.0, 1.0, (an.NQ,), dtype=np.float32)
        self.observation_space = _observation_space()
        self._selectors = task.selector_table(selector)
        self._refresh()
        self._q, self._v, self._k = an.REST.copy(), np.zeros(an.NQ), 0
        self._ended = False

    @property
    def hand(self) -> an.Hand:
        return self.dynamics.hand

    @property
    def selectors(self):
        """Each digit's weights (task.selector_table): (5, 2) when all are constant, else a list
        of five (2,) or (1000, 2) arrays."""
        return _copy_table(self._selectors)

    @property
    def step_count(self) -> int:
        return self._k

    def _refresh(self):
        self._targets = task.waypoint_targets(self._selectors, self.dynamics.bases, self.dynamics.lengths)
        self._weights = _observed_weights(self._selectors)
        self._head = np.zeros(1 + 2 * len(an.DIGITS))

    def get_state(self):
        return self._q.copy(), self._v.copy()

    def set_state(self, q, v):
        q, v = np.asarray(q, float), np.asarray(v, float)
        if (
            q.shape != (an.NQ,)
            or v.shape != (an.NQ,)
            or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v)))
        ):
            raise FingerRLError(f"set_state needs finite q and v of shape ({an.NQ},)")
        self._q, self._v = q.copy(), v.copy()
        self._ended = self._k >= tr.EPISODE_STEPS

    def _obs(self):
        self._head[0] = self._k * tr.CONTROL_DT
        self._head[1:] = self._weights[min(self._k, tr.EPISODE_STEPS - 1)]
        return np.concatenate([self._head, self._q, self._v])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = _check_options(options)
        if "scale" in options or "finger_scales" in options:
            hand = self.hand
            self.dynamics.set_hand(
                hand.at_scales(
                    options.get("scale"), options.get("finger_scales", {} if "scale" in options else None)
                )
            )
        if "selector" in options:
            self._selectors = task.selector_table(options["selector"])
        if options:
            self._refresh()
        self._q, self._v, self._k = an.REST.copy(), np.zeros(an.NQ), 0
        self._ended = False
        return self._obs(), {"fingertips": self.dynamics.fingertips(self._q), "time": 0.0}

    def step(self, action):
        if self._ended or self._k >= tr.EPISODE_STEPS:
            raise FingerRLError("step() after the episode ended (terminated or truncated); call reset()")
        tau = TORQUE_SCALE * _check_action(action, (an.NQ,))
        self._q, self._v = self.dynamics.step(self._q, self._v, tau)
        self._k += 1
        info = _terms(self._q, self._k, self._targets, self.dynamics)
        failure = bool(info["failed_digits"].any())
        info.update(time=self._k * tr.CONTROL_DT, torque=tau, failure=failure)
        truncated = self._k >= tr.EPISODE_STEPS and not failure
        self._ended = failure or truncated
        return self._obs(), float(info["rewards"].sum()), failure, truncated, info


def _per_env(value, n, what):
    """One value for every env or a list of n values."""
    if (
        isinstance(value, (list, tuple))
        and len(value) == n
        and not (what == "selector" and n == 2 and all(isinstance(x, (int, float)) for x in value))
    ):
        return list(value)
    return [value] * n


class HandTrajectoryVectorEnv(VectorEnv):
    """N hands stepped together by the batched Pinocchio step (pin.abaInParallel).

    The same task and numbers as HandTrajectoryEnv (tests check 1e-12); each hand has its own
    selector(s) and scales: `selectors`, `scales` and `finger_scales` take one value for all or
    a list of num_envs. Autoreset follows Gymnasium 1.x as the finger's vector env does:
    AutoresetMode.NEXT_STEP (default) or SAME_STEP (info["final_obs"], info["final_info"]).
    `reset(options={"selector": [...], "scale": [...], "finger_scales": [...]})` reconfigures.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs=1,
        selectors="sinusoidal",
        scales=1.0,
        finger_scales=None,
        inertia=None,
        integrator=DEFAULT_INTEGRATOR,
        autoreset_mode=AutoresetMode.NEXT_STEP,
        threads=None,
        selector=None,
        scale=None,
    ):
        self.num_envs = int(num_envs)
        if self.num_envs < 1:
            raise HandOptionError(f"num_envs must be >= 1, got {num_envs}")
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode}
        selectors = (
            selectors if selector is None else selector
        )  # gymnasium.make_vec passes the single env's names
        scales = scales if scale is None else scale
        n = self.num_envs
        hands = [
            an.Hand(s, f)
            for s, f in zip(
                _per_env(scales, n, "scale"), _per_env(finger_scales, n, "finger_scales"), strict=True
            )
        ]
        self.dynamics = BatchedHandDynamics(hands, inertia, integrator, threads)
        self._set_selectors(_per_env(selectors, n, "selector"))
        self.single_action_space = spaces.Box(-1.0, 1.0, (an.NQ,), dtype=np.float32)
        self.single_observation_space = _observation_space()
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._refresh()
        self._q, self._v = np.tile(an.REST, (n, 1)), np.zeros((n, an.NQ))
        self._k = np.zeros(n, dtype=np.int64)
        self._needs_reset = np.zeros(n, bool)

    def _set_selectors(self, selectors):
        self._selectors = [task.selector_table(s) for s in selectors]
        self._weights = np.array([_observed_weights(s) for s in self._selectors])  # (N, 1000, 10)

    def _refresh(self):
        d = self.dynamics
        self._targets = np.array(
            [
                task.waypoint_targets(s, b, length)
                for s, b, length in zip(self._selectors, d.bases, d.lengths, strict=True)
            ]
        )

    @property
    def selectors(self):
        """Each hand's selector_table: an (N, 5, 2) array when all are constant, else a list of
        N tables (see HandTrajectoryEnv.selectors)."""
        if all(isinstance(s, np.ndarray) for s in self._selectors):
            return np.array(self._selectors)
        return [_copy_table(s) for s in self._selectors]

    @property
    def step_counts(self):
        return self._k.copy()

    def get_state(self):
        return self._q.copy(), self._v.copy()

    def _obs(self):
        n = self.num_envs
        weights = self._weights[np.arange(n), np.minimum(self._k, tr.EPISODE_STEPS - 1)]
        return np.column_stack([self._k * tr.CONTROL_DT, weights, self._q, self._v])

    def _reset_envs(self, idx):
        self._q[idx], self._v[idx], self._k[idx] = an.REST, 0.0, 0
        self._needs_reset[idx] = False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = _check_options(options)
        n = self.num_envs
        if "scale" in options or "finger_scales" in options:
            old = self.dynamics.hands
            scales = _per_env(options.get("scale"), n, "scale")
            fingers = _per_env(
                options.get("finger_scales", {} if "scale" in options else None), n, "finger_scales"
            )
            self.dynamics.set_hands([h.at_scales(s, f) for h, s, f in zip(old, scales, fingers, strict=True)])
        if "selector" in options:
            self._set_selectors(_per_env(options["selector"], n, "selector"))
        if options:
            self._refresh()
        self._reset_envs(np.arange(n))
        return self._obs(), {}

    def step(self, actions):
        n = self.num_envs
        tau = TORQUE_SCALE * _check_action(actions, (n, an.NQ))
        resetting = (
            self._needs_reset.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
        )
        active = ~resetting
        q, v = self.dynamics.step(self._q, self._v, tau)
        self._q[active], self._v[active] = q[active], v[active]
        self._k[active] += 1
        info = _terms(self._q, np.maximum(self._k, 1), self._targets, self.dynamics)
        failure = info["failed_digits"].any(axis=1) & active
        reward = info["rewards"].sum(axis=1)
        terminated = failure.copy()
        truncated = (self._k >= tr.EPISODE_STEPS) & ~terminated & active
        info.update(time=self._k * tr.CONTROL_DT, torque=tau, failure=failure)
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            if resetting.any():
                self._reset_envs(np.flatnonzero(resetting))
                reward[resetting] = 0.0
            self._needs_reset = done
            return self._obs(), reward, terminated, truncated, info
        if done.any():  # SAME_STEP
            info["final_obs"], info["_final_obs"] = self._obs(), done
            info["final_info"] = {
                key: value.copy()
                for key, value in info.items()
                if isinstance(value, np.ndarray) and key != "_final_obs"
            }
            self._reset_envs(np.flatnonzero(done))
        return self._obs(), reward, terminated, truncated, info
