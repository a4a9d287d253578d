"""`finger-rl sweep` on a local Ray instance: a tiny sweep completes; killed mid-way and re-run,
it finishes without touching the trials that had finished; summary.md's means are those of
the trial directories; a failing trial is reported while the others complete.

The sweep runs as the real CLI in a subprocess (Ray starts and stops with it). One sweep is
shared by the module's tests, since starting Ray costs several seconds; the failing trial runs
through sweep.run_trial and sweep_report.aggregate directly (no Ray)."""

import csv
import hashlib
import importlib.util
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from conftest import run_cli

from finger_rl.cli import app as cli
from finger_rl.errors import ConfigError
from finger_rl.learn import arg_types as cli_args
from finger_rl.learn import sweep, sweep_report
from finger_rl.learn.config import load_config
from finger_rl.learn.rundir import EVAL_LOG
from finger_rl.learn.state import CHECKPOINT, finished, load_checkpoint
from finger_rl.learn.sweep_spec import SweepError, SweepSpec, save_or_check_spec

TINY = (Path(__file__).resolve().parents[2] / "configs" / "smoke.toml").read_text()  # the smoke-test config
STEPS = 60
# 3 trials of about 1 s, one at a time on a Ray instance of 1 CPU (the sweep takes one core, not
# the other test worker's too): when the first is reported, the second runs and the third waits
SEEDS, SCALES = tuple(range(3)), (1.1,)
ALL_SEEDS = f"0-{len(SEEDS) - 1}"  # SEEDS as the CLI takes them
NUM_CPUS = 1
NAMES = [f"ddpg-scale{s:g}-s{seed}" for s in SCALES for seed in SEEDS]

# CI installs the sweep extra (make test), so there a missing Ray fails instead of skipping.
# Looked up, not imported: a worker that collects this file but runs none of it never loads Ray.
if importlib.util.find_spec("ray") is None and not os.environ.get("CI"):
    pytest.skip("Ray is not installed (pip install '.[sweep]')", allow_module_level=True)


def _env():
    env = dict(os.environ)
    env.pop("PYTHONWARNINGS", None)
    env.pop("RAY_ADDRESS", None)
    return env


def _argv(config, out, seeds=ALL_SEEDS, scales="1.1", steps=STEPS):
    return [
        sys.executable,
        "-m",
        "finger_rl.cli.app",
        "sweep",
        "--config",
        str(config),
        "--seeds",
        seeds,
        "--scales",
        scales,
        "--max-steps",
        str(steps),
        "--num-cpus",
        str(NUM_CPUS),
        "--out",
        str(out),
    ]


def _digest(path):
    return path.stat().st_mtime_ns, hashlib.sha256(path.read_bytes()).hexdigest()


def _loop(trial_dir):
    path = trial_dir / CHECKPOINT
    return load_checkpoint(path)["loop"] if path.is_file() else None


