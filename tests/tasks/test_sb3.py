"""Stable-Baselines3 (an optional extra) trains on the registered env unchanged: its checker
accepts the env, and a short TD3 run stores the env's own transitions and changes its actor. On
the learnable variant, SB3's SAC and rl-zoo3 (with the shipped config) train for a tiny budget and
their policies run on from rest (the learnable variant is finger_rl.LEARNABLE_ENV_ID, v2)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import finger_rl

sb3 = pytest.importorskip(
    "stable_baselines3", reason="stable-baselines3 is an optional extra: pip install '.[sb3]'"
)


@pytest.fixture(autouse=True)
def sb3_logs_in_tmp(tmp_path, monkeypatch):
    """SB3 makes a log folder (SB3_LOGDIR, else the system temp dir) for every learn() call."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3-logs"))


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


def _steps_from_rest(model, env_id, steps=50):
    """How many steps the model's deterministic policy lasts from the env's start (at most `steps`)."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    for k in range(1, steps + 1):
        obs, _, terminated, _, _ = env.step(model.predict(obs, deterministic=True)[0])
        if terminated:
            return k
    return steps


@pytest.fixture
def one_thread():
    """torch on one thread: on a shared machine its second one spins, at 10x the CPU time an update."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_sb3_sac_on_the_learnable_variant_runs_past_step_1(one_thread):
    # SB3's SAC defaults but for the warm-up, so a tiny budget learns at all; the learning result
    # itself takes minutes (scripts/bench/learnable_sb3.py). v2's 100 actions an episode: the
    # first 200 are two episodes, and 50 are 500 ms
    env = gym.make(finger_rl.LEARNABLE_ENV_ID)
    model = sb3.SAC("MlpPolicy", env, learning_starts=100, seed=0, verbose=0, device="cpu")
    model.learn(total_timesteps=200)
    buf = model.replay_buffer
    assert buf.size() == 200 and buf.dones[:200].sum() == 2  # two episodes of 100 actions ended
    assert buf.timeouts[:200].sum() == 2  # by the time limit, neither by leaving the range
    assert _steps_from_rest(model, finger_rl.LEARNABLE_ENV_ID) == 50


@pytest.mark.heavy(10)
def test_rl_zoo3_trains_the_shipped_config(tmp_path):
    pytest.importorskip("rl_zoo3", reason="rl-zoo3 is an optional extra: pip install '.[zoo]'")
    import subprocess
    import sys
    from pathlib import Path

    conf = Path(__file__).resolve().parents[2] / "configs" / "rl_zoo3" / "td3.yml"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "rl_zoo3.train",
            "--algo",
            "td3",
            "--env",
            finger_rl.LEARNABLE_ENV_ID,
            "--gym-packages",
            "finger_rl",
            "--conf-file",
            str(conf),
            "-n",
            "110",
            "--eval-freq",
            "-1",
            "-f",
            str(tmp_path),
            "--device",
            "cpu",
            "--seed",
            "0",
            "--num-threads",
            "1",
            "--verbose",
            "0",
        ],
        check=True,
        capture_output=True,
        timeout=600,
    )
    (saved,) = tmp_path.glob("td3/*/*.zip")
    assert _steps_from_rest(sb3.TD3.load(saved, device="cpu"), finger_rl.LEARNABLE_ENV_ID) == 50
