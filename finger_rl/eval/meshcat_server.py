"""The meshcat server a replay export draws into, started and ended here.

Meshcat 0.3.2's Visualizer.close() is broken, so this module starts the meshcat server process
itself, connects to it, and ends that process, and only that one, when the export is done or
fails. A server that does not come up in time is a MeshcatServerError.

The server is finger_rl/eval/meshcat_local.py: meshcat's own bridge with its web server bound to
127.0.0.1 (meshcat's binds 0.0.0.0:7000), ending itself when this process is gone. While it
runs, SIGTERM and SIGHUP raise KeyboardInterrupt here, like SIGINT, so the server is ended on
the way out and the command exits 130.
"""

from __future__ import annotations

import contextlib
import io
import os
import selectors as _selectors
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings

from finger_rl.errors import FingerRLError

SERVER_START_TIMEOUT_S = 20.0
SERVER_REPLY_TIMEOUT_MS = 20_000


class MeshcatServerError(FingerRLError, RuntimeError):
    """The meshcat server could not be started or stopped answering."""


def server_command():
    """meshcat's server on 127.0.0.1 that shares this process's life (finger_rl/eval/meshcat_local.py)."""
    return [sys.executable, "-u", "-m", "finger_rl.eval.meshcat_local", "--parent", str(os.getpid())]


def _interrupt(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def _signals_interrupt():
    """SIGTERM and SIGHUP raise KeyboardInterrupt meanwhile (main thread only; else unchanged)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _readline(proc, deadline):
    """One line of the server's stdout before the deadline, else None."""
    sel = _selectors.DefaultSelector()
    sel.register(proc.stdout, _selectors.EVENT_READ)
    try:
        remaining = deadline - time.monotonic()
        if remaining <= 0 or not sel.select(remaining):
            return None
        return proc.stdout.readline().decode("utf-8", "replace").strip()
    finally:
        sel.close()


def _stop(proc):
    """End exactly this process and reap it."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for pipe in (proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()


@contextlib.contextmanager
def meshcat_server(command=None, timeout_s=SERVER_START_TIMEOUT_S):
    """A meshcat Visualizer connected to a server process started here and ended on exit.

    Yields (visualizer, process). MeshcatServerError if the server does not start within
    timeout_s or stops answering."""
    # a heavy dependency, imported only where it is used
    import zmq

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # meshcat 0.3.2 imports zmq.eventloop.ioloop
        # a heavy dependency, imported only where it is used
        import meshcat

    command = server_command() if command is None else command
    with _signals_interrupt():
        yield from _served(meshcat, zmq, command, timeout_s)


def _served(meshcat, zmq, command, timeout_s):
    # stderr to a file: the server logs there, and a pipe nobody reads could fill and block it
    log = tempfile.TemporaryFile()
    try:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL)
    except OSError as exc:
        log.close()
        raise MeshcatServerError(f"could not start the meshcat server ({exc.strerror or exc})") from None
    try:
        zmq_url, deadline = None, time.monotonic() + timeout_s
        while zmq_url is None:
            line = _readline(proc, deadline)
            if line is None or (line == "" and proc.poll() is not None):
                code = proc.poll()
                log.seek(0)
                tail = log.read().decode("utf-8", "replace").strip().splitlines()[-1:]
                why = (
                    f"it exited with code {code}"
                    if code is not None
                    else f"it did not answer within {timeout_s:g} s"
                )
                raise MeshcatServerError(
                    f"could not start the meshcat server: {why}" + (f" ({tail[0][:160]})" if tail else "")
                )
            if line.startswith("zmq_url="):
                zmq_url = line[len("zmq_url=") :]
        with contextlib.redirect_stdout(io.StringIO()):  # Visualizer prints the web URL
            window = _Window(zmq_url)
            vis = meshcat.Visualizer(window=window)
        try:
            yield vis, proc
        except zmq.error.Again:
            raise MeshcatServerError(
                f"the meshcat server stopped answering (no reply within {SERVER_REPLY_TIMEOUT_MS / 1000:g} s)"
            ) from None
        finally:
            window.zmq_socket.close(linger=0)
    finally:
        _stop(proc)
        log.close()


class _Window:
    """meshcat.visualizer.ViewerWindow's client half, with reply timeouts, for a server we own."""

    def __init__(self, zmq_url):
        # a heavy dependency, imported only where it is used
        import zmq
        from meshcat.visualizer import ViewerWindow

        self._base = ViewerWindow
        self.server_proc = None
        self.zmq_url = zmq_url
        self.zmq_socket = ViewerWindow.context.socket(zmq.REQ)
        self.zmq_socket.setsockopt(zmq.RCVTIMEO, SERVER_REPLY_TIMEOUT_MS)
        self.zmq_socket.setsockopt(zmq.SNDTIMEO, SERVER_REPLY_TIMEOUT_MS)
        self.zmq_socket.setsockopt(zmq.LINGER, 0)
        self.zmq_socket.connect(zmq_url)

    def send(self, command):
        return self._base.send(self, command)

    def get_scene(self):
        return self._base.get_scene(self)
