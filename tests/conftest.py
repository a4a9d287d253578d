"""Shared helpers for the test suite.

Expected values in the tests are computed from SPEC formulas (../shared/reference/SPEC.md),
never copied from the implementation. The helpers here restate those formulas once.
"""

from __future__ import annotations

import base64
import io
import json
import math
import os
import select
import subprocess
import sys
import time
from pathlib import Path

if os.environ.get("PYTEST_XDIST_WORKER"):
    # one thread per worker, and for the commands it starts: the workers already fill the cores,
    # and OpenMP threads of several processes spin-waiting for one core cost more than they do
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent

# SPEC §1 Table 1, restated here so the tests do not read it from the code under test.
SPEC_L = np.array([45.30e-3, 25.60e-3, 24.50e-3])  # m
SPEC_LC = np.array([28.70e-3, 17.80e-3, 13.40e-3])  # m
SPEC_M = np.array([17.10e-3, 6.40e-3, 3.60e-3])  # kg
SPEC_I = np.array([3.33e-6, 4.36e-7, 1.44e-7])  # kg m^2
SPEC_DENSITY = 1160.0
SPEC_G = 9.81
SPEC_LOWER = np.array([math.pi / 2, 0.0, 0.0])
SPEC_UPPER = np.array([math.pi, math.pi / 2, math.pi / 2])
SCALES = (0.5, 0.9, 1.0, 1.25, 2.0)


def spec_fingertip(theta, lengths):
    """SPEC §2: p = sum_i l_i (cos phi_i, sin phi_i), phi the cumulative angles."""
    theta = np.asarray(theta, float)
    phi = np.cumsum(theta, axis=-1)
    return np.stack([(lengths * np.cos(phi)).sum(-1), (lengths * np.sin(phi)).sum(-1)], axis=-1)


def spec_desired_joints(ws, wl, t):
    """SPEC §4 Eq. 5-10 (and the mixture rule): desired angles and velocities at t."""
    t = np.asarray(t, float)
    sin_th1 = math.pi / 2 * np.sin(math.pi * t / 2) + math.pi / 2
    sin_th2 = math.pi / 2 * np.sin(math.pi * t / 2)
    sin_dth = math.pi**2 / 4 * np.cos(math.pi * t / 2)
    lin_th1 = math.pi / 2 * (t + 1)
    lin_th2 = math.pi / 2 * t
    lin_dth = np.full_like(t, math.pi / 2)
    th = np.stack(
        [ws * sin_th1 + wl * lin_th1, ws * sin_th2 + wl * lin_th2, ws * sin_th2 + wl * lin_th2], axis=-1
    )
    dth = np.stack([ws * sin_dth + wl * lin_dth] * 3, axis=-1)
    return th, dth


def spec_tracking_reward(e):
    """SPEC §5 Eq. 14."""
    return 5.0 * math.exp(math.log(0.001) / 0.2 * e) - 5.0


def spec_failure_reward(excess_norm):
    """SPEC §5 Eq. 11."""
    return 10.0 * math.exp(math.log(0.001) / 0.5 * excess_norm) - 20.0


def spec_excess(q):
    """SPEC §5: E_i, the amount each joint is beyond its range."""
    q = np.asarray(q, float)
    e = np.zeros(3)
    for i in range(3):
        if q[i] < SPEC_LOWER[i]:
            e[i] = SPEC_LOWER[i] - q[i]
        elif q[i] > SPEC_UPPER[i]:
            e[i] = q[i] - SPEC_UPPER[i]
    return e


def rel_err(a, b):
    """Norm-relative difference |a - b| / |b| (b the reference)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def anthropometry_toml(name, phalanges, density=None, last_name=None):
    """An anthropometry file's text (finger.load_anthropometry): phalanges as (length_mm,
    proximal semi-axes mm, distal semi-axes mm), one [[phalanx]] table each, the last one named
    last_name if given. Tests edit the text with str.replace for their bad cases."""
    lines = [f'name = "{name}"'] + ([f"density = {density!r}"] if density is not None else [])
    for i, (length, proximal, distal) in enumerate(phalanges):
        lines.append("[[phalanx]]")
        if last_name and i == len(phalanges) - 1:
            lines.append(f'name = "{last_name}"')
        lines += [
            f"length_mm = {length!r}",
            f"proximal_semi_axes_mm = {list(proximal)!r}",
            f"distal_semi_axes_mm = {list(distal)!r}",
        ]
    return "\n".join(lines) + "\n"


class RunsAShell:
    """A pickle that, when loaded by plain pickle, runs `touch path` (os.system: torch's safe
    unpickler blocks its whole module, and says so in other words than for one refused global)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.system, (f"touch '{self.path}'",))


