"""Many fingers' episodes side by side in the registered vector env: how the generalist is
trained, checked and held to its robustness table.

    fingers = [{"selector": "swing", "scale": 1.1, "mass_factors": (1, 1, 1.2)}, {"selector": "linear"}]
    rows = fleet.run(fingers, controller, seed=0)      # one dict of metrics per finger

A finger is a dict of the vector env's own options: its "selector" (a name, two weights or a
(1000, 2) stream) and any variation option of finger_rl.sim.variations (scale, mass_factors,
inertia_factors, damping, stiffness, angle_noise, velocity_noise, observation_delay,
action_delay; fixed values or ranges, presets by name). All N fingers are the sub-envs of one
`gymnasium.make_vec("finger_rl/FingerTrajectory-v0", num_envs=N, selectors=[...],
finger_options=[...])` (make_env), reset with `seed` (finger i draws as a single env reset with
seed + i: its ranges, then its sensor noise). The env validates the options, once, with its
own messages (variations.VariationError).

A controller has start(batch) and act(batch, obs) -> (N, 3) actions in [-1, 1]. The Batch it
is given holds the env, the step k, which fingers are still in their first episode (alive; one
that left its range is autoreset by the env and ignored from then on), and what the env
documents of each finger's episode: its values (`variations`, as env.variations), sizes
(`scales`) and selector streams (`streams`); `state()` is the true state (env.get_state()),
for a teacher that knows the finger. The metrics are SPEC §8's: the waypoint errors (mm) at the
25 waypoint instants, their mean and std, the final-point error and the failure step.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from finger_rl import ENV_ID
from finger_rl.tasks import trajectory as tr

# the env's closed-form backend (sim/batched.py): at the generalist's batches (32-256 fingers, most
# with their own masses) it steps faster than ABA's, and agrees with it to about 1e-10 over an episode
BACKEND = "lagrange"


def make_env(fingers, **env_kwargs):
    """The vector env of `fingers` (dicts: "selector" and variation options), by gymnasium.make_vec.
    env_kwargs go to the env as they are (backend: BACKEND unless given)."""
    env_kwargs.setdefault("backend", BACKEND)
    fingers = [dict(f) for f in fingers]
    selectors = [f.pop("selector", "sinusoidal") for f in fingers]
    return gymnasium.make_vec(
        ENV_ID,
        num_envs=len(fingers),
        vectorization_mode="vector_entry_point",
        selectors=selectors,
        finger_options=fingers,
        **env_kwargs,
    )


class Batch:
    """N episodes of one vector env as a controller sees them (module docstring). step(actions)
    steps the env and keeps each finger's fingertip, target and failure."""

    def __init__(self, env, seed=0, horizon=tr.EPISODE_STEPS):
        self.env, self.n = env, env.num_envs
        self.horizon = int(horizon)  # fewer than 1000 steps only for quick tests
        self.obs, info = env.reset(seed=seed)
        self.variations = list(env.variations)  # the episode's values, as info["variation"] has them
        self.scales = np.array([v["scale"] for v in info["variation"]], float)
        self.streams = np.stack([tr.selector_stream(w) for w in _listed(env.selectors, self.n)])
        self.k = 0
        self.alive = np.ones(self.n, bool)
        self.failure_step = np.zeros(self.n, int)  # 0: completed (or still running)
        self.tips = np.full((self.n, tr.EPISODE_STEPS, 2), np.nan)
        self.targets = np.full((self.n, tr.EPISODE_STEPS, 2), np.nan)
        self.previous_action = None
        self.change = np.zeros(self.n)  # the sum over steps of the command's mean |change| over joints

    @property
    def done(self) -> bool:
        return self.k >= self.horizon or not self.alive.any()

    def state(self):
        """The true (q, v) of every finger, each (N, 3)."""
        return self.env.get_state()

    def told(self) -> tuple:
        """What a device knows of its own electronics, per finger: the scales, observation delays
        and actuator lags (N,) of the episodes, as a hardware policy's batched() takes them."""
        v = self.variations
        return self.scales, [int(x.observation_delay) for x in v], [float(x.action_lag) for x in v]

    def step(self, actions):
        alive = self.alive
        actions = np.clip(np.asarray(actions, float), -1.0, 1.0)
        if self.previous_action is not None:
            self.change[alive] += np.abs(actions - self.previous_action).mean(axis=1)[alive]
        self.previous_action = actions
        self.obs, _, terminated, _, info = self.env.step(actions)
        self.k += 1
        self.tips[alive, self.k - 1] = info["fingertip"][alive]
        self.targets[alive, self.k - 1] = info["target"][alive]
        out = terminated & alive
        self.failure_step[out] = self.k
        self.alive = alive & ~out

    def metrics(self) -> list:
        """Per finger: failure step (None = completed), waypoint errors mm (25, NaN after a
        failure), their mean and std, the final-point error mm (SPEC §8), and command_change: the
        command's mean |change| from one step to the next (action units, averaged over the joints
        and the steps it ran), 0 for a smooth command and up to 2 for one flipping between its
        limits every step."""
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
                    "command_change": float(self.change[i] / max((fail or self.k) - 1, 1)),
                }
            )
        return rows


def _listed(selectors, n) -> list:
    """The env's selectors (an (N, 2) array or a list) as a list of n."""
    return [selectors[i] for i in range(n)]


def episodes(fingers, seed=0, horizon=tr.EPISODE_STEPS, **env_kwargs) -> Batch:
    """A Batch of `fingers` (made by make_env, reset with seed), before its first step."""
    return Batch(make_env(fingers, **env_kwargs), seed, horizon)


def run(fingers, controller, seed=0, record=None, horizon=tr.EPISODE_STEPS, **env_kwargs) -> list:
    """Roll out `controller` (start(batch), act(batch, obs) -> (N, 3)) on every finger; returns
    Batch.metrics(). record(batch, obs, actions) sees each step."""
    batch = episodes(fingers, seed, horizon, **env_kwargs)
    controller.start(batch)
    while not batch.done:
        obs = batch.obs
        a = controller.act(batch, obs)
        if record is not None:
            record(batch, obs, a)
        batch.step(a)
    batch.env.close()
    return batch.metrics()
