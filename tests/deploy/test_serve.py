"""`finger-rl serve`: the UDP selector (formats, validation, counts) and the 1 kHz loop run for
a few seconds as the CLI, with a sender on a real socket feeding good and bad datagrams, then
going silent (safe hold); the CSV, the exit codes on --seconds and SIGINT, and the replay.

libemg itself does not install here (it pins numpy<2.0 and pulls pygame, opencv, librosa...),
so the sender writes its datagrams as OnlineEMGRegressor.write_output does (libemg 2.0.3:
f"{str(predictions)} {str(time_stamp)}\\n"), through selector_link.libemg_message, checked
against that f-string below."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from finger_rl.deploy import cbuild, servelog
from finger_rl.deploy import selector_link as sl
from finger_rl.sim import native_step

REQUIRED = (
    "t",
    "w_s",
    "w_l",
    "tau1",
    "tau2",
    "tau3",
    "theta1",
    "theta2",
    "theta3",
    "tip_x",
    "tip_y",
    "target_x",
    "target_y",
    "mode",
)
LOWER, UPPER = np.array([math.pi / 2, 0, 0]), np.array([math.pi, math.pi / 2, math.pi / 2])


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(*args, tmp_path):
    cache = tmp_path.parent / "cpolicy-cache"  # the C policy is built afresh, into a folder of the session's
    _with_the_native_step(cache)
    env = dict(os.environ, FINGER_RL_CACHE=str(cache))
    env.pop("PYTHONWARNINGS", None)
    return subprocess.Popen(
        [sys.executable, "-m", "finger_rl.cli.app", "serve", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _with_the_native_step(cache):
    """The C++ control step (finger_rl.sim.native_step) is cached in the same folder as the C
    policies: link in the one this process loaded, so that the command does not compile it
    again (about 15 s of compiler) just because its cache is new."""
    built = native_step.build(quiet=True)
    if built is not None and not (cache / built.name).exists():
        cache.mkdir(parents=True, exist_ok=True)
        (cache / built.name).symlink_to(built)


def wait_serving(proc):
    line = proc.stdout.readline()
    assert line.startswith("serving"), line + proc.stderr.read()


def read_csv(path):
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return reader.fieldnames, list(reader)


# -- the datagrams ------------------------------------------------------------------------------
def test_libemg_message_is_write_outputs_format():
    stamp = 1765790000.25
    predictions = np.array([0.3, 0.7])
    assert sl.libemg_message(predictions, stamp) == bytes(f"{str(predictions)} {str(stamp)}\n", "utf-8")
    assert sl.parse(sl.libemg_message(predictions, stamp)) == ((0.3, 0.7), stamp)


@pytest.mark.parametrize(
    "data, reason",
    [
        (b"\xff\xfe\x00", "malformed"),
        (b"hello", "malformed"),
        (b"[0.3 x] 1.0", "malformed"),
        (b"", "malformed"),
        (b"nan,0.5", "non_finite"),
        (b"[inf 0.5] 1.0", "non_finite"),
        (b"[0.5 0.5] nan", "non_finite"),
        (b"0.2,0.3,0.5", "wrong_count"),
        (b"[0.2 0.3 0.5] 1.0", "wrong_count"),
        (b"[0.5] 1.0", "wrong_count"),
        (b"0.9,0.9", "outside_simplex"),
        (b"-0.5,1.5", "outside_simplex"),
        (b"[1.2 -0.2] 1.0", "outside_simplex"),
    ],
)
def test_bad_datagrams_name_their_reason(data, reason):
    with pytest.raises(sl.BadDatagram) as info:
        sl.parse(data)
    assert info.value.reason == reason


def test_good_datagrams_land_on_the_simplex():
    assert sl.parse(b"0.25,0.75") == ((0.25, 0.75), None)
    ws, wl = sl.parse(b"[0.301 0.7] 5.0")[0]  # a regressor's outputs are only nearly on the simplex
    assert abs(ws + wl - 1) < 1e-12 and abs(ws - 0.301 / 1.001) < 1e-12
    assert sl.parse(b" 1 , 0 \n")[0] == (1.0, 0.0)


def test_receiver_counts_and_keeps_the_last_good():
    port = free_port()
    rx = sl.SelectorReceiver(port, max_age_s=0.1)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            now = time.time()
            for data in (
                sl.libemg_message([0.2, 0.8], now),
                b"garbage",
                sl.libemg_message([0.6, 0.4], now - 5.0),
                sl.libemg_message([0.4, 0.6], now + 0.001),
                sl.libemg_message([0.9, 0.1], now),
                b"nan,1",
            ):
                tx.sendto(data, ("127.0.0.1", port))
            time.sleep(0.05)
        weights, arrival_ns = rx.poll()
        assert weights == (0.4, 0.6)  # the 0.9 one is time-stamped before the 0.4 one: stale
        assert (
            rx.counts["good"] == 2
            and rx.counts["stale"] == 2
            and rx.counts["malformed"] == 1
            and rx.counts["non_finite"] == 1
        )
        assert abs(arrival_ns / 1e9 - time.time()) < 1.0
        assert rx.poll() is None
    finally:
        rx.close()


def _receive_all(rx, datagrams):
    """Send the datagrams to rx's port from another socket, wait for them to arrive, poll once."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for data in datagrams:
            tx.sendto(data, ("127.0.0.1", rx.sock.getsockname()[1]))
    time.sleep(0.05)
    return rx.poll()


