"""Many fingers that are not quite Table 1, stepped together: the generalist's simulator.

Each finger of a batch has its own selector stream, scale, per-phalanx mass and inertia factors,
joint damping and stiffness, sensor noise and observation delay, the options that the
Gymnasium env takes too (finger_rl.sim.variations), stepped by finger_rl.sim.chain.ChainBatch.

Factor semantics: mass factor f_i multiplies phalanx i's mass, inertia factor g_i its rotational
inertia about its COM (the COM and lengths stay). Sensor noise is Gaussian on the observed angles
(rad) and velocities (rad/s); a delay of d steps shows the state of d steps ago (the rest state
before the start). The selector weights in the observation are never delayed or noisy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim.chain import ChainBatch
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE
from finger_rl.tasks.reward import beyond_tolerance, range_excess
from finger_rl.tasks.trajectory import waypoint_targets

PHYSIOLOGICAL = fg.PASSIVE_PRESETS["physiological"]


@dataclass
class Case:
    """One finger and one episode: the generalist's finger and sensor options, as fixed values."""

    selector: object = "sinusoidal"
    scale: float = 1.0
    mass: tuple = (1.0, 1.0, 1.0)  # factors per phalanx
    inertia: tuple = (1.0, 1.0, 1.0)
    damping: tuple = (0.0, 0.0, 0.0)  # N m s/rad
    stiffness: tuple = (0.0, 0.0, 0.0)  # N m/rad about rest
    noise_rad: float = 0.0  # sensor noise std on the angles
    noise_rad_s: float = 0.0  # on the velocities
    delay: int = 0  # observation delay, whole steps
    name: str = field(default="", compare=False)

    def __post_init__(self):
        self.stream = tr.selector_stream(self.selector)
        fg.validate_scale(self.scale)
        for what in ("mass", "inertia"):
            v = np.asarray(getattr(self, what), float)
            if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise FingerRLError(
                    f"{what} factors must be three finite numbers > 0, got {getattr(self, what)!r}"
                )
        self.damping = tuple(fg.passive_values(self.damping, "damping"))
        self.stiffness = tuple(fg.passive_values(self.stiffness, "stiffness"))
        for what in ("noise_rad", "noise_rad_s"):
            v = getattr(self, what)
            if not (np.isfinite(v) and v >= 0):
                raise FingerRLError(f"{what} must be a finite number >= 0, got {v!r}")
        if int(self.delay) != self.delay or not 0 <= self.delay <= 10:
            raise FingerRLError(f"delay must be a whole number of steps in 0..10, got {self.delay!r}")
        self.delay = int(self.delay)

    def nominal(self) -> Case:
        """The same task on the Table 1 finger the model-based reference believes in."""
        return Case(self.stream, self.scale)


class Episodes:
    """N episodes of `cases` run side by side: the env's task (targets, range rule, 1000 steps)
    with each finger's sensors. `observe()` gives what each finger's sensors emit, (N, 8) as the
    env's observation; `step(actions)` applies actions in [-1, 1] to the fingers still running."""

    def __init__(self, cases, seed=0, horizon=tr.EPISODE_STEPS):
        self.cases = list(cases)
        self.horizon = int(horizon)  # fewer than 1000 steps only for quick tests
        self.n = len(self.cases)
        self.chain = ChainBatch.of(self.cases)
        self.streams = np.stack([c.stream for c in self.cases])
        self.targets = np.stack(
            [waypoint_targets(c.stream, self.chain.l[i]) for i, c in enumerate(self.cases)]
        )
        self.delay = np.array([c.delay for c in self.cases])
        self.noise = np.array([[c.noise_rad] * 3 + [c.noise_rad_s] * 3 for c in self.cases])
        self.rng = np.random.default_rng(seed)
        self.q, self.v = np.tile(fg.REST, (self.n, 1)), np.zeros((self.n, 3))
        depth = int(self.delay.max()) + 1
        self.history = np.tile(np.concatenate([self.q, self.v], 1), (depth, 1, 1))  # [d] = state d steps ago
        self.k = 0
        self.alive = np.ones(self.n, bool)
        self.failure_step = np.zeros(self.n, int)  # 0: completed (or still running)
        self.tips = np.full((self.n, tr.EPISODE_STEPS, 2), np.nan)
        self.excess = np.zeros(self.n)

    @property
    def done(self) -> bool:
        return self.k >= self.horizon or not self.alive.any()

    def weights(self):
        return self.streams[:, min(self.k, tr.EPISODE_STEPS - 1)]

    def observe(self):
        seen = self.history[self.delay, np.arange(self.n)]
        noisy = seen + self.noise * self.rng.standard_normal((self.n, 6)) if self.noise.any() else seen
        return np.concatenate([self.weights(), noisy], 1)

    def step(self, actions):
        a = np.clip(np.asarray(actions, float), -1.0, 1.0)
        q, v = self.chain.step(self.q, self.v, TORQUE_SCALE * a)
        alive = self.alive
        self.q[alive], self.v[alive] = q[alive], v[alive]
        self.k += 1
        self.tips[alive, self.k - 1] = self.chain.fingertip(self.q)[alive]
        excess = range_excess(self.q)
        out = beyond_tolerance(excess).any(1) & alive
        self.failure_step[out] = self.k
        self.excess[out] = np.linalg.norm(excess[out], axis=1)
        self.alive = alive & ~out
        self.history = np.concatenate([np.concatenate([self.q, self.v], 1)[None], self.history[:-1]])

    def state(self):
        return self.q.copy(), self.v.copy()

    def metrics(self):
        """Per episode: failure step (None = completed), waypoint errors mm (25, NaN after a
        failure), their mean and std, and the final-point error mm (SPEC §8)."""
        idx = tr.WAYPOINT_STEPS - 1
        err = np.linalg.norm(self.tips[:, idx] - self.targets[:, idx], axis=2) * 1e3
        rows = []
        for i in range(self.n):
            e = err[i][np.isfinite(err[i])]
            fail = int(self.failure_step[i]) or None
            rows.append(
                {
                    "failure_step": fail,
                    "completed": fail is None and self.k >= tr.EPISODE_STEPS,
                    "waypoint_errors_mm": err[i],
                    "mean_mm": float(e.mean()) if e.size else float("nan"),
                    "std_mm": float(e.std()) if e.size else float("nan"),
                    "final_mm": float(err[i, -1]) if fail is None else float("nan"),
                }
            )
        return rows


def run(cases, controller, seed=0, record=None, horizon=tr.EPISODE_STEPS):
    """Roll out `controller` (an object with start(episodes) and act(episodes, obs) -> (N, 3))
    on every case; returns Episodes.metrics(). record(episodes, obs, actions) sees each step."""
    ep = Episodes(cases, seed, horizon)
    controller.start(ep)
    while not ep.done:
        obs = ep.observe()
        a = controller.act(ep, obs)
        if record is not None:
            record(ep, obs, a)
        ep.step(a)
    return ep.metrics()
