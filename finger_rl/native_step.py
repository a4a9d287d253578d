"""The finger's control step in C++, with Pinocchio's own ABA inside: one call per 1 ms step.

Why: FingerDynamics.step_floats is already lean Python, but half of its time is Python around
its eight pin.aba calls (bench_env.py --split). native_step.cpp is that step written again in
C++: the same RK4 operations in the same order, on a pinocchio::Model with the same joints,
placements, inertias, armature and gravity, calling the same compiled pinocchio::aba (the
instantiation in the pin wheel's libpinocchio_default, which pin.aba runs too). So the numbers
are the Python step's bit for bit (tests/test_native_step.py), and every env, training run and
evaluation gets them unchanged, only sooner.

The library is built once per machine with the C++ compiler ($CXX, else `c++` on PATH) against
the pin wheel's headers and cmeel-eigen's (a dependency), and cached under
$FINGER_RL_CACHE (default ~/.cache/finger_rl), keyed by the source, the flags and the pin
install. `python -m finger_rl.native_step` builds it (`make install` does); otherwise the first
finger to need it builds it, with a one-line note. Where it cannot be built (no compiler, no
headers, a failed build, FINGER_RL_NATIVE=0) FingerDynamics runs the Python step, and
`status()` says why.
"""

from __future__ import annotations

import ctypes
import fcntl
import functools
import hashlib
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import weakref
from pathlib import Path

import numpy as np
import pinocchio as pin

SOURCE = Path(__file__).with_name("native_step.cpp")
# the pin wheel's compile definitions (lib/cmake/pinocchio/pinocchioTargets.cmake); no -march and
# no contraction, so that every operation rounds as the Python step's does
FLAGS = ("-std=c++17", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
         "-DBOOST_MPL_LIMIT_LIST_SIZE=30", "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30", "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
         "-DBOOST_FUSION_INVOKE_MAX_ARITY=12")
BUILD_TIMEOUT_S = 600
_STATE = struct.Struct("9d")  # q, v, tau in; q, v out
_OUT = struct.Struct("6d")
_P, _D = ctypes.c_void_p, ctypes.c_double


class _Why:
    reason = "not tried yet"


def status() -> str:
    """'built' (with its path) or why the Python step runs instead."""
    library()
    return _Why.reason


def _prefix() -> Path:
    """The cmeel prefix the pin wheel installed (include/pinocchio, lib/libpinocchio_default.so)."""
    return Path(pin.__file__).resolve().parents[4]


