"""The learnable variant, version 2 (finger_rl.control.learnable_v2, finger_rl/FingerTrajectoryLearnable-v2):
normalised joint-position targets through the computed-torque servo. Random exploration survives,
the zero action completes the episode without tracking the path (so there is something to learn),
the target the observation names tracks it, the spaces pass gymnasium's checker, bad arguments
say so in one line, and the paper's task and the earlier versions keep their ids."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import SPEC_LOWER, SPEC_UPPER
from gymnasium.utils.env_checker import check_env

import finger_rl
from finger_rl.control import learnable_v2 as lv
from finger_rl.errors import ActionError, FingerRLError
from finger_rl.tasks import trajectory as tr

ID = finger_rl.LEARNABLE_ENV_ID


def run(env, policy, seed=0):
    """(1 ms steps, terminated, mean waypoint error in m over the waypoints reached, rewards). Each
    action is held for a few 1 ms steps; the 40 ms waypoints fall on the ends of holds."""
    obs, _ = env.reset(seed=seed)
    tips, rewards, terminated, truncated = {}, [], False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        tips[env.unwrapped.step_count] = info["fingertip"]
        rewards.append(reward)
    steps = env.unwrapped.step_count
    reached = tr.WAYPOINT_STEPS[tr.WAYPOINT_STEPS <= steps]
    selector = env.unwrapped.selector
    desired = tr.desired_fingertip(selector, reached * tr.CONTROL_DT, env.unwrapped.dynamics.lengths)
    error = np.linalg.norm(np.array([tips[k] for k in reached]).reshape(-1, 2) - desired, axis=1).mean()
    return steps, terminated, error, rewards


def test_uniform_random_actions_survive():
    lengths = []
    for seed in range(4):
        env = gym.make(ID, selector=lv.PAPER_PATHS[seed % 2])
        env.action_space.seed(seed)
        lengths.append(run(env, lambda obs, env=env: env.action_space.sample(), seed)[0])
    assert np.median(lengths) >= 200, lengths  # 1 ms steps; the raw-torque paper task ends at step 1


@pytest.mark.parametrize("selector", lv.PAPER_PATHS)
def test_zero_action_completes_but_does_not_track(selector):
    env = gym.make(ID, selector=selector)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[2:5], SPEC_LOWER + lv.MARGIN, atol=1e-15)  # the start, inside the range
    steps, terminated, error, rewards = run(env, lambda obs: np.zeros(3))
    assert steps == tr.EPISODE_STEPS and not terminated
    assert error > 0.02  # m: the middle of the range is centimetres off the path, so learning has work
    assert len(rewards) == tr.EPISODE_STEPS // lv.HOLD  # 100 actions, each held for 10 ms
    # Eq. 14 + the bonus on each 1 ms step, summed over the hold: staying always pays
    assert min(rewards) > 0 and max(rewards) <= lv.HOLD * lv.ALIVE_BONUS


@pytest.mark.parametrize("selector", lv.PAPER_PATHS)
def test_the_observed_desired_angles_as_targets_track_the_path(selector):
    env = gym.make(ID, selector=selector)
    steps, terminated, error, _ = run(env, lambda obs: obs[9:12].clip(-1, 1))
    assert steps == tr.EPISODE_STEPS and not terminated and error < 0.5e-3  # m: a policy can reach 2 mm


def test_failure_forfeits_the_bonus_and_costs_eq_11():
    env = gym.make(ID).unwrapped
    env.reset(seed=0)
    env.set_state([np.pi / 2 + 1e-6, 0.5, 0.5], [-50.0, 0.0, 0.0])  # falling through joint 1's lower edge
    _, reward, terminated, _, info = env.step(-np.ones(3))
    assert terminated and info["failure"] and info["reward_alive"] == 0.0 and env.step_count == 1
    assert -20 <= reward <= -10


@pytest.mark.parametrize("action", [np.ones(3), -np.ones(3), np.array([1.0, -1.0, 1.0])])
def test_full_scale_targets_stay_in_range(action):
    env = gym.make(ID)
    steps, terminated, *_ = run(env, lambda obs: action)
    assert steps == tr.EPISODE_STEPS and not terminated
    q = env.unwrapped.get_state()[0]
    np.testing.assert_allclose(q, env.unwrapped.servo.target(action), atol=1e-3)  # held, at the box edge
    assert np.all(q > SPEC_LOWER) and np.all(q < SPEC_UPPER)


def test_the_target_box_and_the_reference_speed():
    env = gym.make(ID).unwrapped
    env.reset(seed=0)
    servo = env.servo
    np.testing.assert_allclose(servo.target(-np.ones(3)), SPEC_LOWER + lv.MARGIN)
    np.testing.assert_allclose(servo.target(np.ones(3)), SPEC_UPPER - lv.MARGIN)
    start = servo.reference.copy()
    _, _, _, _, info = env.step(np.ones(3))
    np.testing.assert_allclose(info["joint_target"], SPEC_UPPER - lv.MARGIN)
    np.testing.assert_allclose(servo.reference - start, lv.HOLD * lv.SPEED * tr.CONTROL_DT)  # rate-limited
    assert env.step_count == lv.HOLD
    assert np.all(np.abs(info["torque"]) <= 0.1 + 1e-12)


def test_the_env_alternates_the_paper_paths_and_observes_them():
    env = gym.make(ID)
    for k in range(4):
        obs, _ = env.reset(seed=0 if k == 0 else None)  # a seed restarts the turns
        assert tuple(obs[:2]) == ((1.0, 0.0) if k % 2 == 0 else (0.0, 1.0))
        assert obs.shape == (12,) and obs[8] == 0.0  # the phase k/T
        lead = env.unwrapped.servo.lead
        selector = lv.PAPER_PATHS[k % 2]
        ahead = tr.CONTROL_DT * (1 + lv.HOLD / 2 - 1) + lead  # a servo lag past the middle of the hold
        desired = tr.desired_joints(selector, np.array(ahead))[0]
        np.testing.assert_allclose(obs[9:12], env.unwrapped.servo.normalised(desired))  # in action units
    obs = env.step(np.zeros(3))[0]
    assert obs[8] == pytest.approx(lv.HOLD / tr.EPISODE_STEPS)
    obs, _ = env.reset(options={"selector": "swing"})
    assert tuple(obs[:2]) != (0.0, 1.0)  # an explicit selector wins for that episode


@pytest.mark.parametrize("kwargs, width", [({}, 12), ({"observe": "phase"}, 9), ({"observe": "paper"}, 8)])
def test_spaces_pass_gymnasiums_checker(kwargs, width):
    env = gym.make(ID, disable_env_checker=True, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (width,) and env.action_space.shape == (3,)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"margin": 0.5}, "margin"),
        ({"margin": -1e-3}, "margin"),
        ({"alive_bonus": -1.0}, "alive_bonus"),
        ({"omega_n": 0.0}, "omega_n"),
        ({"speed": 0.0}, "speed"),
        ({"speed": "fast"}, "speed"),
        ({"observe": "clock"}, "observe"),
        ({"hold": 3}, "hold"),
        ({"hold": 0}, "hold"),
        ({"hold": 2.0}, "hold"),
        ({"gravity_compensation": True}, "gravity"),
        ({"failure_cost": "free"}, "failure_cost"),
    ],
)
def test_bad_arguments_raise_one_line(kwargs, match):
    with pytest.raises(FingerRLError, match=match) as caught:
        gym.make(ID, **kwargs)
    assert "\n" not in str(caught.value)
    env = gym.make(ID)
    env.reset()
    with pytest.raises(ActionError):
        env.step(np.array([np.nan, 0.0, 0.0]))


def test_the_ids_stay():
    assert ID == "finger_rl/FingerTrajectoryLearnable-v2"
    assert gym.spec(finger_rl.ENV_ID).entry_point == "finger_rl.tasks.env:FingerTrajectoryEnv"
    assert gym.spec(finger_rl.ENV_ID).kwargs == {}
    v1 = gym.spec(finger_rl.LEARNABLE_V1_ENV_ID)
    assert v1.id == "finger_rl/FingerTrajectoryLearnable-v1"
    assert v1.entry_point == "finger_rl.control.learnable:FingerTrajectoryLearnableEnv"
    assert gym.spec(finger_rl.LEARNABLE_V0_ENV_ID).kwargs == {
        "failure_cost": "steps_left",
        "gravity_compensation": True,
    }
