"""Building and running the exported C on this machine: the compiler, a text harness, a shared
library called through ctypes.

The compiler is $CC if set (its first word looked up on PATH), else `cc` on PATH
(shutil.which). With neither, find_compiler() returns None and callers skip (the export then
checks its arrays by numpy only, and says so).
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np

from finger_rl import toolchain
from finger_rl.deploy.csource import FUNCTION, HEADER, SOURCE
from finger_rl.errors import ExportError

C_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror")
COMPILE_TIMEOUT_S = 300

HARNESS = f"""/* reads observations (FINGER_POLICY_OBS_DIM numbers a line) on stdin, prints 3 torques a line */
#include <stdio.h>
#include "{HEADER}"

int main(void)
{{
    float obs[FINGER_POLICY_OBS_DIM], torque[3];
    for (;;) {{
        int i;
        for (i = 0; i < FINGER_POLICY_OBS_DIM; ++i)
            if (scanf("%f", &obs[i]) != 1) return i == 0 ? 0 : 1;
        {FUNCTION}(obs, torque);
        printf("%.9g %.9g %.9g\\n", torque[0], torque[1], torque[2]);
    }}
}}
"""  # noqa: E501 (C source, emitted line for line)


def find_compiler() -> list | None:
    """The C compiler command (a list, $CC may carry flags), or None if there is none."""
    return toolchain.find_compiler("CC", "cc")


def _compile(args, what):
    cc = find_compiler()
    if cc is None:
        raise ExportError(f"no C compiler to build the {what}: set $CC or put `cc` on PATH")
    try:
        run = subprocess.run([*cc, *args], capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ExportError(f"compiling the {what} failed: {exc}") from None
    if run.returncode != 0:
        first = (run.stderr.strip().splitlines() or ["(no message)"])[0][:200]
        raise ExportError(f"compiling the {what} failed ({' '.join(cc)}): {first}")


def build_harness(src_dir, out_dir=None, flags=C_FLAGS) -> Path:
    """An executable of SOURCE plus HARNESS (written beside it); returns its path."""
    src_dir = Path(src_dir)
    out_dir = Path(out_dir or src_dir)
    (out_dir / "harness.c").write_text(HARNESS)
    exe = out_dir / "finger_policy_harness"
    _compile(
        [
            *flags,
            "-I",
            str(src_dir),
            str(out_dir / "harness.c"),
            str(src_dir / SOURCE),
            "-o",
            str(exe),
            "-lm",
        ],
        "C harness",
    )
    return exe


def build_object(src_dir, out_dir, flags=C_FLAGS) -> Path:
    """SOURCE compiled alone to an object file (to list what it links against)."""
    obj = Path(out_dir) / "finger_policy.o"
    _compile([*flags, "-c", str(Path(src_dir) / SOURCE), "-o", str(obj)], "C policy")
    return obj


def build_shared(src_dir, out_dir, flags=C_FLAGS) -> Path:
    """SOURCE as a shared library (for ctypes); returns its path."""
    lib = Path(out_dir) / "libfinger_policy.so"
    _compile(
        [*flags, "-shared", "-fPIC", str(Path(src_dir) / SOURCE), "-o", str(lib), "-lm"], "C shared library"
    )
    return lib


def run_harness(exe, obs) -> np.ndarray:
    """The harness's torques (N, 3) for observations (N, obs_dim), passed as text (%.9g: float32 exact)."""
    obs = np.asarray(obs, np.float32)
    text = "\n".join(" ".join(f"{v:.9g}" for v in row) for row in obs) + "\n"
    run = subprocess.run([str(exe)], input=text, capture_output=True, text=True, timeout=120)
    if run.returncode != 0:
        raise ExportError(f"the C harness exited with {run.returncode}: {run.stderr.strip()[:200]}")
    out = np.array([[float(v) for v in line.split()] for line in run.stdout.strip().splitlines()])
    if out.shape != (len(obs), 3):
        raise ExportError(f"the C harness printed {out.shape} torques for {len(obs)} observations")
    return out


def undefined_symbols(obj) -> list | None:
    """What an object file needs from outside (nm -u), or None without nm."""
    nm = shutil.which("nm")
    if nm is None:
        return None
    run = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True, timeout=60)
    return sorted(line.split()[-1] for line in run.stdout.splitlines() if line.strip())


class CPolicy:
    """The C policy in a shared library, through ctypes: obs (obs_dim,) -> torque (3,) N m.

    step() is the allocation-free call of a control loop: it runs on self.obs (fill it first)
    into self.out, float32 buffers bound once here. The library is loaded as a PyDLL, which
    keeps the GIL through the ~10 us call: cheaper than releasing and taking it back, and no
    other thread can then hold the loop up when the call returns."""

    def __init__(self, library, obs_dim: int):
        self.library = Path(library)
        self._lib = ctypes.PyDLL(str(self.library))
        fn = getattr(self._lib, FUNCTION)
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        fn.restype = None
        self._fn = fn
        self.obs_dim = int(obs_dim)
        self.obs = np.zeros(self.obs_dim, np.float32)
        self.out = np.zeros(3, np.float32)
        self._obs_ptr, self._out_ptr = self.obs.ctypes.data, self.out.ctypes.data

    def step(self):
        self._fn(self._obs_ptr, self._out_ptr)
        return self.out

    def __call__(self, obs) -> np.ndarray:
        self.obs[:] = obs
        return self.step().astype(float)
