"""The training loop and the train CLI: resume is bit-identical, budgets are totals and count
pretraining, signals checkpoint, an edited config.toml is refused, bad input exits 2 with one
line and leaves what was saved intact, and `train --seed 1` meets the specialist's goal."""

import csv
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import same_nets, smoke_toml, train_cli

from finger_rl.cli import app as cli
from finger_rl.errors import ConfigError
from finger_rl.eval import evaluate as ev
from finger_rl.io import load_safe
from finger_rl.learn.config import load_config
from finger_rl.learn.policy import load_policy
from finger_rl.learn.pretrain import NOISE_FADE_STEPS
from finger_rl.learn.state import CHECKPOINT, load_checkpoint
from finger_rl.learn.trainer import Trainer


@pytest.fixture
def tiny(tmp_path):
    return smoke_toml(tmp_path)


def _rl_only_toml(folder):
    from finger_rl.learn.config import config_toml

    path = folder / "rl.toml"
    path.write_text(
        config_toml(
            load_config(smoke_toml(folder)).replace(bc_episodes=0, bc_updates=0, eval_every_iterations=25)
        )
    )
    return path


@pytest.fixture
def rl_only(tmp_path):
    """The smoke config without demonstrations: straight to RL (the tests of the RL loop, and
    those for which any saved run will do). Its untrained episodes end after a step or two, so
    it evaluates every 25 iterations, not 4: a few evaluations per run, not one (and a
    checkpoint) every 8 env steps."""
    return _rl_only_toml(tmp_path)


def _rows(path):
    return [{**r, "wall_s": 0} for r in csv.DictReader(open(path))]


@pytest.mark.heavy(9)
@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_resume_is_bit_identical_to_an_uninterrupted_run(rl_only, tmp_path, algo):
    straight, split, tiny = tmp_path / "straight", tmp_path / "split", rl_only
    # the split falls after the critic warm-up (60 steps), where the actor learns too, and
    # between two evaluations (every 25 iterations: the untrained episodes last a step or two)
    assert train_cli(["--config", tiny, "--algo", algo, "--out", straight, "--max-steps", 120]) == 0
    assert train_cli(["--config", tiny, "--algo", algo, "--out", split, "--max-steps", 80]) == 0
    mid = load_checkpoint(split / CHECKPOINT)
    assert mid["loop"]["env_steps"] == 80 and mid["loop"]["stop_reason"] == "max_steps"
    assert train_cli(["--out", split, "--resume", "--max-steps", 120]) == 0  # the budget is a total
    a, b = load_checkpoint(straight / CHECKPOINT), load_checkpoint(split / CHECKPOINT)
    assert a["loop"]["env_steps"] == b["loop"]["env_steps"] == 120 and a["config"]["algo"] == algo
    assert (
        len(_rows(split / "evaluations.csv")) >= 2
    )  # evaluations before and after the split are compared below
    same_nets(a, b)
    if algo == "sac":
        assert torch.equal(a["agent"]["log_alpha"], b["agent"]["log_alpha"])
    for opt in ("actor_opt", "critic_opt"):
        for k, v in a["agent"][opt]["state"].items():
            assert torch.equal(v["exp_avg"], b["agent"][opt]["state"][k]["exp_avg"])
    for ring in ("True", "False"):
        for field in ("obs", "action", "reward", "next_obs"):
            np.testing.assert_array_equal(a["buffer"][ring][field], b["buffer"][ring][field])
    assert np.array_equal(a["noise"], b["noise"]) and a["rng"] == b["rng"]
    for name in ("episodes.csv", "evaluations.csv"):  # every column but the wall time agrees
        assert _rows(straight / name) == _rows(split / name), name


def test_same_seed_same_numbers_and_other_seed_differs(rl_only, tmp_path):
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        assert (
            train_cli(["--config", rl_only, "--seed", seed, "--out", tmp_path / name, "--max-steps", 70]) == 0
        )
    a, b, c = (load_checkpoint(tmp_path / n / CHECKPOINT) for n in "abc")
    same_nets(a, b)
    assert not all(torch.equal(v, c["agent"]["actor"][k]) for k, v in a["agent"]["actor"].items())