def _alive(process):
    try:
        return process.is_running() and process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _group_gone(pgid, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.2)
    return False


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """Start the 3-trial sweep, SIGTERM it once a trial has finished, then re-run it to the end."""
    root = tmp_path_factory.mktemp("sweep")
    config = root / "tiny.toml"
    config.write_text(TINY)
    out = root / "sw"
    argv = _argv(config, out)

    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env(), start_new_session=True
    )
    lines = queue.Queue()

    def read():
        for line in proc.stdout:
            lines.put(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    first, deadline = [], time.monotonic() + 240
    try:
        while time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                assert proc.poll() is None, "the sweep ended before any trial finished:\n" + "".join(first)
                continue
            first.append(line)
            if re.search(r"\] \S+ finished", line):
                break
        else:
            pytest.fail("no trial finished in time:\n" + "".join(first))
        ray_procs = []  # raylet, gcs_server, workers: (process, name) while they run
        for child in psutil.Process(proc.pid).children(recursive=True):
            try:
                ray_procs.append((child, child.name()))
            except psutil.NoSuchProcess:
                pass
        t_signal = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        first_rc = proc.wait(timeout=120)
        stop_s = time.monotonic() - t_signal
    finally:
        if proc.poll() is None:
            proc.kill()
        gone = _group_gone(proc.pid)
        if not gone:  # never leave Ray processes of ours behind, whatever failed
            os.killpg(proc.pid, signal.SIGKILL)
    survivors = [f"{p.pid} {name}" for p, name in ray_procs if _alive(p)]
    reader.join(timeout=10)  # the output ends with the process group
    while not lines.empty():
        first.append(lines.get())

    loops = {n: _loop(out / "trials" / n) for n in NAMES}
    finished = [n for n, lp in loops.items() if lp is not None and lp["env_steps"] >= STEPS]
    snapshot = {n: _digest(out / "trials" / n / CHECKPOINT) for n in finished}
    rerun = subprocess.run(argv, capture_output=True, text=True, env=_env(), timeout=400)
    return {
        "out": out,
        "config": config,
        "first": "".join(first),
        "first_rc": first_rc,
        "group_gone": gone,
        "ray_procs": ray_procs,
        "survivors": survivors,
        "stop_s": stop_s,
        "loops": loops,
        "finished": finished,
        "snapshot": snapshot,
        "rerun": rerun,
    }


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.heavy(28)
def test_a_tiny_sweep_on_local_ray_completes(swept):
    rerun, out = swept["rerun"], swept["out"]
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    rows = {r["trial"]: r for r in _csv(out / "sweep.csv")}
    assert sorted(rows) == sorted(NAMES)
    for name, r in rows.items():
        assert (
            r["status"] == "finished" and int(r["env_steps"]) == STEPS and r["stop_reason"] == "max_steps"
        ), r
        loop = _loop(out / "trials" / name)
        assert loop["env_steps"] == STEPS
        config = (out / "trials" / name / "config.toml").read_text()  # an ordinary train run directory
        assert f"seed = {r['seed']}\n" in config and f"scale = {float(r['scale'])!r}\n" in config
    for png in ("learning_curves.png", "error_vs_scale.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"{len(NAMES)} finished" in (out / "summary.md").read_text()


def test_a_killed_sweep_resumes_without_redoing_finished_trials(swept):
    first, out = swept["first"], swept["out"]
    assert swept["first_rc"] == 130, first  # SIGTERM: trials asked to checkpoint, then the sweep stops
    assert swept["group_gone"], "the interrupted sweep left processes behind"
    names = {name for _, name in swept["ray_procs"]}  # Ray was really running under the sweep...
    assert {"raylet", "gcs_server"} <= names, names
    assert swept["survivors"] == []  # ...and none of its processes outlived the signal
    assert swept["stop_s"] < sweep.GRACE_S + 20, swept["stop_s"]  # within seconds, not trial by trial
    assert "asking" in first and "re-run the same command to resume" in first
    assert f"on local Ray: {NUM_CPUS} CPUs" in first  # --num-cpus sized the instance
    finished = swept["finished"]
    assert 1 <= len(finished) < len(NAMES), swept["loops"]
    text = swept["rerun"].stdout
    assert f"{len(finished)} finished already (skipped), {len(NAMES) - len(finished)} to run" in text
    for name in finished:  # not run again, not even opened for writing
        assert _digest(out / "trials" / name / CHECKPOINT) == swept["snapshot"][name]
        assert f"] {name} " not in text
    for name, loop in swept["loops"].items():
        if name not in finished:
            assert f"] {name} finished" in text
            if loop is not None:  # interrupted with a checkpoint: resumed from it, not started afresh
                assert f"{name}: resumes from its checkpoint at {loop['env_steps']} env steps" in text
                assert f"] {name} finished (resumed)" in text


def _cells(summary, heading):
    """{(algo, scale): [cells]} of the table under `heading` in summary.md."""
    part = summary.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = [line for line in part.splitlines() if line.startswith("| ") and not line.startswith("| algo")]
    return {(c[0], float(c[1])): c[2:] for c in ([x.strip() for x in r.strip("|").split("|")] for r in rows)}


def _check_cell(cell, values, digits):
    v = np.array([x for x in values if math.isfinite(x)])
    if v.size == 0:
        assert cell == "—"
    elif v.size == 1:
        assert cell == f"{v[0]:.{digits}f} (1 seed)"
    else:
        mean, std = (float(x) for x in cell.split(" ± "))
        assert mean == pytest.approx(v.mean(), abs=0.6 * 10**-digits)
        assert std == pytest.approx(v.std(ddof=1), abs=0.6 * 10**-digits)


def test_the_summary_means_are_those_of_the_trial_directories(swept):
    out = swept["out"]
    summary = (out / "summary.md").read_text()
    errors = _cells(summary, "## Waypoint error")
    learning = _cells(summary, "## Learning")
    assert sorted(errors) == sorted(learning) == sorted(("ddpg", s) for s in SCALES)
    csv_rows = {r["trial"]: r for r in _csv(out / "sweep.csv")}
    for scale in SCALES:
        last = []  # recomputed from each seed's evaluations.csv, the rows its checkpoint knows
        for seed in SEEDS:
            trial = out / "trials" / f"ddpg-scale{scale:g}-s{seed}"
            rows = _csv(trial / EVAL_LOG)[: _loop(trial)["log_rows"][EVAL_LOG]]
            last.append({k: float(v) for k, v in rows[-1].items() if k != "passed"})
            r = csv_rows[trial.name]
            for k in ("sinusoidal_waypoint_mm", "linear_waypoint_mm", "sinusoidal_return", "linear_return"):
                assert float(r[k]) == pytest.approx(last[-1][k], nan_ok=True)
        finished, complete, sin_mm, paper_sin, lin_mm, paper_lin = errors[("ddpg", scale)]
        assert finished == f"{len(SEEDS)}/{len(SEEDS)}"
        _check_cell(sin_mm, [e["sinusoidal_waypoint_mm"] for e in last], 3)
        _check_cell(lin_mm, [e["linear_waypoint_mm"] for e in last], 3)
        # SPEC §8
        paper = {1.0: ("3.984 ± 2.899", "3.220 ± 1.419"), 1.1: ("4.069 ± 2.963", "3.417 ± 1.752")}[scale]
        assert (paper_sin, paper_lin) == paper
        sin_ret, lin_ret = learning[("ddpg", scale)][:2]
        _check_cell(sin_ret, [e["sinusoidal_return"] for e in last], 1)
        _check_cell(lin_ret, [e["linear_return"] for e in last], 1)
    rows, _ = sweep_report.aggregate(out)  # the same numbers again, from the pure function (no Ray)
    assert {r["trial"]: r["status"] for r in rows} == {n: "finished" for n in NAMES}


def test_a_different_spec_in_the_same_folder_is_refused(swept):
    out = swept["out"]
    before = (out / "sweep.json").read_text()
    # in-process: refused before Ray starts
    res = run_cli(*_argv(swept["config"], out, seeds=f"0-{len(SEEDS)}")[3:])
    assert res.returncode == 2
    assert (
        res.stderr.count("\n") == 1
        and "holds a different sweep" in res.stderr
        and f"seeds {list(SEEDS)} here" in res.stderr
    )
    assert (out / "sweep.json").read_text() == before


def test_a_failing_trial_is_reported_while_the_others_complete(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "sw"
    # straight to RL: no demonstrations to record
    rl_only = load_config(config).replace(bc_episodes=0, bc_updates=0)
    spec = SweepSpec.build(rl_only, [0], [1.0, 1.1], None, 5, None)
    save_or_check_spec(spec, out)
    good, broken = spec.trials(out)
    Path(broken.dir).mkdir(parents=True)
    # a damaged checkpoint: resuming it raises
    (Path(broken.dir) / CHECKPOINT).write_bytes(b"not a checkpoint")
    results = [sweep.run_trial(t) for t in (good, broken)]
    assert results[0]["status"] == "finished" and results[1]["status"] == "failed"
    assert re.search(r"CheckpointError: .*not a readable checkpoint", results[1]["error"]), results[1]
    assert "Traceback" in (Path(broken.dir) / "error.txt").read_text()
    rows, _ = sweep_report.aggregate(out)
    rows = {r["trial"]: r for r in _csv(out / "sweep.csv")}
    assert (
        rows["ddpg-scale1.1-s0"]["status"] == "failed"
        and "CheckpointError" in rows["ddpg-scale1.1-s0"]["error"]
    )
    assert rows["ddpg-scale1-s0"]["status"] == "finished" and int(rows["ddpg-scale1-s0"]["env_steps"]) == 5
    assert "## Failed trials" in (out / "summary.md").read_text()


def test_without_ray_the_command_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    out = tmp_path / "sw"
    assert cli.main(["sweep", "--seeds", "0-1", "--max-steps", "10", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install '.[sweep]'" in err
    assert not out.exists()


def test_spec_parsing_and_the_finished_rule():
    import argparse

    assert cli_args.seeds("0-4") == [0, 1, 2, 3, 4]
    assert cli_args.seeds("0-2,7") == [0, 1, 2, 7]
    assert cli_args.scales("0.9,1.0,1.1,1.25") == [0.9, 1.0, 1.1, 1.25]
    for bad in ("3-1", "a", "0,0", "-1", "99999999999"):
        with pytest.raises(argparse.ArgumentTypeError):
            cli_args.seeds(bad)
    with pytest.raises(argparse.ArgumentTypeError):
        cli_args.scales("1.0,3.0")  # outside the accepted finger scales
    with pytest.raises(ConfigError):
        SweepSpec.build("fast", [0], algos=["nope"])  # every trial's config is validated up front
    several = load_config("fast").replace(eval_scales=(0.9, 1.25))
    with pytest.raises(
        SweepError, match="eval_scales"
    ):  # its trials would not be evaluated at their own scale
        SweepSpec.build(several, [0], scales=[0.9, 1.0])
    assert SweepSpec.build(several, [0, 1]).scales == [1.0]
    assert finished({"done": True, "env_steps": 5}, 100, None)  # the threshold stopped it
    assert finished({"env_steps": 100}, 100, None)
    assert not finished({"env_steps": 99, "stop_reason": "signal SIGINT"}, 100, None)
    assert finished({"elapsed_s": 120.0}, None, 2.0) and not finished({"elapsed_s": 119.0}, None, 2.0)
    assert not finished({"env_steps": 10**9}, None, None)  # no budget: only the threshold ends a trial


def test_the_report_follows_the_evaluation_selectors_of_the_config(tmp_path):
    """A sweep whose config evaluates other trajectories gets their columns; nothing needs to
    have run (every trial is pending)."""
    config = load_config("fast").replace(eval_selectors=("M5050", (0.3, 0.7), "linear"))
    spec = SweepSpec.build(config, [0, 1])
    out = tmp_path / "sw"
    save_or_check_spec(spec, out)
    rows, paths = sweep_report.aggregate(out)
    assert [r["status"] for r in rows] == ["pending", "pending"]
    header = next(csv.reader(open(out / "sweep.csv")))
    assert {"M5050_waypoint_mm", "w_s=0.3,w_l=0.7_return", "linear_steps"} <= set(
        header
    ) and "sinusoidal_return" not in header
    summary = (out / "summary.md").read_text()
    assert (
        "| M5050 | paper M5050 | w_s=0.3,w_l=0.7 | paper w_s=0.3,w_l=0.7 | linear | paper linear |" in summary
    )
    assert all(p.exists() for p in paths)