def test_a_stamp_in_the_future_is_bad_and_locks_nothing_out():
    rx = sl.SelectorReceiver(free_port(), max_age_s=0.1)
    try:
        ahead = sl.libemg_message([0.6, 0.4], time.time() + 10 * sl.FUTURE_TOLERANCE_S)
        got = _receive_all(rx, [b"[0.5 0.5] 1e300\n", ahead, sl.libemg_message([0.2, 0.8])])
        assert got is not None and got[0] == (0.2, 0.8)  # the real datagram after them is used
        assert rx.counts["future"] == 2 and rx.counts["stale"] == 0 and rx.counts["good"] == 1
        assert rx.last_stamp < time.time()
        got = _receive_all(rx, [sl.libemg_message([0.7, 0.3])])  # and so is every later one
        assert got[0] == (0.7, 0.3) and rx.counts["good"] == 2 and rx.bad == 2
    finally:
        rx.close()


def test_a_datagram_longer_than_the_limit_is_bad_not_cut():
    rx = sl.SelectorReceiver(free_port())
    try:
        assert _receive_all(rx, [b"1,0" + b" " * 3000 + b",5"]) is None  # cut at 2048 bytes: (1, 0)
        assert rx.counts["truncated"] == 1 and rx.counts["good"] == 0
        longest = b"0.25,0.75".ljust(sl.MAX_DATAGRAM)
        assert _receive_all(rx, [longest])[0] == (0.25, 0.75)
        assert rx.counts["good"] == 1 and rx.bad == 1
    finally:
        rx.close()


def test_a_poll_reads_a_bounded_number_of_datagrams_and_keeps_the_newest():
    k = sl.MAX_PER_POLL
    rx = sl.SelectorReceiver(free_port())
    try:
        sent = [f"{i / 100:.2f},{1 - i / 100:.2f}".encode() for i in range(2 * k + 3)]
        assert _receive_all(rx, sent)[0] == pytest.approx((0.01 * (k - 1), 1 - 0.01 * (k - 1)))
        assert rx.counts["good"] == k and rx.flow["superseded"] == k - 1 and rx.flow["capped_polls"] == 1
        assert rx.poll()[0] == pytest.approx((0.01 * (2 * k - 1), 1 - 0.01 * (2 * k - 1)))  # the rest waited
        assert rx.poll()[0] == pytest.approx((0.01 * (2 * k + 2), 1 - 0.01 * (2 * k + 2)))
        assert rx.poll() is None and rx.counts["good"] == 2 * k + 3 and rx.flow["capped_polls"] == 2
    finally:
        rx.close()


# -- the loop -----------------------------------------------------------------------------------
BAD = [b"\x00\xff garbage", b"nan,0.5", b"0.9,0.9", b"[0.2 0.3 0.5] 1.0", "STALE"]


def sender(port, stop_after_s, bad_every=5):
    """LibEMG datagrams at 50 Hz (w_s 0.3), one bad one of each kind in between, then silence."""
    sent = {"good": 0, "bad": 0}

    def run():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            t0, i = time.monotonic(), 0
            while time.monotonic() - t0 < stop_after_s:
                tx.sendto(sl.libemg_message(np.array([0.3, 0.7])), ("127.0.0.1", port))
                sent["good"] += 1
                if i % bad_every == 0 and sent["bad"] < len(BAD):
                    bad = BAD[sent["bad"]]
                    tx.sendto(
                        sl.libemg_message([0.5, 0.5], time.time() - 10.0) if bad == "STALE" else bad,
                        ("127.0.0.1", port),
                    )
                    sent["bad"] += 1
                i += 1
                time.sleep(0.02)

    thread = threading.Thread(target=run, daemon=True)
    return thread, sent


