"""`finger-rl replay`'s meshcat server: bound to 127.0.0.1 only, and gone when the command is
ended by SIGTERM (exit 130) or killed outright (SIGKILL)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _server_of(proc, timeout=60.0):
    """The meshcat server child of proc, once it listens, with its listening sockets."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stdout.read()
        for child in psutil.Process(proc.pid).children(recursive=True):
            try:
                if "finger_rl.eval.meshcat_local" in " ".join(child.cmdline()):
                    listening = [
                        c for c in child.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN
                    ]
                    if len(listening) >= 2:  # ZeroMQ and the web server
                        return child, listening
            except psutil.NoSuchProcess:
                pass
        time.sleep(0.05)
    pytest.fail("the replay started no meshcat server in time")


def _gone(process, timeout=10.0):
    try:
        process.wait(timeout=timeout)
    except psutil.NoSuchProcess:
        pass
    except psutil.TimeoutExpired:
        return False
    return True


def _replay(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # 2 selectors, so the scene is still being built when the signal comes
    argv = [
        sys.executable,
        "-m",
        "finger_rl",
        "replay",
        "--pretrained",
        "--out",
        str(tmp_path / "r.html"),
        "--selector",
        "sinusoidal",
        "linear",
    ]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


@pytest.mark.heavy(4)
def test_the_meshcat_server_binds_localhost_and_dies_with_the_replay_on_sigterm(tmp_path):
    proc = _replay(tmp_path)
    try:
        server, listening = _server_of(proc)
        assert {c.laddr.ip for c in listening} == {"127.0.0.1"}, listening  # meshcat's own binds 0.0.0.0:7000
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=30)
        assert _gone(server), f"meshcat server {server.pid} outlived the replay"
    finally:
        if proc.poll() is None:
            proc.kill()
    out = proc.stdout.read()
    assert rc == 130 and "interrupted" in out and "Traceback" not in out, out


def test_the_meshcat_server_ends_itself_when_its_parent_is_killed():
    """A SIGKILLed command runs no handler: the server notices its parent is gone (here a small
    Python parent stands in for the replay, which would take seconds to start)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    parent_code = (
        "import os, subprocess, sys, time\n"
        "from finger_rl.eval.meshcat_server import server_command\n"
        "subprocess.Popen(server_command(), stdout=subprocess.PIPE)\n"
        "time.sleep(120)\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", parent_code],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        server, listening = _server_of(parent)
        assert {c.laddr.ip for c in listening} == {"127.0.0.1"}, listening
        parent.kill()
        parent.wait(timeout=10)
        assert _gone(server), f"meshcat server {server.pid} outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
