"""Batched policy inference: many episodes as the fingers of one env, one policy call
per step, give what the same episodes give one by one."""

import numpy as np
import pytest

from finger_rl.agents.generalist import BatchedStudent
from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.eval import evaluate as ev
from finger_rl.eval import robustness as rb
from finger_rl.learn.policy import load_policy
from finger_rl.tasks import fleet

EPISODES = [("sinusoidal", 1.0), ("linear", 1.25), ("M5050", 0.9)]
ARRAYS = ("time", "q", "v", "torque", "fingertip", "target", "reward")


def _pd(obs):
    """A float64 policy: a PD pull towards a fixed posture (plain callable, no reset)."""
    obs = np.asarray(obs, float)
    return np.clip(0.4 * (np.array([0.9, 0.7, 0.4]) - obs[2:5]) - 0.02 * obs[5:8], -1, 1)


def _alone_and_together(policy, episodes=EPISODES):
    return [ev.rollout(policy, sel, s) for sel, s in episodes], ev.rollouts(policy, episodes)


def test_a_float64_policy_gives_the_same_numbers_together_and_alone():
    """The physics of one env of N fingers and of N single envs agree to 1e-12."""
    alone, together = _alone_and_together(_pd)
    for a, b in zip(alone, together, strict=True):
        assert a["steps"] == b["steps"] and a["failure"] == b["failure"]
        assert b["ret"] == pytest.approx(a["ret"], abs=1e-12)
        for key in ARRAYS:
            np.testing.assert_allclose(b[key], a[key], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(b["lengths"], a["lengths"])


@pytest.fixture(scope="module")
def specialist():
    return load_policy("specialist")


def test_the_specialist_is_called_once_per_step_for_every_finger(specialist, monkeypatch):
    calls = []
    forward = specialist.actor.forward
    monkeypatch.setattr(specialist.actor, "forward", lambda x: calls.append(len(x)) or forward(x))
    alone, together = _alone_and_together(specialist)
    steps = max(ro["steps"] for ro in together)
    assert (
        calls[-steps:] == [len(EPISODES)] * steps and len(calls) == sum(ro["steps"] for ro in alone) + steps
    )
    for a, b in zip(alone, together, strict=True):
        assert a["steps"] == b["steps"] and a["failure"] == b["failure"]
        # float32 actor: one row and a batch of rows round differently in the last bits
        np.testing.assert_allclose(b["fingertip"], a["fingertip"], rtol=0, atol=1e-8)  # m
        # N m, of 0.1: float32 eps x 2
        np.testing.assert_allclose(b["torque"], a["torque"], rtol=0, atol=1e-7)
        assert b["ret"] == pytest.approx(a["ret"], rel=1e-6)


class _PushLinearOut:
    """The specialist's batch form, but full torque on every linear finger: it leaves the range."""

    def __init__(self, policy):
        self.policy = policy

    def batched(self, scales):
        act = self.policy.batched(scales)

        def call(obs):
            action = np.array(act(obs), float)
            action[np.asarray(obs)[:, 1] > 0.5] = 1.0
            return action

        return call


def test_a_finger_that_leaves_the_range_mid_batch_ends_there_and_the_others_run_on(specialist):
    """The pushed finger's episode ends at its failure step with its own arrays, return and
    failure flag as alone, while the others complete, in one batch of three."""
    alone, together = _alone_and_together(_PushLinearOut(specialist))
    assert [ro["failure"] for ro in together] == [False, True, False]
    assert together[1]["steps"] < 200 and together[0]["steps"] == together[2]["steps"] == 1000
    for a, b in zip(alone, together, strict=True):
        assert a["steps"] == b["steps"] and a["failure"] == b["failure"]
        assert all(len(b[key]) == b["steps"] for key in ARRAYS)
        # float32 actor, as above
        np.testing.assert_allclose(b["fingertip"], a["fingertip"], rtol=0, atol=1e-8)
        assert b["ret"] == pytest.approx(a["ret"], rel=1e-6)


def test_the_generalist_batched_keeps_each_fingers_history(monkeypatch):
    """GeneralistPolicy.batched: N episodes (their own sizes, clocks, past actions) in one actor
    call per step give the episodes the lean one-finger call gives one by one."""
    policy = load_policy("pretrained")
    calls = []
    forward = policy.actor.forward
    monkeypatch.setattr(policy.actor, "forward", lambda x: calls.append(len(x)) or forward(x))
    alone, together = _alone_and_together(policy, EPISODES[:2])
    assert calls[-1000:] == [2] * 1000
    for a, b in zip(alone, together, strict=True):
        assert a["steps"] == b["steps"] == 1000 and not b["failure"]
        np.testing.assert_allclose(b["fingertip"], a["fingertip"], rtol=0, atol=1e-8)
        np.testing.assert_allclose(ev.waypoint_errors_mm(b), ev.waypoint_errors_mm(a), rtol=0, atol=1e-5)


def test_a_stateful_policy_without_a_batch_form_runs_one_finger_at_a_time():
    """The computed-torque controller keeps its clock: each episode alone, reset, as rollout."""
    ct = ComputedTorqueController()
    alone, together = _alone_and_together(ct, EPISODES[:2])
    for a, b in zip(alone, together, strict=True):
        for key in ARRAYS:
            np.testing.assert_array_equal(b[key], a[key])


def test_evaluate_policy_rolls_every_episode_at_once(specialist, monkeypatch):
    seen = []
    real = ev.rollouts
    monkeypatch.setattr(
        ev,
        "rollouts",
        lambda policy, episodes, **kw: seen.append(list(episodes)) or real(policy, episodes, **kw),
    )
    results = ev.evaluate_policy(specialist, scales=(1.0, 1.1))
    assert seen == [
        [("sinusoidal", 1.0), ("linear", 1.0), ("sinusoidal", 1.1), ("linear", 1.1)]
        + [(m, 1.0) for m in ev.MIXTURES]
    ]
    one = ev.metrics(ev.rollout(specialist, "linear", 1.1))
    got = results["scales"]["1.1"]["linear"]
    assert got["steps"] == one["steps"]
    assert got["waypoint_error_mm"]["mean"] == pytest.approx(one["waypoint_error_mm"]["mean"], abs=1e-5)


def test_robustness_batch_controller_is_the_students_and_one_call_for_the_specialist(specialist):
    cases = [
        {
            "selector": "swing",
            "scale": 1.1,
            "mass_factors": (1.2, 1, 1),
            "angle_noise": 1e-3,
            "observation_delay": 1,
        },
        {"selector": "linear", "scale": 0.9},
        {"selector": "M2575", "scale": 1.25},
    ]
    generalist = load_policy("pretrained")
    got = fleet.run(cases, rb.batch_controller(generalist), seed=2, horizon=80)
    want = fleet.run(cases, BatchedStudent(generalist.actor, *generalist.reference), seed=2, horizon=80)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g["waypoint_errors_mm"], w["waypoint_errors_mm"])
    batched = fleet.run(cases, rb.batch_controller(specialist), seed=2, horizon=80)
    per_scale = fleet.run(cases, rb.PerScale(specialist), seed=2, horizon=80)
    for g, w in zip(batched, per_scale, strict=True):
        assert g["failure_step"] == w["failure_step"]
        np.testing.assert_allclose(g["waypoint_errors_mm"], w["waypoint_errors_mm"], rtol=0, atol=1e-5)