def _cache_dir() -> Path:
    root = os.environ.get("FINGER_RL_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "finger_rl")
    return Path(root)


def _compiler() -> list | None:
    cxx = os.environ.get("CXX", "").split()
    found = shutil.which(cxx[0]) if cxx else shutil.which("c++")
    return [found, *cxx[1:]] if found else None


def _command(cxx, prefix: Path, out: Path) -> list:
    return [*cxx, *FLAGS, f"-I{prefix / 'include'}", f"-I{prefix / 'include' / 'eigen3'}", str(SOURCE), "-o", str(out),
            f"-L{prefix / 'lib'}", "-lpinocchio_default", f"-Wl,-rpath,{prefix / 'lib'}"]


def _target(prefix: Path) -> Path:
    key = hashlib.sha256(SOURCE.read_bytes() + repr((FLAGS, pin.__version__, str(prefix))).encode()).hexdigest()[:16]
    return _cache_dir() / f"native_step-{key}.so"


def build(quiet: bool = False) -> Path | None:
    """The built library's path (building it now if it is not cached), or None with status() set."""
    if os.environ.get("FINGER_RL_NATIVE", "1") == "0":
        _Why.reason = "off (FINGER_RL_NATIVE=0)"
        return None
    prefix = _prefix()
    target = _target(prefix)
    failed = target.with_suffix(".failed")
    if target.is_file():
        return target
    if failed.is_file():
        _Why.reason = f"its build failed before ({failed}); delete that file to try again"
        return None
    missing = [p for p in (prefix / "include" / "pinocchio" / "algorithm" / "aba.hpp", prefix / "include" / "eigen3" / "Eigen" / "Core",
                           prefix / "lib" / "libpinocchio_default.so") if not p.is_file()]
    cxx = _compiler()
    if missing or cxx is None:
        _Why.reason = (f"no {missing[0]} (Eigen's headers come with cmeel-eigen, a dependency: pip install cmeel-eigen)" if missing
                       else "no C++ compiler (set $CXX or put c++ on PATH)")
        return None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(target.parent / ".native_step.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # one build at a time; the others then find it built
            if target.is_file():
                return target
            if not quiet:
                print("finger_rl: building the native control step once (about 10 s)...", file=sys.stderr)
            fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".so.tmp")
            os.close(fd)
            try:
                run = subprocess.run(_command(cxx, prefix, Path(tmp)), capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
                if run.returncode != 0:
                    failed.write_text(run.stderr)
                    _Why.reason = f"its build failed ({failed} has the compiler's output)"
                    return None
                os.replace(tmp, target)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
    except (OSError, subprocess.SubprocessError) as e:
        _Why.reason = f"it could not be built: {e}"
        return None
    return target


@functools.lru_cache(maxsize=1)
def library():
    """The loaded library (ctypes), or None; built once per machine."""
    path = build()
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as e:
        _Why.reason = f"{path} does not load: {e}"
        return None
    lib.finger_step_new.restype = _P
    lib.finger_step_new.argtypes = []
    lib.finger_step_load.argtypes = [_P, _P]
    lib.finger_step_load.restype = None
    lib.finger_step_free.argtypes = [_P]
    lib.finger_step_constants.argtypes = [_P, _D, _D, _D, ctypes.c_int, ctypes.c_int, _P, _P, _P]
    lib.finger_step.argtypes = [_P, _P]
    lib.finger_step.restype = None
    _Why.reason = f"built ({path})"
    return lib


def chain_for(model):
    """A NativeChain of `model`, or None where the library is not there or the model is not the
    finger's chain of three revolute-Z joints (then the Python step runs)."""
    lib = library()
    if lib is None:
        return None
    chain = NativeChain(lib)
    return chain if chain.load(model) else None


def _is_finger_chain(model) -> bool:
    return (model.njoints == 4 and model.nq == model.nv == 3 and list(model.parents) == [0, 0, 1, 2]
            and all(model.joints[j].shortname() == "JointModelRZ" for j in (1, 2, 3)))


def _numbers(model) -> list:
    """The 84 numbers of finger_step_load: placements, inertias, armature, gravity."""
    out = []
    for j in (1, 2, 3):
        placement = model.jointPlacements[j]
        out += placement.rotation.ravel().tolist() + placement.translation.tolist()
    for j in (1, 2, 3):
        body = model.inertias[j]
        out += [body.mass, *body.lever.tolist(), *body.inertia.ravel().tolist()]
    return out + np.asarray(model.armature, float).tolist() + model.gravity.linear.tolist() + model.gravity.angular.tolist()


class NativeChain:
    """One finger's model in C++ and its control step (the arguments of step_floats)."""

    def __init__(self, lib):
        handle = lib.finger_step_new()
        if not handle:
            raise MemoryError("the native finger step could not allocate its model")
        self._lib, self._handle = lib, handle
        weakref.finalize(self, lib.finger_step_free, handle)
        self._model = np.zeros(84)
        self._x = np.zeros(9)
        self._buffer, self._address = memoryview(self._x).cast("B"), self._x.ctypes.data
        self._step = lib.finger_step

    def load(self, model) -> bool:
        """Copy `model`'s numbers in; False (nothing copied) if it is not the finger's chain."""
        if not _is_finger_chain(model):
            return False
        self._model[:] = _numbers(model)
        self._lib.finger_step_load(self._handle, self._model.ctypes.data)
        return True

    def set_constants(self, sqrt_s, inv_s4, h, substeps, passive, b, c, rest):
        arrays = [np.array(x, float) for x in (b, c, rest)]
        self._lib.finger_step_constants(self._handle, sqrt_s, inv_s4, h, int(substeps), int(bool(passive)), *(a.ctypes.data for a in arrays))

    def step(self, q, v, tau):
        """(q, v) lists after one control step from q, v (sequences of 3) under tau (N m)."""
        buffer = self._buffer
        _STATE.pack_into(buffer, 0, q[0], q[1], q[2], v[0], v[1], v[2], tau[0], tau[1], tau[2])
        self._step(self._handle, self._address)
        q0, q1, q2, v0, v1, v2 = _OUT.unpack_from(buffer)
        return [q0, q1, q2], [v0, v1, v2]


if __name__ == "__main__":
    # `python -m finger_rl.native_step`: build it now (make install does), and say where it is
    # (exit 0 either way: without it the Python step runs, so an install does not fail here)
    build(quiet=True)
    print(f"finger_rl native step: {status()}")
