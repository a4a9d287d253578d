"""finger_rl.tasks.fleet: many fingers' episodes as one gymnasium.make_vec env, and their SPEC §8
metrics against the single-finger rollouts of finger_rl.eval.evaluate."""

import numpy as np
import pytest

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.eval import evaluate as ev
from finger_rl.tasks import fleet
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv


class _PerFinger:
    """A batch controller of one ComputedTorqueController per finger, on the observations."""

    def start(self, batch):
        self.cts = [ComputedTorqueController(w, s) for w, s in zip(batch.streams, batch.scales, strict=True)]

    def act(self, batch, obs):
        return np.stack([c(o) for c, o in zip(self.cts, obs, strict=True)])


class _Pushes(_PerFinger):
    """As _PerFinger, but finger 1 is pushed out of its range from step 50."""

    def act(self, batch, obs):
        a = super().act(batch, obs)
        if batch.k >= 50:
            a[1] = 1.0
        return a


def test_make_env_is_the_registered_vector_env_with_each_fingers_options():
    env = fleet.make_env(
        [{"selector": "swing", "scale": 1.1, "observation_delay": 1}, {"selector": (0.3, 0.7)}]
    )
    assert isinstance(env, FingerTrajectoryVectorEnv) and env.num_envs == 2
    assert env.dynamics.backend == fleet.BACKEND
    _, info = env.reset(seed=0)
    assert [v["scale"] for v in info["variation"]] == [1.1, 1.0]
    assert [v["observation_delay"] for v in info["variation"]] == [1, 0]
    assert fleet.make_env([{}], backend="aba").dynamics.backend == "aba"
    with pytest.raises(FingerRLError, match="unknown variation options"):
        fleet.make_env([{"delay": 1}])


def test_metrics_are_the_rollouts_waypoint_errors_and_a_failure_ends_only_its_finger():
    episodes = [("sinusoidal", 1.0), ("linear", 1.25), ("M5050", 0.9)]
    fingers = [{"selector": sel, "scale": s} for sel, s in episodes]
    rows = fleet.run(fingers, _PerFinger(), backend="aba")
    for (sel, s), r in zip(episodes, rows, strict=True):
        want = ev.waypoint_errors_mm(ev.rollout(ComputedTorqueController(sel, s), sel, s))
        assert r["completed"] and r["failure_step"] is None
        np.testing.assert_allclose(r["waypoint_errors_mm"], want, rtol=0, atol=1e-9)
        assert r["mean_mm"] == pytest.approx(want.mean()) and r["final_mm"] == pytest.approx(want[-1])
    pushed = fleet.run(fingers, _Pushes())
    assert 50 < pushed[1]["failure_step"] < 200 and not pushed[1]["completed"]
    assert np.isnan(pushed[1]["final_mm"]) and np.isnan(pushed[1]["waypoint_errors_mm"][-1])
    assert np.isfinite(pushed[1]["waypoint_errors_mm"][0])  # the waypoint at 40 ms, before the push
    for i in (0, 2):  # the others ran on, unaffected by their neighbour's failure and autoreset
        assert pushed[i]["completed"]
        np.testing.assert_allclose(pushed[i]["waypoint_errors_mm"], rows[i]["waypoint_errors_mm"], atol=1e-9)


def test_a_short_horizon_stops_early_and_completes_nothing():
    rows = fleet.run([{"selector": "linear"}], _PerFinger(), horizon=100)
    assert not rows[0]["completed"] and rows[0]["failure_step"] is None
    assert (
        np.isfinite(rows[0]["waypoint_errors_mm"][:2]).all()
        and np.isnan(rows[0]["waypoint_errors_mm"][2:]).all()
    )


class _Flips(_PerFinger):
    """As _PerFinger, but from step 100 (off the edges it starts on) finger 1's joint-3 command adds
    +-0.01 in turn (a 500 Hz chatter)."""

    def act(self, batch, obs):
        a = super().act(batch, obs)
        if batch.k >= 100:
            a[1, 2] += 0.01 if batch.k % 2 else -0.01
        return a


def test_command_change_is_the_commands_mean_step_to_step_change():
    """The same controller on two fingers, one with a +-0.01 chatter on one joint: that finger's
    command_change exceeds the other's by the chatter's 0.02 per step over three joints for 900 of
    its 999 changes, and by what the controller adds answering it; a finger pushed out of range
    counts its steps to the failure."""
    rows = fleet.run([{"selector": "sinusoidal"}] * 2, _Flips(), seed=0)
    smooth, chatter = rows[0]["command_change"], rows[1]["command_change"]
    assert all(r["completed"] for r in rows) and 0 < smooth < 0.002
    added = 0.02 / 3 * 900 / 999
    assert 0.9 * added < chatter - smooth < 1.5 * added  # (measured: 1.2, the controller answering it)
    pushed = fleet.run([{"selector": "sinusoidal"}] * 2, _Pushes(), seed=0)
    assert pushed[1]["failure_step"] is not None and pushed[1]["command_change"] > pushed[0]["command_change"]