def test_config_toml_records_only_what_is_in_force(tmp_path):
    path = smoke_toml(tmp_path, "tau = 0.01\n")
    out = tmp_path / "run"
    assert train_cli(["--config", path, "--out", out, "--max-steps", 1]) == 0
    text = (out / "config.toml").read_text()
    # the top-level table
    lines = {line.split(" = ")[0]: line for line in text.split("\n[")[0].splitlines() if " = " in line}
    assert lines["tau"] == "tau = 0.01"  # overridden: the fast deviation's why is not in force
    assert lines["batch_size"] == "batch_size = 32"
    assert lines["actor_lr"].startswith("actor_lr = 1e-05  # fast: ")  # in force: its why beside it
    assert "[deviations]" not in text and "[bc]" in text
    assert load_config(out / "config.toml") == load_config(path)


def _start(config, out):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "finger_rl.cli.app",
            "train",
            "--no-progress",
            "--config",
            str(config),
            "--out",
            str(out),
            "--max-steps",
            "100000000",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _wait_for(predicate, proc, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline and not predicate():
        assert proc.poll() is None, proc.communicate(timeout=5)
        time.sleep(0.05)
    assert predicate()


@pytest.mark.heavy(6)
def test_sigterm_checkpoints_and_exits_cleanly(rl_only, tmp_path):
    out = tmp_path / "run"
    proc = _start(rl_only, out)
    # wait until RL is under way (straight to RL: no demonstrations to record first): episodes are logged
    _wait_for(
        lambda: (out / "episodes.csv").exists() and len((out / "episodes.csv").read_text().splitlines()) >= 3,
        proc,
    )
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0 and b"Traceback" not in stderr, stderr.decode()
    ckpt = load_checkpoint(out / CHECKPOINT)
    assert ckpt["loop"]["stop_reason"] == "signal SIGTERM"
    steps = ckpt["loop"]["env_steps"]
    assert train_cli(["--out", out, "--resume", "--max-steps", steps + 5]) == 0
    assert load_checkpoint(out / CHECKPOINT)["loop"]["env_steps"] == steps + 5


@pytest.mark.heavy(13)
def test_a_signal_during_pretraining_keeps_the_start_and_the_resume_is_exact(tmp_path):
    config = smoke_toml(tmp_path, "", "slow.toml")
    config.write_text(config.read_text().replace("updates = 40", "updates = 400"))
    out, straight = tmp_path / "run", tmp_path / "straight"
    proc = _start(config, out)
    _wait_for(lambda: (out / CHECKPOINT).exists(), proc)  # written before pretraining starts
    proc.send_signal(signal.SIGINT)  # during the demonstrations
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0 and b"Traceback" not in stderr, stderr.decode()
    stopped = load_checkpoint(out / CHECKPOINT)["loop"]
    assert stopped["stop_reason"] == "signal SIGINT during pretraining" and stopped["elapsed_s"] > 0
    assert train_cli(["--out", out, "--resume", "--max-steps", 30]) == 0
    assert train_cli(["--config", config, "--out", straight, "--max-steps", 30]) == 0
    same_nets(load_checkpoint(out / CHECKPOINT), load_checkpoint(straight / CHECKPOINT))


def test_a_signal_between_the_start_checkpoint_and_the_loop_still_stops_cleanly(tmp_path, monkeypatch):
    """The start checkpoint is written while the Trainer is built, before the loop begins: a
    SIGINT landing then (here sent by the process to itself right after the build) must stop the
    run as one during pretraining, exit 0, not end it as an interrupt (exit 130)."""
    built = Trainer.__init__

    def build_then_signal(self, *args, **kwargs):
        built(self, *args, **kwargs)
        assert (self.run_dir / CHECKPOINT).exists()
        signal.raise_signal(signal.SIGINT)

    monkeypatch.setattr(Trainer, "__init__", build_then_signal)
    out = tmp_path / "run"
    assert train_cli(["--config", smoke_toml(tmp_path), "--out", out, "--max-steps", 30]) == 0
    assert load_checkpoint(out / CHECKPOINT)["loop"]["stop_reason"] == "signal SIGINT during pretraining"


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("saved")
    tiny = _rl_only_toml(root)  # any saved run will do: no demonstrations to record
    out = root / "run"
    assert train_cli(["--config", tiny, "--out", out, "--max-steps", 20]) == 0
    corrupt = root / "corrupt"
    corrupt.mkdir()
    (corrupt / CHECKPOINT).write_bytes((out / CHECKPOINT).read_bytes()[:5000])
    (root / "junk.pt").write_bytes(b"not a checkpoint at all")
    files = {
        "empty.toml": "",
        "unknown.toml": 'preset = "fast"\nbatch_sise = 3\n',
        "gamma.toml": 'preset = "fast"\ngamma = 1.5\n',
        "type.toml": 'preset = "fast"\nbatch_size = "many"\n',
        "broken.toml": "this is = = not toml",
        "inverted.toml": 'preset = "fast"\nscale_range = [1.2, 0.9]\n',
        "repeats.toml": 'preset = "fast"\n[bc]\nend_repeats = 0\n',
    }
    for name, text in files.items():
        (root / name).write_text(text)
    return {"root": root, "tiny": tiny, "out": out, "before": (out / CHECKPOINT).read_bytes()}


def _args(run, *parts):
    return [str(p).format(**{k: v for k, v in run.items() if isinstance(v, Path)}) for p in parts]


BAD_INPUT = {  # case: (argv, what the one line must say)
    "a run already there": (("train", "--config", "{tiny}", "--out", "{out}"), "already holds a run"),
    "another seed on resume": (("train", "--out", "{out}", "--resume", "--seed", "9"), "keeps its seed"),
    "nothing to resume": (("train", "--out", "{root}/empty", "--resume"), "nothing to resume"),
    "empty config": (("train", "--config", "{root}/empty.toml", "--out", "{root}/x"), "is empty"),
    "unknown key": (
        ("train", "--config", "{root}/unknown.toml", "--out", "{root}/x"),
        "unknown key 'batch_sise'",
    ),
    "gamma out of range": (
        ("train", "--config", "{root}/gamma.toml", "--out", "{root}/x"),
        "gamma must be >= 0 and < 1",
    ),
    "wrong type": (
        ("train", "--config", "{root}/type.toml", "--out", "{root}/x"),
        "batch_size must be an integer",
    ),
    "not TOML": (("train", "--config", "{root}/broken.toml", "--out", "{root}/x"), "TOML"),
    "inverted scale range": (("train", "--config", "{root}/inverted.toml", "--out", "{root}/x"), "inverted"),
    "sub-config bound": (
        ("train", "--config", "{root}/repeats.toml", "--out", "{root}/x"),
        "bc.end_repeats must be >= 1",
    ),
    "unknown algo": (("train", "--algo", "ppo", "--out", "{root}/x"), "algo must be one of"),
    "unknown preset": (("train", "--config", "fastest", "--out", "{root}/x"), "neither a preset"),
    "seed overflow": (("train", "--seed", "99999999999999999999", "--out", "{root}/x"), "seed from 0 to"),
    "negative steps": (("train", "--max-steps", "-1", "--out", "{root}/x"), "from 0 to"),
    "NaN minutes": (("train", "--max-minutes", "nan", "--out", "{root}/x"), "finite"),
    "main negative minutes": (("main", "--minutes", "-1", "--out", "{root}/x"), ">= 0"),
    "main NaN minutes": (("main", "--minutes", "nan", "--out", "{root}/x"), "finite"),
    "sweep NaN cpus": (("sweep", "--seeds", "0", "--cpus-per-trial", "nan", "--out", "{root}/x"), "finite"),
    "sweep seed overflow": (("sweep", "--seeds", "0-99999999999", "--out", "{root}/x"), "2**32 - 1"),
    "evaluate bad scale": (("evaluate", "{out}", "--scale", "7"), "scale"),
    "evaluate bad selector": (("evaluate", "{out}", "--selector", "zigzag"), "selector"),
    "evaluate missing run": (("evaluate", "{root}/missing"), "no run directory"),
    "evaluate truncated": (("evaluate", "{root}/corrupt"), "not a readable checkpoint"),
    "resume truncated": (("train", "--out", "{root}/corrupt", "--resume"), "not a readable checkpoint"),
    "evaluate junk": (("evaluate", "{root}/junk.pt"), "checkpoint"),
}


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_exits_2_with_one_line_and_keeps_the_saved_run(saved_run, case, capsys):
    argv, message = BAD_INPUT[case]
    capsys.readouterr()
    assert cli.main(_args(saved_run, *argv)) == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err
    assert message in err
    assert (saved_run["out"] / CHECKPOINT).read_bytes() == saved_run["before"]
    assert not (saved_run["root"] / "x").exists()


def test_budget_in_minutes_is_a_total(tiny, tmp_path):
    out = tmp_path / "run"
    state = Trainer(load_config(tiny), out).run(max_minutes=1e-9, progress=False)
    assert state.stop_reason.startswith("max_minutes")
    resumed = Trainer.resume(out)
    assert resumed.run(max_minutes=1e-9, progress=False).env_steps == state.env_steps  # no new budget


def test_the_minutes_budget_counts_pretraining(tmp_path, capsys):
    config = smoke_toml(tmp_path)
    config.write_text(config.read_text().replace("updates = 40", "updates = 100000"))  # minutes of cloning
    out = tmp_path / "run"
    start = time.perf_counter()
    assert train_cli(["--config", config, "--out", out, "--max-minutes", 0.005]) == 0  # 0.3 s
    assert time.perf_counter() - start < 20
    loop = load_checkpoint(out / CHECKPOINT)["loop"]
    assert loop["stop_reason"] == "max_minutes during pretraining" and 0.3 <= loop["elapsed_s"] < 10
    assert "max_minutes during pretraining" in capsys.readouterr().out
    start = time.perf_counter()  # the budget is used up: a resume under it stops at once
    assert train_cli(["--out", out, "--resume", "--max-minutes", 0.005]) == 0
    assert time.perf_counter() - start < 5


@pytest.mark.parametrize("edit", ["edited", "broken", "deleted"])
def test_resume_refuses_an_edited_config_toml(rl_only, tmp_path, edit, capsys):
    out = tmp_path / "run"
    assert train_cli(["--config", rl_only, "--out", out, "--max-steps", 20]) == 0
    path = out / "config.toml"
    text = path.read_text()
    if edit == "deleted":
        path.unlink()
        assert train_cli(["--out", out, "--resume", "--max-steps", 25]) == 0
        assert path.read_text() == text and "was missing" in capsys.readouterr().err
        return
    path.write_text(text.replace("tau = 0.005", "tau = 0.5") if edit == "edited" else "not = = toml")
    capsys.readouterr()
    assert train_cli(["--out", out, "--resume", "--max-steps", 25]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and (
        "tau: 0.005 -> 0.5" in err if edit == "edited" else "no longer reads as a config" in err
    )
    assert load_checkpoint(out / CHECKPOINT)["loop"]["env_steps"] == 20


def test_end_repeats_weigh_the_last_100_steps_of_each_demonstration(tiny, tmp_path):
    """bc.end_repeats puts each demonstration state of the last 100 steps into the clone's data
    that many times; the rest of the data is unchanged, and 0 is refused."""
    base = load_config(tiny)
    demos = {}
    for repeats in (1, 3):
        trainer = Trainer(base.replace(bc_end_repeats=repeats), tmp_path / f"r{repeats}")
        trainer.run(max_steps=0, progress=False)
        demos[repeats] = trainer.demos[0]
    extra = len(base.selectors) * NOISE_FADE_STEPS * (3 - 1)  # one clean, complete demonstration per selector
    assert len(demos[3]) == len(demos[1]) + extra
    tail = demos[1][-NOISE_FADE_STEPS:]  # the last selector's last 100 states, each once ...
    assert np.array_equal(demos[3][-3 * NOISE_FADE_STEPS :: 3], tail)  # ... and three times
    with pytest.raises(ConfigError, match="bc.end_repeats"):
        base.replace(bc_end_repeats=0)


def test_batched_demonstrations_match_one_episode_after_another(tiny, tmp_path):
    """bc.batched_env records all demonstrations as the fingers of one vector env; one finger
    at a time gives the same (noise off, so the random draws cannot differ) to 1e-9."""
    base = load_config(tiny).replace(bc_episodes=2, bc_noise=0.0, bc_updates=1)
    demos = {}
    for batched in (False, True):
        trainer = Trainer(base.replace(bc_batched_env=batched), tmp_path / f"b{batched}")
        trainer.run(max_steps=0, progress=False)
        demos[batched] = trainer.demos
        assert trainer.state.demo_steps == 4 * 1000  # 2 selectors x 2 episodes, each complete
    assert demos[True][0].shape == demos[False][0].shape
    np.testing.assert_allclose(demos[True][0], demos[False][0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(demos[True][1], demos[False][1], rtol=0, atol=1e-9)
    # with scale_range each batched finger has its own drawn scale, which the 9th input carries
    trainer = Trainer(
        base.replace(bc_batched_env=True, scale_range=(0.9, 1.25), observe_scale=True), tmp_path / "obs"
    )
    trainer.run(max_steps=0, progress=False)
    seen = np.unique(trainer.demos[0][:, 8])
    assert len(seen) == 4 and np.all((seen >= 0.9) & (seen <= 1.25))


def test_evaluation_at_several_scales_ranks_by_the_worst(tmp_path):
    path = smoke_toml(
        tmp_path, "scale_range = [0.9, 1.25]\nobserve_scale = true\neval_scales = [0.9, 1.25]\n"
    )
    trainer = Trainer(load_config(path), tmp_path / "run")
    trainer.run(max_steps=0, progress=False)
    res = trainer.state.last_eval
    for scale in (0.9, 1.25):  # each row is that scale's own episode, the scale fed to the network
        alone = ev.noiseless_check(
            lambda obs, scale=scale: trainer.agent.act(trainer.network_input(obs, scale)), scale
        )
        for sel in ("sinusoidal", "linear"):
            row = res[sel]["by_scale"][f"{scale:g}"]
            assert row["steps"] == alone[sel]["steps"] and row["return"] == pytest.approx(
                alone[sel]["return"], rel=1e-6
            )
    for sel in ("sinusoidal", "linear"):
        rows = res[sel]["by_scale"]
        assert res[sel]["steps"] == min(r["steps"] for r in rows.values())
        assert res[sel]["return"] == min(r["return"] for r in rows.values())
    logged = list(csv.DictReader(open(tmp_path / "run" / "evaluations.csv")))
    assert len(logged) == 1 and int(logged[0]["sinusoidal_steps"]) == res["sinusoidal"]["steps"]
    assert load_safe(tmp_path / "run" / "best.pt")["evaluation"]["linear"]["by_scale"].keys() == {
        "0.9",
        "1.25",
    }


def test_evaluation_selectors_come_from_the_config(tmp_path):
    path = smoke_toml(tmp_path, 'eval_selectors = ["M5050", [0.3, 0.7]]\n')
    trainer = Trainer(load_config(path), tmp_path / "run")
    trainer.run(max_steps=0, progress=False)
    assert list(trainer.state.last_eval) == ["M5050", "w_s=0.3,w_l=0.7"]
    header = (tmp_path / "run" / "evaluations.csv").read_text().splitlines()[0]
    assert "M5050_return" in header and "w_s=0.3,w_l=0.7_waypoint_mm" in header and "sinusoidal" not in header


@pytest.mark.heavy(6)
@pytest.mark.parametrize("num_envs", [1, 3])
def test_scale_randomised_runs_resume_bit_identically_with_one_or_several_fingers(
    rl_only, tiny, tmp_path, num_envs
):
    """Each episode draws its own scale (within the range, logged); a run split mid-episode (one
    cloned finger, whose episodes last) or right after one finger's episode ended (several
    fingers, straight to RL) resumes exactly."""
    extra = f"scale_range = [0.9, 1.25]\nnum_envs = {num_envs}\n"
    base = (
        (rl_only if num_envs > 1 else tiny)
        .read_text()
        .replace("scale_range = []\n", "")
        .replace("num_envs = 1\n", "")
    )
    path = tmp_path / "scales.toml"
    path.write_text(extra + base)
    straight, split = tmp_path / "straight", tmp_path / "split"
    total = 200 if num_envs == 1 else 120
    assert train_cli(["--config", path, "--out", straight, "--max-steps", total]) == 0
    rows = list(csv.DictReader(open(straight / "episodes.csv")))
    ends = [int(r["env_steps"]) for r in rows]
    cut = ends[1] if num_envs > 1 else ends[1] + 7  # mid-episode for one finger
    assert train_cli(["--config", path, "--out", split, "--max-steps", cut]) == 0
    mid = load_checkpoint(split / CHECKPOINT)["loop"]
    assert mid["env_steps"] == cut
    assert (
        (not all(mid["fingers"]["in_episode"])) if num_envs > 1 else (mid["fingers"]["in_episode"] == [True])
    )
    assert train_cli(["--out", split, "--resume", "--max-steps", total]) == 0
    a, b = load_checkpoint(straight / CHECKPOINT), load_checkpoint(split / CHECKPOINT)
    assert a["loop"]["env_steps"] == b["loop"]["env_steps"] == total
    same_nets(a, b)
    assert a["loop"]["fingers"] == b["loop"]["fingers"]
    np.testing.assert_array_equal(a["env"]["q"], b["env"]["q"])
    assert _rows(straight / "episodes.csv") == _rows(split / "episodes.csv")
    assert len(rows) >= 3 and {r["selector"] for r in rows} == {"sinusoidal", "linear"}
    scales = [float(r["scale"]) for r in rows]
    # drawn afresh each episode
    assert all(0.9 <= x <= 1.25 for x in scales) and len(set(scales)) == len(scales)


def _as_v1(ckpt):
    """A checkpoint as finger_rl wrote it before the rebuild: flat config with its deviations
    table, the single env's state, the finger's loop fields at the top level, numpy arrays."""
    config = {
        k: v for k, v in ckpt["config"].items() if k not in ("td3", "sac", "ou", "bc", "eval_selectors")
    }
    for sub in ("td3", "sac", "ou", "bc"):
        config.update({f"{sub}_{k}": v for k, v in ckpt["config"][sub].items()})
    config["deviations"] = {"tau": "prose"}
    loop = {k: v for k, v in ckpt["loop"].items() if k != "fingers"}
    loop.update({k: v[0] for k, v in ckpt["loop"]["fingers"].items()}, fingers={})
    env = ckpt["env"]
    return {
        **ckpt,
        "format": "finger_rl/checkpoint-v1",
        "config": config,
        "loop": loop,
        "noise": ckpt["noise"][0],
        "env": {
            "q": env["q"][0],
            "v": env["v"][0],
            "obs": None if env["obs"] is None else env["obs"][0],
            "k": int(env["k"][0]),
            "selector": env["selector"][0],
        },
    }


def test_a_checkpoint_of_the_earlier_layout_resumes_and_converts(tiny, tmp_path):
    now, old, converted = tmp_path / "now", tmp_path / "old", tmp_path / "converted"
    assert train_cli(["--config", tiny, "--out", now, "--max-steps", 70]) == 0
    for d in (old, converted):
        d.mkdir()
        for name in ("config.toml", "episodes.csv", "evaluations.csv"):
            (d / name).write_bytes((now / name).read_bytes())
    torch.save(_as_v1(load_checkpoint(now / CHECKPOINT)), old / CHECKPOINT)  # numpy arrays pickled as numpy
    assert cli.main(["convert", str(old / CHECKPOINT), "--out", str(converted / CHECKPOINT)]) == 0
    torch.load(converted / CHECKPOINT, weights_only=True)  # plain safe torch.load reads the converted file
    for d in (now, old, converted):
        assert train_cli(["--out", d, "--resume", "--max-steps", 100]) == 0
    ref = load_checkpoint(now / CHECKPOINT)
    for d in (old, converted):
        same_nets(ref, load_checkpoint(d / CHECKPOINT))


def test_clone_selection_keeps_the_best_checked_clone_without_changing_the_updates(tiny, tmp_path):
    base = load_config(tiny)
    plain = Trainer(base, tmp_path / "plain")
    plain.run(max_steps=0, progress=False)
    chosen = Trainer(base.replace(bc_select_every=10), tmp_path / "chosen")
    chosen.run(max_steps=0, progress=False)
    assert (
        chosen.rng.bit_generator.state == plain.rng.bit_generator.state
    )  # the checks draw no random numbers
    assert chosen.state.bc_selected_update in (10, 20, 30, 40) and plain.state.bc_selected_update is None
    assert ev.rank_key(chosen.evaluator.check(chosen.agent)) >= ev.rank_key(
        plain.evaluator.check(plain.agent)
    )
    same = all(
        torch.equal(a, b)
        for a, b in zip(
            chosen.agent.actor.state_dict().values(), plain.agent.actor.state_dict().values(), strict=True
        )
    )
    assert same == (chosen.state.bc_selected_update == 40)  # the last clone is kept only when it ranked best


def test_clone_selection_spans_the_dagger_rounds(tiny, tmp_path):
    """With DAgger the kept clone is the best of every check of every round, and the update
    count runs on over the rounds (40 cloning updates, then 20)."""
    trainer = Trainer(load_config(tiny).replace(bc_dagger_rounds=1, bc_select_every=10), tmp_path / "run")
    check, keys = trainer.evaluator.check, []
    trainer.evaluator.check = lambda agent: keys.append(ev.rank_key(check(agent))) or check(agent)
    trainer.run(max_steps=0, progress=False)
    keys = keys[:6]  # the checks of the clone; the 7th is the evaluation after pretraining
    assert trainer.state.bc_selected_update == [10, 20, 30, 40, 50, 60][keys.index(max(keys))]
    assert "of 60 cloning updates (the first 40 before DAgger)" in trainer.summary()
    rows = list(csv.DictReader(open(tmp_path / "run" / "clone_checks.csv")))
    assert [(int(r["round"]), int(r["updates"])) for r in rows] == [
        (0, 10),
        (0, 20),
        (0, 30),
        (0, 40),
        (1, 50),
        (1, 60),
    ]
    assert [[int(r["completed"]), int(r["steps"]), -float(r["worst_waypoint_mm"])] for r in rows] == [
        [k[0], k[1], pytest.approx(k[2], abs=1e-6)] for k in keys
    ]
    kept = [int(r["updates"]) for r in rows if r["best_so_far"] == "True"]
    assert kept[0] == 10 and kept[-1] == trainer.state.bc_selected_update


@pytest.mark.heavy(27)
def test_train_seed_1_meets_the_specialists_goal(tmp_path):
    """`finger-rl train --seed 1` (fast) passes at its first evaluation, after pretraining: its
    best.pt completes both paper paths at scale 1 above the -650 threshold, far inside the
    paper's 3.2-4.0 mm. Its weights are not compared with the shipped file's: torch's kernels
    differ between CPU kinds, so a retrain is bit-identical only on one machine (the same-seed
    tests above) and the shipped file is checked by what it does (tests/learn/test_policy.py)."""
    out = tmp_path / "run"
    assert train_cli(["--seed", 1, "--out", out, "--max-steps", 0]) == 0
    ours = load_policy(out / "best.pt")
    for selector in ("sinusoidal", "linear"):
        m = ev.metrics(ev.rollout(ours, selector, 1.0))
        assert m["steps"] == 1000 and m["return"] >= -650, (selector, m["return"])
        assert m["waypoint_error_mm"]["mean"] < 1.0, (selector, m["waypoint_error_mm"])