@pytest.mark.heavy(5)
@pytest.mark.skipif(
    cbuild.find_compiler() is None, reason="no C compiler for the C backend: set $CC or put `cc` on PATH"
)
def test_serve_pretrained_with_a_sender_bad_datagrams_and_a_dead_sender(tmp_path):
    port, log = free_port(), tmp_path / "serve.csv"
    proc = serve(
        "--pretrained",
        "--backend",
        "c",
        "--udp-port",
        port,
        "--seconds",
        2.5,
        "--log",
        log,
        "--timeout-ms",
        300,
        "--selector",
        "linear",
        tmp_path=tmp_path,
    )
    wait_serving(proc)
    time.sleep(0.5)  # some steps on --selector linear first
    thread, sent = sender(port, stop_after_s=1.0)
    thread.start()
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "[serve] t" in err  # the live status line
    columns, rows = read_csv(log)
    assert set(REQUIRED) <= set(columns)
    assert len(rows) == 2500  # one row per control step
    tau = np.array([[float(r[f"tau{i}"]) for i in (1, 2, 3)] for r in rows])
    assert np.all(np.isfinite(tau)) and np.abs(tau).max() <= 0.1 + 1e-12
    mode = np.array([r["mode"] for r in rows])
    ws = np.array([float(r["w_s"]) for r in rows])
    assert np.all(ws[:10] == 0.0)  # --selector linear until the first datagram
    assert np.any((ws == 0.3) & (mode == "policy"))  # the sender's selector took over
    assert mode[-1] == "hold"  # the sender died: safe hold, the last good selector still shown
    assert ws[-1] == 0.3
    summary = json.loads((tmp_path / "serve.summary.json").read_text())
    assert summary["bad_datagrams"] == sent["bad"] == len(BAD)
    for reason in ("malformed", "non_finite", "outside_simplex", "wrong_count", "stale"):
        assert summary["datagrams"][reason] == 1, reason
    assert (
        summary["datagrams"]["good"] >= sent["good"] - 2
    )  # all the good ones (the first may predate the loop)
    assert int(rows[-1]["bad_datagrams"]) == len(BAD)
    q = np.array([[float(r[f"theta{i}"]) for i in (1, 2, 3)] for r in rows])
    held = q[mode == "hold"]
    assert np.all(held >= LOWER - 0.01) and np.all(held <= UPPER + 0.01)  # the hold keeps the finger in range
    assert np.ptp(held[-100:], axis=0).max() < 1e-3  # and still
    assert summary["datagram_to_torque_us"]["max"] < 1e6
    latencies = [float(r["datagram_latency_us"]) for r in rows if r["datagram_latency_us"]]
    assert len(latencies) == summary["datagram_to_torque_us"]["n"] > 10
    ro = servelog.cycle_rollout(servelog.read_log(log))  # what the meshcat replay draws
    assert ro["steps"] >= 1 and ro["q"].shape == (ro["steps"], 3) and np.isfinite(ro["q"]).all()
    from finger_rl.eval import replay

    page = servelog.write_log_replay(log, tmp_path / "replay.html").read_text()  # the existing meshcat replay
    cell = replay.replay_metadata(page)["cells"][0]
    assert cell["steps"] == ro["steps"] and cell["weights"] == [float(w) for w in ro["selector"]]


@pytest.mark.heavy(2)
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_serve_ends_cleanly_on_a_signal(tmp_path, signum):
    port, log = free_port(), tmp_path / "ct.csv"
    proc = serve(
        "--controller", "computed-torque", "--udp-port", port, "--log", log, "--quiet", tmp_path=tmp_path
    )
    wait_serving(proc)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for _ in range(20):
            tx.sendto(b"0.5,0.5", ("127.0.0.1", port))
            time.sleep(0.02)
    time.sleep(0.3)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert f"({signum.name})" in out
    columns, rows = read_csv(log)
    assert set(REQUIRED) <= set(columns) and len(rows) > 300
    assert not (tmp_path / "ct.csv.partial").exists()
    assert any(r["w_s"] == "0.500000" for r in rows)
    assert all(math.isfinite(float(r["tau1"])) for r in rows)


