"""The computed-torque demonstrations as a Minari dataset: written whole, read back through
minari, and each episode's actions replayed through the env give its observations and rewards."""

import gymnasium as gym
import numpy as np
import pytest

import finger_rl
from finger_rl.errors import ConfigError, OutputError, ScaleError, SelectorError

pytest.importorskip("minari", reason="Minari is an extra: pip install '.[demos]'")
from finger_rl.learn import demos  # noqa: E402


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    demos.record_dataset(out, selectors=["linear", (0.3, 0.7)], scales=(0.9,), episodes=1, seed=3)
    return out


def test_dataset_loads_through_minari_and_replays_exactly(dataset_dir):
    ds = demos.load_dataset(dataset_dir)
    assert ds.total_episodes == 2
    assert ds.recover_environment().spec.id == finger_rl.ENV_ID
    env = gym.make(finger_rl.ENV_ID)
    for episode, selector in zip(ds.iterate_episodes(), ["linear", (0.3, 0.7)], strict=True):
        assert episode.observations.shape == (len(episode.actions) + 1, 8)
        obs, _ = env.reset(options={"selector": selector, "scale": 0.9})
        np.testing.assert_array_equal(episode.observations[0], obs)
        for k, action in enumerate(episode.actions):
            obs, reward, terminated, truncated, _ = env.step(action)
            np.testing.assert_allclose(episode.observations[k + 1], obs, rtol=0, atol=1e-12)
            assert episode.rewards[k] == pytest.approx(reward, abs=1e-9)
        assert truncated and not terminated  # the reference completes the whole second


def test_existing_dataset_is_never_overwritten(dataset_dir):
    with pytest.raises(OutputError, match="already holds a dataset"):
        demos.record_dataset(dataset_dir, selectors=["linear"], episodes=1)


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"episodes": 0}, ConfigError),
        ({"episodes": 1.5}, ConfigError),
        ({"noise": -0.1}, ConfigError),
        ({"noise": float("nan")}, ConfigError),
        ({"scales": (3.0,)}, ScaleError),
        ({"selectors": ["zigzag"]}, SelectorError),
    ],
)
def test_bad_options_are_refused_before_recording(tmp_path, kwargs, error):
    with pytest.raises(error):
        demos.record_dataset(tmp_path / "d", **kwargs)
    assert not (tmp_path / "d").exists()


def test_cli_writes_the_dataset_and_refuses_bad_flags(tmp_path):
    from conftest import run_cli

    done = run_cli("demos", "--out", tmp_path, "--selector", "ramp", "--scale", "1.1")
    assert done.returncode == 0, done.stderr
    assert demos.load_dataset(tmp_path).total_steps == 1000
    for flags in (["--noise", "nan"], ["--episodes", "0"], ["--scale", "7"]):
        bad = run_cli("demos", "--out", tmp_path / "bad", *flags)
        assert (
            bad.returncode == 2
            and len(bad.stderr.strip().splitlines()) == 1
            and "Traceback" not in bad.stderr
        )
