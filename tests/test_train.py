"""The training loop and the train / evaluate CLI: resume is bit-identical, budgets are totals,
signals checkpoint, bad input exits 2 and leaves what was saved intact."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from finger_rl import cli
from finger_rl.config import load_config
from finger_rl.train import CHECKPOINT, Trainer, load_checkpoint

TINY = (Path(__file__).resolve().parents[1] / "configs" / "smoke.toml").read_text()  # the smoke-test config


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def _train(argv):
    return cli.main(["train", "--no-progress", *map(str, argv)])


def _flat(state_dict):
    return torch.cat([v.flatten().double() for v in state_dict.values()])


def _same_nets(a, b):
    for key in ("actor", "critic", "actor_target", "critic_target"):
        ta, tb = a["agent"][key], b["agent"][key]
        assert ta.keys() == tb.keys()
        for k in ta:
            assert torch.equal(ta[k], tb[k]), f"{key}.{k} differs"


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_resume_is_bit_identical_to_an_uninterrupted_run(tiny, tmp_path, algo):
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert _train(["--config", tiny, "--algo", algo, "--out", straight, "--max-steps", 260]) == 0
    assert _train(["--config", tiny, "--algo", algo, "--out", split, "--max-steps", 110]) == 0
    mid = load_checkpoint(split / CHECKPOINT)
    assert mid["loop"]["env_steps"] == 110 and mid["loop"]["stop_reason"] == "max_steps"
    assert _train(["--out", split, "--resume", "--max-steps", 260]) == 0  # the budget is a total
    a, b = load_checkpoint(straight / CHECKPOINT), load_checkpoint(split / CHECKPOINT)
    assert a["loop"]["env_steps"] == b["loop"]["env_steps"] == 260
    assert a["config"]["algo"] == algo
    _same_nets(a, b)
    if algo != "ddpg":
        for key in ("critic2", "critic2_target"):
            for k in a["agent"][key]:
                assert torch.equal(a["agent"][key][k], b["agent"][key][k])
    if algo == "sac":
        assert torch.equal(a["agent"]["log_alpha"], b["agent"]["log_alpha"])
    for opt in ("actor_opt", "critic_opt"):
        sa, sb = a["agent"][opt]["state"], b["agent"][opt]["state"]
        for k in sa:
            assert torch.equal(sa[k]["exp_avg"], sb[k]["exp_avg"])
    for ring in ("True", "False"):
        for field in ("obs", "action", "reward", "next_obs"):
            np.testing.assert_array_equal(a["buffer"][ring][field], b["buffer"][ring][field])
    assert np.array_equal(a["noise"], b["noise"])
    assert a["rng"] == b["rng"]
    # the logs of the split run hold exactly the rows of the straight one
    for name in ("episodes.csv", "evaluations.csv"):
        rows_a = [r.split(",")[:-1] for r in (straight / name).read_text().splitlines()]
        rows_b = [r.split(",")[:-1] for r in (split / name).read_text().splitlines()]
        # the wall-time column differs; every other column must agree
        strip = lambda rows, col: [[c for i, c in enumerate(r) if i != col] for r in rows]
        col = rows_a[0].index("wall_s") if "wall_s" in rows_a[0] else -1
        assert strip(rows_a, col) == strip(rows_b, col), name


def test_same_seed_same_numbers_and_other_seed_differs(tiny, tmp_path):
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        assert _train(["--config", tiny, "--seed", seed, "--out", tmp_path / name, "--max-steps", 80]) == 0
    a, b, c = (load_checkpoint(tmp_path / n / CHECKPOINT) for n in "abc")
    _same_nets(a, b)
    assert not torch.equal(_flat(a["agent"]["actor"]), _flat(c["agent"]["actor"]))


def test_config_saved_and_reloadable(tiny, tmp_path):
    out = tmp_path / "run"
    assert _train(["--config", tiny, "--out", out, "--max-steps", 1]) == 0
    saved = load_config(out / "config.toml")
    assert saved.batch_size == 32 and saved.bc_updates == 40 and saved.name == "fast"
    assert saved.deviations == load_config("fast").deviations


def _start(tiny, out):
    return subprocess.Popen([sys.executable, "-m", "finger_rl.cli", "train", "--no-progress", "--config", str(tiny),
                             "--out", str(out), "--max-steps", "100000000"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for(predicate, proc, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and not predicate():
        assert proc.poll() is None, proc.communicate(timeout=5)
        time.sleep(0.1)
    assert predicate()


def test_sigterm_checkpoints_and_exits_cleanly(tiny, tmp_path):
    out = tmp_path / "run"
    proc = _start(tiny, out)
    # wait until RL is under way: the evaluation after the clone is logged
    _wait_for(lambda: (out / "evaluations.csv").exists() and len((out / "evaluations.csv").read_text().splitlines()) >= 2, proc)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr.decode()
    assert b"Traceback" not in stderr
    ckpt = load_checkpoint(out / CHECKPOINT)
    assert ckpt["loop"]["stop_reason"] == "signal SIGTERM"
    steps = ckpt["loop"]["env_steps"]
    assert _train(["--out", out, "--resume", "--max-steps", steps + 5]) == 0
    assert load_checkpoint(out / CHECKPOINT)["loop"]["env_steps"] == steps + 5


def test_sigint_during_pretraining_keeps_the_start_checkpoint(tiny, tmp_path):
    out = tmp_path / "run"
    proc = _start(tiny, out)
    _wait_for(lambda: (out / CHECKPOINT).exists(), proc)  # written before pretraining starts
    before = (out / CHECKPOINT).read_bytes()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0 and b"Traceback" not in stderr, stderr.decode()
    after = load_checkpoint(out / CHECKPOINT)
    if after["loop"]["stop_reason"] == "":  # stopped inside pretraining: the start is untouched
        assert (out / CHECKPOINT).read_bytes() == before
    else:  # the signal landed after the clone: a normal stop
        assert after["loop"]["stop_reason"] == "signal SIGINT"
    assert _train(["--out", out, "--resume", "--max-steps", 30]) == 0
    assert load_checkpoint(out / CHECKPOINT)["loop"]["env_steps"] == 30


def _one_line_exit_2(capsys, argv):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err
    return err


def test_bad_input_exits_2_and_keeps_the_saved_run(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    assert _train(["--config", tiny, "--out", out, "--max-steps", 20]) == 0
    before = (out / CHECKPOINT).read_bytes()
    capsys.readouterr()
    assert "already holds a run" in _one_line_exit_2(capsys, ["train", "--config", str(tiny), "--out", str(out)])
    assert "keeps its seed" in _one_line_exit_2(capsys, ["train", "--out", str(out), "--resume", "--seed", "9"])
    assert "nothing to resume" in _one_line_exit_2(capsys, ["train", "--out", str(tmp_path / "empty"), "--resume"])
    bad = tmp_path / "bad.toml"
    bad.write_text('preset = "fast"\nbatch_sise = 3\n')
    assert "unknown keys" in _one_line_exit_2(capsys, ["train", "--config", str(bad), "--out", str(tmp_path / "x")])
    bad.write_text('preset = "fast"\ngamma = 1.5\n')
    assert "gamma" in _one_line_exit_2(capsys, ["train", "--config", str(bad), "--out", str(tmp_path / "x")])
    bad.write_text('preset = "fast"\nbatch_size = "many"\n')
    assert "batch_size" in _one_line_exit_2(capsys, ["train", "--config", str(bad), "--out", str(tmp_path / "x")])
    bad.write_text("this is = = not toml")
    assert "TOML" in _one_line_exit_2(capsys, ["train", "--config", str(bad), "--out", str(tmp_path / "x")])
    assert "unknown algo" in _one_line_exit_2(capsys, ["train", "--algo", "ppo", "--out", str(tmp_path / "x")])
    bad.write_text('preset = "fast"\nscale_range = [1.2, 0.9]\n')
    assert "inverted" in _one_line_exit_2(capsys, ["train", "--config", str(bad), "--out", str(tmp_path / "x")])
    assert "neither a preset" in _one_line_exit_2(capsys, ["train", "--config", "fastest", "--out", str(tmp_path / "x")])
    assert "scale" in _one_line_exit_2(capsys, ["evaluate", str(out), "--scale", "7"])
    assert "selector" in _one_line_exit_2(capsys, ["evaluate", str(out), "--selector", "zigzag"])
    assert "no run directory" in _one_line_exit_2(capsys, ["evaluate", str(tmp_path / "missing")])
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / CHECKPOINT).write_bytes(before[: len(before) // 3])
    assert "not a readable checkpoint" in _one_line_exit_2(capsys, ["evaluate", str(corrupt)])
    assert "not a readable checkpoint" in _one_line_exit_2(capsys, ["train", "--out", str(corrupt), "--resume"])
    (corrupt / CHECKPOINT).write_bytes(b"not a checkpoint at all")
    assert "checkpoint" in _one_line_exit_2(capsys, ["evaluate", str(corrupt / CHECKPOINT)])
    assert (out / CHECKPOINT).read_bytes() == before


def test_budget_in_minutes_is_a_total(tiny, tmp_path):
    out = tmp_path / "run"
    trainer = Trainer(load_config(tiny), out)
    state = trainer.run(max_minutes=1e-9, progress=False)
    assert state.stop_reason == "max_minutes"
    resumed = Trainer.resume(out)
    assert resumed.run(max_minutes=1e-9, progress=False).env_steps == state.env_steps  # no new budget


def test_scale_randomisation_draws_within_the_range_and_logs_it(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(TINY + "scale_range = [0.9, 1.25]\n")
    out = tmp_path / "run"
    trainer = Trainer(load_config(path), out)
    trainer.run(max_steps=150, progress=False)

    rows = list(csv.DictReader(open(out / "episodes.csv")))
    scales = [float(r["scale"]) for r in rows]
    assert len(scales) >= 3
    assert all(0.9 <= x <= 1.25 for x in scales)
    assert len(set(scales)) == len(scales)  # drawn afresh each episode


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_one_update_is_deterministic_under_a_seed(algo):
    import dataclasses

    from finger_rl.agents import make_agent
    from finger_rl.agents.ddpg import ReplayBuffer

    def one(seed):
        torch.manual_seed(seed)
        rng = np.random.default_rng(seed)
        config = dataclasses.replace(load_config("paper"), algo=algo)
        agent = make_agent(config)
        buf = ReplayBuffer(1000)
        for i in range(64):
            buf.add(rng.normal(size=8), rng.uniform(-1, 1, 3), -rng.uniform(), rng.normal(size=8), i % 9 == 0)
        for _ in range(3):
            agent.update(buf.sample(rng, 32, 6 / 32))
        return agent.state_dict()

    a, b, c = one(5), one(5), one(6)
    for key in ("actor", "critic"):
        for k in a[key]:
            assert torch.equal(a[key][k], b[key][k])
    assert not all(torch.equal(a["actor"][k], c["actor"][k]) for k in a["actor"])


def test_end_repeats_weigh_the_last_100_steps_of_each_demonstration(tiny, tmp_path):
    """bc_end_repeats puts each demonstration state of the last 100 steps into the clone's data
    that many times; the rest of the data is unchanged, and 0 is refused."""
    import dataclasses

    from finger_rl.config import ConfigError
    from finger_rl.train import NOISE_FADE_STEPS

    base = load_config(tiny)
    demos = {}
    for repeats in (1, 3):
        trainer = Trainer(dataclasses.replace(base, bc_end_repeats=repeats).validate(), tmp_path / f"r{repeats}")
        trainer.run(max_steps=0, progress=False)
        demos[repeats] = trainer.demos[0]
    # the smoke config records one clean demonstration per selector, and each completes
    extra = len(base.selectors) * NOISE_FADE_STEPS * (3 - 1)
    assert len(demos[3]) == len(demos[1]) + extra
    tail = demos[1][-NOISE_FADE_STEPS:]  # the last selector's last 100 states, each once ...
    assert np.array_equal(demos[3][-3 * NOISE_FADE_STEPS::3], tail)  # ... and three times
    with pytest.raises(ConfigError, match="bc_end_repeats"):
        dataclasses.replace(base, bc_end_repeats=0).validate()



def test_batched_demonstrations_match_one_episode_after_another(tiny, tmp_path):
    """bc_batched_env records the same demonstrations through the batched env as the single env
    does one by one (noise off, so the random draws cannot differ), to the batched step's 1e-12."""
    import dataclasses

    base = dataclasses.replace(load_config(tiny), bc_episodes=2, bc_noise=0.0, bc_updates=0)
    demos = {}
    for batched in (False, True):
        trainer = Trainer(dataclasses.replace(base, bc_batched_env=batched).validate(), tmp_path / f"b{batched}")
        trainer._pretrain()
        demos[batched] = trainer.demos
        assert trainer.state.demo_steps == 4 * 1000  # 2 selectors x 2 episodes, each complete
    assert demos[True][0].shape == demos[False][0].shape
    np.testing.assert_allclose(demos[True][0], demos[False][0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(demos[True][1], demos[False][1], rtol=0, atol=1e-9)
    # with scale_range each batched finger has its own drawn scale, which the 9th input carries
    trainer = Trainer(dataclasses.replace(base, bc_batched_env=True, scale_range=(0.9, 1.25), observe_scale=True).validate(), tmp_path / "obs")
    trainer._pretrain()
    seen = np.unique(trainer.demos[0][:, 8])
    assert len(seen) == 4 and np.all((seen >= 0.9) & (seen <= 1.25))


def test_evaluation_at_several_scales_ranks_by_the_worst(tmp_path):
    """With eval_scales every noiseless evaluation runs each selector at each scale through the
    batched env; the log and best.pt carry the worst scale, best.pt the per-scale detail too."""

    path = tmp_path / "c.toml"
    path.write_text(TINY + "scale_range = [0.9, 1.25]\nobserve_scale = true\nbc_batched_env = true\neval_scales = [0.9, 1.25]\n")
    trainer = Trainer(load_config(path), tmp_path / "run")
    trainer.run(max_steps=0, progress=False)
    res = trainer.state.last_eval
    from finger_rl import evaluate as ev

    for scale in (0.9, 1.25):  # each row is that scale's own episode, the scale fed to the network
        alone = ev.noiseless_check(lambda obs: trainer.agent.act(trainer._input(obs, scale)), scale)
        for sel in ("sinusoidal", "linear"):
            row = res[sel]["by_scale"][f"{scale:g}"]
            assert row["steps"] == alone[sel]["steps"] and row["return"] == pytest.approx(alone[sel]["return"], rel=1e-6)
    for sel in ("sinusoidal", "linear"):
        rows = res[sel]["by_scale"]
        assert set(rows) == {"0.9", "1.25"}
        assert res[sel]["steps"] == min(r["steps"] for r in rows.values())
        assert res[sel]["return"] == min(r["return"] for r in rows.values())
    logged = list(csv.DictReader(open(tmp_path / "run" / "evaluations.csv")))
    assert len(logged) == 1 and int(logged[0]["sinusoidal_steps"]) == res["sinusoidal"]["steps"]
    best = torch.load(tmp_path / "run" / "best.pt", weights_only=False)
    assert best["evaluation"]["linear"]["by_scale"].keys() == {"0.9", "1.25"}
    from finger_rl.config import ConfigError

    for bad, what in (("[0.9, 3.0]", "eval_scales"), ("[1.0, 1.0000001]", "repeats"), ("[true]", "numbers")):
        path.write_text(TINY + f"eval_scales = {bad}\n")
        with pytest.raises(ConfigError, match=what):
            load_config(path)


@pytest.mark.parametrize("num_envs", [1, 3])
def test_scale_randomised_runs_resume_bit_identically_with_one_or_several_fingers(tmp_path, num_envs):
    """With scale_range each episode has its own scale, and a run split mid-episode resumes at
    it. With num_envs > 1 the fingers step together through the batched env, each logging its
    own episodes; the split falls right after one finger's episode ended."""

    path = tmp_path / "c.toml"
    path.write_text(TINY + f"scale_range = [0.9, 1.25]\nnum_envs = {num_envs}\n")
    straight, split = tmp_path / "straight", tmp_path / "split"
    total = 330
    assert _train(["--config", path, "--out", straight, "--max-steps", total]) == 0
    rows = list(csv.DictReader(open(straight / "episodes.csv")))
    # split right after an episode end (several fingers) or mid-episode (one finger)
    cut = int(rows[1]["env_steps"]) if num_envs > 1 else int(rows[1]["env_steps"]) + 7
    assert _train(["--config", path, "--out", split, "--max-steps", cut]) == 0
    mid = load_checkpoint(split / CHECKPOINT)
    assert mid["loop"]["env_steps"] == cut
    if num_envs > 1:
        assert not all(mid["loop"]["fingers"]["in_episode"])  # a finger waits for its next episode
    else:
        assert mid["loop"]["in_episode"] and mid["loop"]["episode_scale"] != 1.0
    assert _train(["--out", split, "--resume", "--max-steps", total]) == 0
    a, b = load_checkpoint(straight / CHECKPOINT), load_checkpoint(split / CHECKPOINT)
    assert a["loop"]["env_steps"] == b["loop"]["env_steps"] == total  # 110 steps of 3 fingers, or 330 of one
    _same_nets(a, b)
    assert a["loop"]["fingers"] == b["loop"]["fingers"]
    np.testing.assert_array_equal(a["env"]["q"], b["env"]["q"])
    assert [{**r, "wall_s": 0} for r in rows] == [{**r, "wall_s": 0} for r in csv.DictReader(open(split / "episodes.csv"))]
    assert len(rows) >= 3 and {r["selector"] for r in rows} == {"sinusoidal", "linear"}
    scales = [float(r["scale"]) for r in rows]
    assert all(0.9 <= x <= 1.25 for x in scales) and len(set(scales)) == len(scales)  # drawn afresh each episode
    assert np.shape(a["env"]["q"]) == ((num_envs, 3) if num_envs > 1 else (3,))


def test_a_checkpoint_from_before_the_batched_env_resumes(tiny, tmp_path):
    """Checkpoints written before num_envs existed have no per-finger state; they still resume."""
    out = tmp_path / "run"
    assert _train(["--config", tiny, "--out", out, "--max-steps", 110]) == 0
    ckpt = load_checkpoint(out / CHECKPOINT)
    del ckpt["loop"]["fingers"]
    for key in ("num_envs", "eval_scales", "bc_batched_env"):
        del ckpt["config"][key]
    torch.save(ckpt, out / CHECKPOINT)
    assert _train(["--out", out, "--resume", "--max-steps", 200]) == 0
    assert load_checkpoint(out / CHECKPOINT)["loop"]["env_steps"] == 200


def test_clone_selection_keeps_the_best_checked_clone_without_changing_the_updates(tiny, tmp_path):
    """bc_select_every checks the clone every N updates and at the end and keeps the best by
    rank_key; the checks draw no random numbers, so the cloning itself is unchanged."""
    import dataclasses

    from finger_rl import evaluate as ev

    base = dataclasses.replace(load_config(tiny), bc_updates=40)
    plain = Trainer(base, tmp_path / "plain")
    plain._pretrain()
    chosen = Trainer(dataclasses.replace(base, bc_select_every=10).validate(), tmp_path / "chosen")
    chosen._pretrain()
    assert chosen.rng.bit_generator.state == plain.rng.bit_generator.state
    assert chosen.state.bc_selected_update in (10, 20, 30, 40) and plain.state.bc_selected_update is None
    assert ev.rank_key(chosen._noiseless_check()) >= ev.rank_key(plain._noiseless_check())
    same = all(torch.equal(a, b) for a, b in zip(chosen.agent.actor.state_dict().values(), plain.agent.actor.state_dict().values()))
    assert same == (chosen.state.bc_selected_update == 40)  # the last clone is kept only when it ranked best


def test_clone_selection_spans_the_dagger_rounds(tiny, tmp_path):
    """With DAgger rounds the kept clone is the best of every check of every round, and the
    update count it was taken at runs on over the rounds (40 cloning updates, then 20)."""
    import dataclasses

    from finger_rl import evaluate as ev

    config = dataclasses.replace(load_config(tiny), bc_updates=40, bc_dagger_rounds=1, bc_select_every=10).validate()
    trainer = Trainer(config, tmp_path / "run")
    check, keys = trainer._noiseless_check, []

    def recording():
        result = check()
        keys.append(ev.rank_key(result))
        return result

    trainer._noiseless_check = recording
    trainer._pretrain()
    assert len(keys) == 4 + 2
    assert ev.rank_key(check()) == max(keys)
    assert trainer.state.bc_selected_update == [10, 20, 30, 40, 50, 60][keys.index(max(keys))]
    assert "of 60 cloning updates (the first 40 before DAgger)" in trainer.summary()
    rows = list(csv.DictReader(open(tmp_path / "run" / "clone_checks.csv")))
    assert [(int(r["round"]), int(r["updates"])) for r in rows] == [(0, 10), (0, 20), (0, 30), (0, 40), (1, 50), (1, 60)]
    assert [[int(r["completed"]), int(r["steps"]), -float(r["worst_waypoint_mm"])] for r in rows] == [
        [k[0], k[1], pytest.approx(k[2], abs=1e-6)] for k in keys]
    kept = [int(r["updates"]) for r in rows if r["best_so_far"] == "True"]
    assert kept[0] == 10 and kept[-1] == trainer.state.bc_selected_update