def test_serve_bad_arguments_are_one_line(tmp_path, capsys):
    from finger_rl.cli.app import main

    assert (
        main(
            [
                "serve",
                "--pretrained",
                "--controller",
                "computed-torque",
                "--udp-port",
                "5",
                "--log",
                str(tmp_path / "x.csv"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "exactly one of" in err and len(err.strip().splitlines()) == 1
    assert main(["serve", "--pretrained", "--udp-port", "0", "--log", str(tmp_path / "x.csv")]) == 2
    assert "port" in capsys.readouterr().err


@pytest.mark.parametrize("seconds", ["1e12", "inf", "86400.5"])
def test_serve_seconds_beyond_a_day_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, seconds):
    from finger_rl.cli.app import main

    out = tmp_path / "out"
    argv = [
        "serve",
        "--controller",
        "computed-torque",
        "--udp-port",
        str(free_port()),
        "--log",
        str(out / "x.csv"),
    ]
    assert main(argv + ["--seconds", seconds]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seconds" in err[0] and "86400" in err[0] and "Traceback" not in err[0]
    assert not out.exists() or not any(out.iterdir())  # no log, no *.partial


def test_serve_loop_that_cannot_start_leaves_no_partial_log(tmp_path, capsys, monkeypatch):
    from finger_rl.cli.app import main
    from finger_rl.deploy import serve as sv

    def refuse(*args, **kwargs):
        raise MemoryError("no memory for the step timings")

    monkeypatch.setattr(sv, "ServeLoop", refuse)
    log = tmp_path / "x.csv"
    with pytest.raises(MemoryError):
        main(
            [
                "serve",
                "--controller",
                "computed-torque",
                "--udp-port",
                str(free_port()),
                "--log",
                str(log),
                "--seconds",
                "1",
            ]
        )
    assert list(tmp_path.iterdir()) == []


def test_serve_loop_preallocates_a_bounded_number_of_steps():
    from finger_rl.deploy import serve as sv
    from finger_rl.deploy.torque_sources import ReferenceControl

    rx = sl.SelectorReceiver(free_port())
    try:
        loop = sv.ServeLoop(ReferenceControl((1.0, 0.0), 1.0), rx, None, sv.ServeOptions(sv.MAX_SECONDS))
        assert loop.periods_ns.size == sv.PREALLOC_STEPS and loop.total == 86_400_000
        short = sv.ServeLoop(ReferenceControl((1.0, 0.0), 1.0), rx, None, sv.ServeOptions(2.0))
        assert short.periods_ns.size == 2001
    finally:
        rx.close()


def test_an_untimed_serve_loop_stops_at_max_seconds(monkeypatch):
    """Without --seconds the loop ends at MAX_SECONDS (here patched to 30 ms), so memory is bounded."""
    from finger_rl.deploy import serve as sv
    from finger_rl.deploy.torque_sources import ReferenceControl

    class Rows(list):
        write = list.append

    monkeypatch.setattr(sv, "MAX_SECONDS", 0.03)
    rx, rows = sl.SelectorReceiver(free_port()), Rows()
    try:
        opts = sv.ServeOptions(None, status=False)
        summary = sv.ServeLoop(ReferenceControl((1.0, 0.0), 1.0), rx, rows, opts).run()
    finally:
        rx.close()
    assert summary["steps"] == len(rows) == 30 and summary["stopped_by"] == "MAX_SECONDS"


# -- the finger's delay and lag, told to a hardware policy ---------------------------------------
def first_cycle_against_env(log, policy_file, delay, lag) -> float:
    """The largest difference (N m) between the served first cycle's torques (1000 steps, all in
    policy mode) and those of the policy of `policy_file`, told the delay and lag, in the env with
    them on the sinusoidal path."""
    from finger_rl.learn.policy import load_policy
    from finger_rl.tasks.env import FingerTrajectoryEnv

    _, rows = read_csv(log)
    first = [r for r in rows if r["cycle"] == "0"]
    assert len(first) == 1000 and all(r["mode"] == "policy" for r in first)
    tau = np.array([[float(r[f"tau{i}"]) for i in (1, 2, 3)] for r in first])
    policy = load_policy(policy_file)
    policy.reset(scale=1.0, observation_delay=delay, action_lag=lag)
    env = FingerTrajectoryEnv("sinusoidal", 1.0, observation_delay=delay, action_lag=lag)
    obs, _ = env.reset(seed=0)
    want = []
    for _ in range(1000):
        action = policy(obs)
        want.append(0.1 * action)
        obs, *_ = env.step(action)
    return float(np.abs(tau - np.array(want)).max())


def serve_hardware_file(policy_file, tmp_path, delay, lag, *extra):
    """`finger-rl serve` of a hardware policy file for 1.2 s, told `delay` and `lag`, logging to
    tmp_path/serve.csv; (the process, once it serves, and the log)."""
    port, log = free_port(), tmp_path / "serve.csv"
    proc = serve(
        policy_file,
        "--udp-port", port, "--seconds", 1.2, "--log", log, "--timeout-ms", 5000,
        "--observation-delay", delay, "--action-lag", lag, "--no-realtime", "--quiet", *extra,
        tmp_path=tmp_path,
    )  # fmt: skip
    wait_serving(proc)
    return proc, log


def test_serve_a_hardware_policy_with_delay_and_lag_is_the_env_episode(tmp_path):
    """The served finger has the env's observation_delay and action_lag: the first cycle's torques
    (the hardware policy's C step, told the same delay and lag) are the Python policy's in the env."""
    from finger_rl.agents.hardware_policy import HardwarePolicy, ResidualNet

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    net = ResidualNet()
    with torch.no_grad():  # (0.01 takes the finger out of range at step 3 with the 10 ms lag)
        net.body[-1].weight.normal_(0.0, 0.003)
    HardwarePolicy(net).save(tmp_path / "hw.pt")
    proc, log = serve_hardware_file(tmp_path / "hw.pt", tmp_path, 3, 10)
    told_line = proc.stdout.readline()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "observation delay 3 steps, action lag 10 ms" in told_line
    summary = json.loads((tmp_path / "serve.summary.json").read_text())
    assert summary["observation_delay"] == 3 and summary["action_lag_ms"] == 10.0
    assert "action lag 10 ms" in summary["policy_told"]
    if cbuild.find_compiler() is not None:
        assert "whole step in C" in summary["controller"]
    assert first_cycle_against_env(log, tmp_path / "hw.pt", 3, 10.0) < 1e-6
    assert (
        servelog.cycle_rollout(servelog.read_log(log), cycle=0)["steps"] == 1000
    )  # the reader keeps working


def test_serve_tells_a_generalist_nothing_and_still_delays_and_lags_its_finger(tmp_path):
    port, log = free_port(), tmp_path / "serve.csv"
    proc = serve(
        "--pretrained", "--backend", "torch", "--udp-port", port, "--seconds", 0.3, "--log", log,
        "--observation-delay", 2, "--action-lag", 5, "--no-realtime", "--quiet",
        tmp_path=tmp_path,
    )  # fmt: skip
    wait_serving(proc)
    assert "takes neither" in proc.stdout.readline()
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "serve.summary.json").read_text())
    assert (summary["observation_delay"], summary["action_lag_ms"]) == (2, 5.0)
    assert summary["policy_told"].startswith("neither")
    _, rows = read_csv(log)
    assert len(rows) == 300 and np.all(np.isfinite([float(r["tau1"]) for r in rows]))


BAD_FINGER = [
    ("--observation-delay", "11"),
    ("--observation-delay", "1.5"),
    ("--action-lag", "-1"),
    ("--action-lag", "31"),
    ("--action-lag", "nan"),
]


@pytest.mark.parametrize("flag, value", BAD_FINGER)
def test_serve_bad_delay_or_lag_is_one_line_exit_2(tmp_path, flag, value):
    run = subprocess.run(
        [sys.executable, "-m", "finger_rl.cli.app", "serve", "--pretrained", "--udp-port", "9", "--log",
         str(tmp_path / "s.csv"), flag, value],
        capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and flag in run.stderr
    assert not (tmp_path / "s.csv").exists()


@pytest.mark.parametrize("backend", ["auto", "torch"])
def test_serve_a_predictor_policy_is_the_env_episode(tmp_path, backend):
    """A hardware policy on the "computed-torque-predicted" base: serve runs its C step (auto, with a
    compiler) or the Python policy (torch), told the delay and lag, and its first cycle's torques
    are the env episode's."""
    from finger_rl.agents.hardware_policy import PREDICTED_BASE, HardwarePolicy, ResidualNet

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    net = ResidualNet(base=PREDICTED_BASE)
    with torch.no_grad():
        net.predictor.body[-1].weight.normal_(0.0, 0.001)
        net.body[-1].weight.normal_(0.0, 0.001)
    HardwarePolicy(net).save(tmp_path / "pred.pt")
    proc, log = serve_hardware_file(tmp_path / "pred.pt", tmp_path, 1, 10, "--backend", backend)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "serve.summary.json").read_text())
    in_c = backend == "auto" and cbuild.find_compiler() is not None
    assert summary["controller"] == (
        "hardware policy, whole step in C (ctypes)" if in_c else "hardware policy in Python"
    )
    assert "observation delay 1 steps, action lag 10 ms" in summary["policy_told"]
    assert first_cycle_against_env(log, tmp_path / "pred.pt", 1, 10.0) < 1e-6
