"""Gymnasium conventions: step after termination, init_noise in range, rendering and
RecordVideo, the registered spec, finite observation bounds, num_envs, the env checker without
warnings, and the learnable variant."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import SPEC_LOWER, SPEC_UPPER, spec_excess, spec_failure_reward
from gymnasium.utils.env_checker import check_env

import finger_rl
from finger_rl.errors import FingerRLError
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

IDS = (
    finger_rl.ENV_ID,
    finger_rl.LEARNABLE_V0_ENV_ID,
    finger_rl.LEARNABLE_V1_ENV_ID,
    finger_rl.LEARNABLE_ENV_ID,
)


def test_step_after_termination_raises():
    env = FingerTrajectoryEnv()
    env.reset()
    _, _, term, _, _ = env.step(np.array([-1.0, 0.0, 0.0]))  # joint 1 below pi/2 at once
    assert term
    with pytest.raises(FingerRLError, match="after the episode ended"):
        env.step(np.zeros(3))
    env.reset()
    env.step(np.zeros(3))  # a reset clears it


@pytest.mark.parametrize("noise", [0.05, 1.0, 5.0])
def test_init_noise_keeps_the_start_in_range(noise):
    env = FingerTrajectoryEnv(init_noise=noise)
    for seed in range(20):
        q = env.reset(seed=seed)[0][2:5]
        assert np.all(q >= SPEC_LOWER) and np.all(q <= SPEC_UPPER), q
        assert np.all(q - SPEC_LOWER <= noise + 1e-15)
    assert np.any(q > SPEC_LOWER)


@pytest.mark.parametrize("env_id", IDS)
def test_spec_has_episode_length_and_threshold(env_id):
    spec = gym.spec(env_id)
    bonus = 5.0 * 1000 if env_id in IDS[2:] else 0.0  # v1's and v2's alive bonus over an episode
    actions = 100 if env_id == finger_rl.LEARNABLE_ENV_ID else 1000  # v2 holds each action for 10 ms
    assert spec.max_episode_steps == actions and spec.reward_threshold == -650.0 + bonus


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_without_warnings(env_id):
    for kwargs in (
        {},
        {"render_mode": "rgb_array"},
        {"observe_scale": True, "selector": "swing", "scale": 1.2},
    ):
        env = gym.make(env_id, disable_env_checker=True, **kwargs).unwrapped
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env)
        assert not caught, [str(w.message) for w in caught]


def test_observation_bounds_are_finite_and_hold_at_failure():
    space = FingerTrajectoryEnv().observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert np.all(space.low[2:5] < SPEC_LOWER) and np.all(space.high[2:5] > SPEC_UPPER)
    # the lightest finger driven bang-bang from the middle of the range: the failing step stays inside
    env = FingerTrajectoryEnv(scale=0.5)
    for action in ([1, -1, 1], [-1, 1, 1], [1, 1, 1]):
        env.reset()
        env.set_state([2.3, 0.8, 0.8], np.zeros(3))
        for _ in range(1000):
            obs, _, term, _, _ = env.step(np.array(action, float))
            assert space.contains(obs)
            if term:
                break
        assert term
    with pytest.raises(FingerRLError, match="set_state"):
        env.set_state([2.3, 0.8, 0.8], [0, 0, 1e5])


@pytest.mark.parametrize("num_envs", [2.5, -1, 0, True, "2"])
def test_num_envs_must_be_a_whole_number(num_envs):
    with pytest.raises(FingerRLError, match="num_envs"):
        gym.make_vec(finger_rl.ENV_ID, num_envs=num_envs, vectorization_mode="vector_entry_point")
    with pytest.raises(FingerRLError, match="num_envs"):
        FingerTrajectoryVectorEnv(num_envs=num_envs)


def test_render_rgb_array_draws_the_finger():
    env = gym.make(finger_rl.ENV_ID, render_mode="rgb_array", selector="linear")
    env.reset()
    first = env.render()
    assert first.shape == (320, 320, 3) and first.dtype == np.uint8
    env.unwrapped.set_state([2.8, 1.2, 1.0], np.zeros(3))
    bent = env.render()
    assert np.count_nonzero(np.any(first != bent, axis=2)) > 200  # the finger moved on the picture
    assert FingerTrajectoryEnv().render() is None
    with pytest.raises(FingerRLError, match="render_mode"):
        FingerTrajectoryEnv(render_mode="human")


def test_record_video_writes_a_video(tmp_path):
    imageio = pytest.importorskip("imageio")
    pytest.importorskip("moviepy")
    env = gym.wrappers.RecordVideo(
        gym.make(finger_rl.ENV_ID, render_mode="rgb_array"),
        str(tmp_path / "videos"),
        name_prefix="finger",
        disable_logger=True,
    )
    env.reset(seed=0)
    for _ in range(12):  # sagging under gravity; a short clip
        _, _, term, trunc, _ = env.step(np.array([0.1, 0.0, 0.0]))
        if term or trunc:
            break
    env.close()
    videos = list((tmp_path / "videos").glob("finger*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
    frames = imageio.mimread(videos[0], memtest=False)
    assert len(frames) >= 2 and frames[0].shape[:2] == (320, 320)


# -- the learnable variant -----------------------------------------------------------------------------------
def test_learnable_failure_charges_the_steps_cut_off():
    env = gym.make(finger_rl.LEARNABLE_V0_ENV_ID)
    env.reset()
    env.unwrapped.set_state([math.pi / 2 + 1e-4, 0.5, 0.5], np.zeros(3), step_count=299)
    obs, reward, term, _, info = env.step(np.array([-1.0, 0.0, 0.0]))
    assert term and env.unwrapped.step_count == 300
    left, gamma = 1000 - 300, 0.99
    expected = spec_failure_reward(np.linalg.norm(spec_excess(obs[2:5]))) - 5 * (1 - gamma**left) / (
        1 - gamma
    )
    assert reward == pytest.approx(expected, abs=1e-12)
    assert reward < -400  # failing early never pays
    paper = gym.make(finger_rl.ENV_ID)  # the default stays the paper's
    paper.reset()
    paper.unwrapped.set_state([math.pi / 2 + 1e-4, 0.5, 0.5], np.zeros(3), step_count=299)
    assert -20 <= paper.step(np.array([-1.0, 0.0, 0.0]))[1] <= -10
    with pytest.raises(FingerRLError, match="failure_cost"):
        FingerTrajectoryEnv(failure_cost="free")
    with pytest.raises(FingerRLError, match="discount"):
        FingerTrajectoryEnv(discount=1.0)


def test_gravity_compensation_holds_a_tilted_finger_with_zero_action():
    q0 = np.array([2.2, 0.6, 0.5])
    held, free = gym.make(finger_rl.LEARNABLE_V0_ENV_ID).unwrapped, FingerTrajectoryEnv()
    for env in (held, free):
        env.reset()
        env.set_state(q0, np.zeros(3))
    for _ in range(50):
        oh, *_, ih = held.step(np.zeros(3))
        of, _, term, _, _ = free.step(np.zeros(3))
    np.testing.assert_allclose(oh[2:5], q0, atol=1e-9)
    # units: N m, as info["torque"]
    np.testing.assert_allclose(ih["torque"], held.dynamics.gravity(q0), atol=1e-12)
    assert np.abs(of[2:5] - q0).max() > 0.05  # without it the finger falls
    venv = FingerTrajectoryVectorEnv(num_envs=2, gravity_compensation=True, scales=[0.9, 1.2])
    venv.reset()
    venv.set_state(np.tile(q0, (2, 1)), np.zeros((2, 3)))
    for _ in range(50):
        vobs, *_ = venv.step(np.zeros((2, 3)))
    np.testing.assert_allclose(vobs[:, 2:5], np.tile(q0, (2, 1)), atol=1e-9)
