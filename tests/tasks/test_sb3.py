"""Stable-Baselines3 (an optional extra) trains on the registered env unchanged: its checker
accepts the env, and a short TD3 run stores the env's own transitions and changes its actor."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import finger_rl

sb3 = pytest.importorskip(
    "stable_baselines3", reason="stable-baselines3 is an optional extra: pip install '.[sb3]'"
)


def test_sb3_env_checker_accepts_the_env():
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make(finger_rl.ENV_ID).unwrapped, warn=True)  # raises on any violation of the API


def test_sb3_td3_learns_from_the_envs_own_transitions():
    env = gym.make(finger_rl.ENV_ID, selector="linear")
    model = sb3.TD3(
        "MlpPolicy",
        env,
        learning_starts=50,
        batch_size=32,
        seed=0,
        verbose=0,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(total_timesteps=120)  # 70 gradient steps after the warm-up
    assert model.num_timesteps == 120
    # the updates changed the actor
    assert any(not torch.equal(a, b) for a, b in zip(before, model.actor.parameters(), strict=True))
    buf, n = model.replay_buffer, model.replay_buffer.size()
    obs, actions, rewards = buf.observations[:n, 0], buf.actions[:n, 0], buf.rewards[:n, 0]
    # each stored reward is the env's for that state and action: replay the first episode's start
    check = finger_rl.tasks.env.FingerTrajectoryEnv(selector="linear")
    first, _ = check.reset()
    np.testing.assert_array_equal(obs[0], first)  # the rest state, the selector (0, 1) in front
    _, reward, *_ = check.step(actions[0])
    assert rewards[0] == pytest.approx(reward, rel=1e-6)
    assert np.all((rewards <= 0) & (rewards >= -20))  # SPEC: tracking in [-5, 0], failure in [-20, -10]
    action, _ = model.predict(first, deterministic=True)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)
