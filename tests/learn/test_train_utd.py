"""env_steps_per_update, the update-to-data knob: its updates fall on every K-th transition over
all fingers, a resume keeps the count, and a bad value is one line naming the knob."""

import pytest
from helpers import same_nets, smoke_toml, train_cli

from finger_rl.cli import app as cli
from finger_rl.errors import ConfigError
from finger_rl.learn.config import FAST, config_toml, load_config
from finger_rl.learn.loop import updates_due
from finger_rl.learn.state import CHECKPOINT, load_checkpoint
from finger_rl.learn.trainer import Trainer


@pytest.mark.parametrize("k, n, ups", [(1, 1, 1), (1, 8, 2), (4, 1, 1), (4, 3, 2), (8, 8, 1), (5, 16, 3)])
def test_updates_fall_on_every_kth_transition(k, n, ups):
    c = FAST.replace(env_steps_per_update=k, updates_per_step=ups, num_envs=n)
    owed = [updates_due(steps, n, c) for steps in range(n, 40 * k * n + 1, n)]
    assert sum(owed) == (40 * k * n // k) * ups  # the total over a run: updates_per_step per K transitions
    if k == 1:
        assert set(owed) == {n * ups}  # K = 1: the plain loop, n x ups at every step
    if n == 1:
        assert [i for i, u in enumerate(owed, 1) if u] == list(range(k, 40 * k + 1, k))


def test_a_run_makes_one_update_per_k_transitions(tmp_path):
    config = load_config(smoke_toml(tmp_path)).replace(
        bc_episodes=0, bc_updates=0, env_steps_per_update=4, num_envs=3
    )
    t = Trainer(config, tmp_path / "run")
    calls = []
    update = t.agent.update
    t.agent.update = lambda *a, **kw: (calls.append(t.state.env_steps), update(*a, **kw))
    while len(t.buffer) < config.batch_size:
        t.step()
    calls.clear()
    start = t.state.env_steps
    for _ in range(20):
        t.step()
    assert len(calls) == t.state.env_steps // 4 - start // 4


def test_resume_keeps_the_update_count(tmp_path):
    path = smoke_toml(tmp_path, "env_steps_per_update = 3\nnum_envs = 2\n")
    # updates before and after the split
    config = load_config(path).replace(bc_episodes=0, bc_updates=0, batch_size=8)
    rl = tmp_path / "rl.toml"
    rl.write_text(config_toml(config))
    split, straight = tmp_path / "split", tmp_path / "straight"
    assert train_cli(["--config", rl, "--out", split, "--max-steps", 31]) == 0
    assert train_cli(["--out", split, "--resume", "--max-steps", 61]) == 0
    assert train_cli(["--config", rl, "--out", straight, "--max-steps", 61]) == 0
    same_nets(load_checkpoint(split / CHECKPOINT), load_checkpoint(straight / CHECKPOINT))


@pytest.mark.parametrize(
    "value, says",
    [
        ("0", "must be >= 1, got 0"),
        ("1.5", "must be an integer >= 1, got 1.5"),
        ('"2"', "must be an integer >= 1, got '2'"),
        ("true", "must be an integer >= 1, got True"),
    ],
)
def test_a_bad_value_is_one_line_naming_the_knob(tmp_path, capsys, value, says):
    path = tmp_path / "bad.toml"
    path.write_text(f'preset = "fast"\nenv_steps_per_update = {value}\n')
    with pytest.raises(ConfigError, match=f"env_steps_per_update {says}"):
        load_config(path)
    assert cli.main(["train", "--config", str(path), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"env_steps_per_update {says}" in err