def run_cli_process(*args, timeout=120):
    """Run `python -m finger_rl.cli.app ARGS` in a fresh process; returns CompletedProcess. For the
    tests of the process itself; the others use run_cli, which saves the 2-3 s of imports."""
    env = dict(os.environ)
    env.pop("PYTHONWARNINGS", None)
    return subprocess.run(
        [sys.executable, "-m", "finger_rl.cli.app", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )


def run_cli(*args):
    """`finger-rl ARGS` in this process, as `python -m finger_rl.cli.app ARGS` would run: its stdout
    and stderr, its exit code (an uncaught exception prints its traceback and exits 1, SystemExit
    its code), and the warnings a fresh process shows (Python's default filters) on stderr.
    Returns a CompletedProcess like run_cli_process."""
    import contextlib
    import io
    import traceback
    import warnings

    from finger_rl.cli.app import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with (
        warnings.catch_warnings(record=True) as shown,
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
    ):
        warnings.simplefilter("default")
        for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.simplefilter("ignore", category)
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except Exception:  # noqa: BLE001 - what the interpreter would print
            traceback.print_exc(file=err)
            code = 1
    text = err.getvalue() + "".join(
        warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in shown
    )
    return subprocess.CompletedProcess(
        [sys.executable, "-m", "finger_rl.cli.app", *argv], code, out.getvalue(), text
    )


class _DevTools:
    """The Chrome DevTools Protocol over --remote-debugging-pipe: JSON messages ended by a NUL;
    the browser reads its fd 3 and writes its fd 4."""

    def __init__(self, write_fd, read_fd, deadline):
        self.w, self.r, self.deadline = write_fd, read_fd, deadline
        self.buf, self.events, self.last_id = b"", [], 0

    def _message(self):
        while b"\0" not in self.buf:
            left = self.deadline - time.monotonic()
            if left <= 0 or not select.select([self.r], [], [], left)[0]:
                raise TimeoutError("chromium did not finish the screenshots within 120 s")
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise EOFError("chromium closed its DevTools pipe (it ended)")
            self.buf += chunk
        raw, _, self.buf = self.buf.partition(b"\0")
        return json.loads(raw)

    def call(self, method, session=None, **params):
        self.last_id += 1
        message = {
            "id": self.last_id,
            "method": method,
            "params": params,
            **({"sessionId": session} if session else {}),
        }
        os.write(self.w, json.dumps(message).encode() + b"\0")
        while True:
            m = self._message()
            if m.get("id") == self.last_id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def wait_for(self, method):
        while True:
            for i, m in enumerate(self.events):
                if m.get("method") == method:
                    return self.events.pop(i)
            self.events.append(self._message())


def chromium_screenshots(browser, flags, page, tmp, budgets_ms, size=(800, 600)):
    """Screenshots of an HTML file at each virtual time (ms after it starts loading), all from
    one page in one browser: its clock is virtual, paused between shots, so the times are exact
    and each browser start (and its software rendering of every frame from load on, which is
    most of the work) is paid once. Fails the test on a timeout or a crash."""
    from PIL import Image

    theirs_r, ours_w = os.pipe()  # the browser reads theirs_r as fd 3, we write ours_w
    ours_r, theirs_w = os.pipe()  # the browser writes theirs_w as fd 4, we read ours_r

    # a small Python moves them to fds 3 and 4 and becomes the browser (a preexec_fn would be
    # unsafe in a threaded test worker; a shell's redirections stop at fd 9)
    as_3_and_4 = (
        "import fcntl, os, sys; a, b = (fcntl.fcntl(int(fd), fcntl.F_DUPFD, 10) for fd in sys.argv[1:3]); "
        "os.dup2(a, 3); os.dup2(b, 4); os.close(a); os.close(b); os.execv(sys.argv[3], sys.argv[3:])"
    )
    cmd = [
        sys.executable,
        "-c",
        as_3_and_4,
        str(theirs_r),
        str(theirs_w),
        browser,
        *flags,
        f"--user-data-dir={tmp / 'profile'}",
        "--remote-debugging-pipe",
        "about:blank",
    ]
    log = tmp / "chromium.log"  # a file, not a pipe: a full pipe would stall the browser
    with open(log, "wb") as err:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            pass_fds=(theirs_r, theirs_w),
        )
    os.close(theirs_r)
    os.close(theirs_w)
    devtools, shots = _DevTools(ours_w, ours_r, time.monotonic() + 120), []
    try:
        target = devtools.call("Target.createTarget", url="about:blank")["targetId"]
        tab = devtools.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        devtools.call("Page.enable", session=tab)
        devtools.call(
            "Emulation.setDeviceMetricsOverride",
            session=tab,
            width=size[0],
            height=size[1],
            deviceScaleFactor=1,
            mobile=False,
        )
        # the clock starts with the load
        devtools.call("Emulation.setVirtualTimePolicy", session=tab, policy="pause")
        devtools.call("Page.navigate", session=tab, url=page.as_uri())
        now = 0
        for budget in budgets_ms:
            devtools.call(
                "Emulation.setVirtualTimePolicy",
                session=tab,
                policy="pauseIfNetworkFetchesPending",
                budget=budget - now,
            )
            devtools.wait_for("Emulation.virtualTimeBudgetExpired")
            now = budget
            png = base64.b64decode(devtools.call("Page.captureScreenshot", session=tab, format="png")["data"])
            (tmp / f"shot-{budget}.png").write_bytes(png)
            shots.append(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")))
        devtools.call("Browser.close")
        proc.wait(timeout=30)
    except (OSError, EOFError, RuntimeError, subprocess.TimeoutExpired) as exc:  # TimeoutError is an OSError
        proc.kill()
        proc.wait()
        pytest.fail(f"chromium: {exc}\n{log.read_text(errors='replace')[-2000:]}")
    finally:
        os.close(ours_w)
        os.close(ours_r)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return shots


@pytest.fixture
def rng():
    return np.random.default_rng(20250049)


def assert_batched_equals_singles(vec, singles, drivers, steps, info_key, batched_driver=None):
    """Step a batched env and its single envs side by side, each single driven by its own
    controller, for `steps` steps: observations and rewards agree to 1e-12, terminations exactly,
    info[info_key] to 1e-15 (with batched_driver, it also gives the singles' actions to 1e-12),
    and no episode terminates. Returns the batched env's first and last observations."""
    obs_v, _ = vec.reset()
    obs_s = [e.reset()[0] for e in singles]
    first = obs_v.copy()
    for _ in range(steps):
        actions = np.array([ct(o) for ct, o in zip(drivers, obs_s, strict=True)])
        if batched_driver is not None:
            assert np.abs(batched_driver(obs_v) - actions).max() < 1e-12
        obs_v, r_v, te_v, _, info_v = vec.step(actions)
        for i, e in enumerate(singles):
            obs_s[i], r, te, _, info = e.step(actions[i])
            assert np.abs(obs_s[i] - obs_v[i]).max() < 1e-12
            assert r == pytest.approx(r_v[i], abs=1e-12) and te == te_v[i]
            assert np.abs(info[info_key] - info_v[info_key][i]).max() < 1e-15
    assert not te_v.any()
    return first, obs_v


# -- running the suite on parallel workers (pytest-xdist, `-n auto --dist loadgroup` in pyproject) -----
# Tests that start a meshcat server, or check that none of theirs is left (pgrep), share one
# worker, so that no test sees another's server.
MESHCAT_FILES = {
    "test_replay.py",
    "test_replay_signals.py",
    "test_browser.py",
    "test_hand_browser.py",
    "test_serve.py",
}


def pytest_collection_modifyitems(config, items):
    """Keep each module-scoped fixture on one worker (it is built once, not once per worker),
    and schedule the work units (a group, or a test) that bring the most `heavy` seconds first,
    longest first, so that no long test starts last and the workers finish together. A serial
    run only sees the order change."""
    unit_of, seconds = {}, {}
    for item in items:
        group = _worker_group(item)
        if group:
            item.add_marker(pytest.mark.xdist_group(group))
        unit_of[item] = unit = group or item.nodeid
        marker = item.get_closest_marker("heavy")
        seconds[unit] = seconds.get(unit, 0.0) + (marker.args[0] if marker else 0.0)
    order = {item: i for i, item in enumerate(items)}
    items.sort(key=lambda item: (-seconds[unit_of[item]], order[item]))


def _worker_group(item):
    if item.path.name in MESHCAT_FILES:
        return "meshcat"
    info = getattr(item, "_fixtureinfo", None)
    defs = [d for name in (info.names_closure if info else ()) for d in info.name2fixturedefs.get(name, ())]
    if any(d.scope in ("module", "package", "class") for d in defs):
        return item.path.stem
    return None
