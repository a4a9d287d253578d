"""The finger's control step in C++, with Pinocchio's ABA inside: one call per 1 ms step.

Why: FingerDynamics.step_floats is already lean Python, but half of its time is Python around
its eight pin.aba calls (bench_env.py --split). native_step.cpp is that step written again in
C++: the same RK4 operations in the same order, on a pinocchio::Model with the same joints,
placements, inertias, armature and gravity, calling pinocchio::aba from the same pin wheel (its
instantiation in libpinocchio_default; pin.aba runs its own instantiation of the same template).
The numbers are the Python step's bit for bit: library() compares its ABA with pin.aba when it
loads it and refuses it otherwise, and tests/sim/test_native_step.py compares whole steps and
episodes. So every env, training run and evaluation gets the same numbers, only sooner.

The library is built once per machine with the C++ compiler ($CXX, else `c++` on PATH) against
the pin wheel's headers and cmeel-eigen's (a dependency), and cached under $FINGER_RL_CACHE
(default $XDG_CACHE_HOME/finger_rl, else ~/.cache/finger_rl), keyed by the source, the flags
and the pin install. `python -m finger_rl.sim.native_step` builds it (`make install` does);
otherwise the first finger to need it builds it, with a one-line note. Where it cannot be built
(no compiler, no headers, a failed build, FINGER_RL_NATIVE=0) FingerDynamics runs the Python
step, and `status()` says why. Only the "rk4-N" integrators have it.
"""

from __future__ import annotations

import ctypes
import fcntl
import functools
import hashlib
import os
import struct
import subprocess
import sys
import tempfile
import weakref
from pathlib import Path

import numpy as np
import pinocchio as pin

from finger_rl.io import first_line
from finger_rl.toolchain import cache_root, find_compiler

SOURCE = Path(__file__).with_name("native_step.cpp")
# the pin wheel's compile definitions (lib/cmake/pinocchio/pinocchioTargets.cmake); no -march and
# no contraction, so that every operation rounds as the Python step's does; NDEBUG, so that no
# Eigen assert can abort the Python process
FLAGS = (
    "-std=c++17",
    "-O2",
    "-fPIC",
    "-shared",
    "-ffp-contract=off",
    "-DNDEBUG",
    "-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION",
    "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
    "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
)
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


def _command(cxx, prefix: Path, out: Path) -> list:
    return [
        *cxx,
        *FLAGS,
        f"-I{prefix / 'include'}",
        f"-I{prefix / 'include' / 'eigen3'}",
        str(SOURCE),
        "-o",
        str(out),
        f"-L{prefix / 'lib'}",
        "-lpinocchio_default",
        f"-Wl,-rpath,{prefix / 'lib'}",
    ]


def _target(prefix: Path) -> Path:
    key = hashlib.sha256(
        SOURCE.read_bytes() + repr((FLAGS, pin.__version__, str(prefix))).encode()
    ).hexdigest()[:16]
    return cache_root() / f"native_step-{key}.so"


def _missing(prefix: Path) -> str | None:
    """Why the build cannot start here, or None."""
    needs = (
        (
            prefix / "include" / "pinocchio" / "algorithm" / "aba.hpp",
            "Pinocchio's headers (the pin wheel has them)",
        ),
        (prefix / "lib" / "libpinocchio_default.so", "Pinocchio's library (the pin wheel has it)"),
        (
            prefix / "include" / "eigen3" / "Eigen" / "Core",
            "Eigen's headers (cmeel-eigen, a dependency: pip install cmeel-eigen)",
        ),
    )
    for path, what in needs:
        if not path.is_file():
            return f"no {path}: {what}"
    return None if find_compiler("CXX", "c++") else "no C++ compiler (set $CXX or put c++ on PATH)"


def build(quiet: bool = False) -> Path | None:
    """The built library's path (building it now if it is not cached), or None with the reason in
    status(). Nothing raises: wherever it cannot be built or found, the Python step runs."""
    if os.environ.get("FINGER_RL_NATIVE", "1") == "0":
        _Why.reason = "off (FINGER_RL_NATIVE=0)"
        return None
    try:
        return _build(quiet)
    except (OSError, subprocess.SubprocessError, UnicodeError) as e:
        _Why.reason = f"it could not be built: {first_line(e)}"
        return None


def _build(quiet):
    prefix = _prefix()
    target = _target(prefix)
    failed = target.with_suffix(".failed")

    def known():
        """True: built; False: its build failed before; None: neither yet."""
        if target.is_file():
            _Why.reason = f"built ({target})"
            return True
        if failed.is_file():
            _Why.reason = (
                f"its build failed before ({failed} has the compiler's output; delete it to try again)"
            )
            return False
        return None

    verdict = known()
    if verdict is not None:
        return target if verdict else None
    why = _missing(prefix)
    if why:
        _Why.reason = why
        return None
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target.parent / ".native_step.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one build at a time: the others then find it built, or failed
        verdict = known()
        if verdict is not None:
            return target if verdict else None
        if not quiet:
            print("finger_rl: building the native control step once (about 10 s)...", file=sys.stderr)
        fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".so.tmp")
        os.close(fd)
        try:
            run = subprocess.run(
                _command(find_compiler("CXX", "c++"), prefix, Path(tmp)),
                capture_output=True,
                text=True,
                errors="replace",
                timeout=BUILD_TIMEOUT_S,
            )
            if run.returncode != 0:
                if (
                    run.returncode > 0
                ):  # the compiler's own verdict; a kill (OOM, signal) is tried again next time
                    failed.write_text(f"exit {run.returncode}: {' '.join(run.args)}\n{run.stderr}")
                _Why.reason = f"its build failed (exit {run.returncode}" + (
                    f"; {failed} has the compiler's output)" if run.returncode > 0 else ")"
                )
                return None
            os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    _Why.reason = f"built ({target})"
    return target


@functools.lru_cache(maxsize=1)
def library():
    """The loaded library (ctypes), or None; built once per machine. On loading, its ABA is
    compared with pin.aba on random states of a random chain: pin.aba runs its own instantiation
    of the same template, so equal bits are a property of this machine's builds, checked here."""
    path = build()
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as e:
        _Why.reason = f"{path} does not load: {first_line(e)}"
        return None
    lib.finger_step_new.restype = _P
    lib.finger_step_new.argtypes = []
    lib.finger_step_load.argtypes = [_P, _P]
    lib.finger_step_load.restype = None
    lib.finger_step_free.argtypes = [_P]
    lib.finger_step_free.restype = None
    lib.finger_step_constants.argtypes = [_P, _D, _D, _D, ctypes.c_int, ctypes.c_int, _P, _P, _P]
    lib.finger_step_constants.restype = None
    lib.finger_step.argtypes = [_P, _P]
    lib.finger_step.restype = None
    lib.finger_step_aba.argtypes = [_P, _P, _P]
    lib.finger_step_aba.restype = None
    lib.finger_step_batch.argtypes = [_P, ctypes.c_int, ctypes.c_int, ctypes.c_int, _P, _P, _P, _P]
    lib.finger_step_batch.restype = None
    differs = _aba_differs(lib)
    if differs:
        _Why.reason = (
            f"{path} loads, but its ABA differs from pin.aba "
            f"here ({differs}): the Python step keeps the numbers"
        )
        return None
    _Why.reason = f"built ({path})"
    return lib


def _aba_differs(lib, states=50) -> str | None:
    """Where the library's ABA and pin.aba part (bit for bit), on a random chain of three revolute-Z
    joints (placements, inertias, armature, gravity all random), or None."""
    rng = np.random.default_rng(0)
    model = pin.Model()
    for j in range(3):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
        joint = model.addJoint(j, pin.JointModelRZ(), placement, f"j{j}")
        root = rng.normal(size=(3, 3))
        model.appendBodyToJoint(
            joint,
            pin.Inertia(rng.uniform(0.01, 1.0), rng.normal(size=3), root @ root.T + 1e-3 * np.eye(3)),
            pin.SE3.Identity(),
        )
    model.armature = rng.uniform(0.0, 0.1, 3)
    model.gravity.linear = rng.normal(size=3)
    data = model.createData()
    chain = NativeChain(lib)
    chain.load(model)
    x, out = np.zeros(9), np.zeros(3)
    for _ in range(states):
        x[:] = rng.normal(size=9) * (1.0, 1.0, 1.0, 10.0, 10.0, 10.0, 0.1, 0.1, 0.1)
        lib.finger_step_aba(chain._handle, x.ctypes.data, out.ctypes.data)
        expected = pin.aba(model, data, x[:3], x[3:6], x[6:], pin.Convention.WORLD)
        if not np.array_equal(out, expected):
            return f"at q, v, tau = {x.tolist()}: {out.tolist()} against {expected.tolist()}"
    return None


def chain_for(model):
    """A NativeChain of `model`, or None where the library is not there or the model is not the
    finger's chain of three revolute-Z joints (then the Python step runs)."""
    lib = library()
    if lib is None:
        return None
    chain = NativeChain(lib)
    return chain if chain.load(model) else None


def _is_finger_chain(model) -> bool:
    return (
        model.njoints == 4
        and model.nq == model.nv == 3
        and list(model.parents) == [0, 0, 1, 2]
        and all(model.joints[j].shortname() == "JointModelRZ" for j in (1, 2, 3))
    )


_BODIES_AT = 36  # where the three bodies' 13 numbers each start in _numbers


def _body_numbers(body) -> list:
    """A body's 13 numbers in _numbers: mass, lever (3), inertia about the centre of mass (9)."""
    return [body.mass, *body.lever.tolist(), *body.inertia.ravel().tolist()]


def _numbers(model) -> list:
    """The 84 numbers of finger_step_load: placements, inertias, armature, gravity."""
    out = []
    for j in (1, 2, 3):
        placement = model.jointPlacements[j]
        out += placement.rotation.ravel().tolist() + placement.translation.tolist()
    for j in (1, 2, 3):
        out += _body_numbers(model.inertias[j])
    return (
        out
        + np.asarray(model.armature, float).tolist()
        + model.gravity.linear.tolist()
        + model.gravity.angular.tolist()
    )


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
        self.load_numbers(_numbers(model))
        return True

    def load_numbers(self, numbers) -> None:
        """Copy finger_step_load's 84 numbers in (_numbers)."""
        self._model[:] = numbers
        self._lib.finger_step_load(self._handle, self._model.ctypes.data)

    def set_constants(self, sqrt_s, inv_s4, h, substeps, passive, b, c, rest):
        arrays = [np.array(x, float) for x in (b, c, rest)]
        self._lib.finger_step_constants(
            self._handle,
            sqrt_s,
            inv_s4,
            h,
            int(substeps),
            int(bool(passive)),
            *(a.ctypes.data for a in arrays),
        )

    def step(self, q, v, tau):
        """(q, v) lists after one control step from q, v (sequences of 3) under tau (N m)."""
        buffer = self._buffer
        _STATE.pack_into(buffer, 0, q[0], q[1], q[2], v[0], v[1], v[2], tau[0], tau[1], tau[2])
        self._step(self._handle, self._address)
        q0, q1, q2, v0, v1, v2 = _OUT.unpack_from(buffer)
        return [q0, q1, q2], [v0, v1, v2]


def batch_for(model, n: int):
    """A NativeBatch of n fingers of `model`, or None (as chain_for)."""
    lib = library()
    if lib is None or not _is_finger_chain(model):
        return None
    return NativeBatch(lib, model, n)


class NativeBatch:
    """N fingers' control steps in one call (BatchedDynamics.step): finger_step for each finger
    with its own constants, on one chain shared by the fingers of the model it was made with,
    and on a chain of its own for a finger with bodies of its own (its own masses: set_bodies)."""

    def __init__(self, lib, model, n: int):
        self._lib, self.n = lib, int(n)
        self._shared = NativeChain(lib)
        self._shared.load(model)
        self._numbers = np.array(_numbers(model))
        self._own = {}  # finger -> its NativeChain, while it has bodies of its own
        self._chains = (_P * self.n)(*([self._shared._handle] * self.n))
        self._x = np.zeros((self.n, 9))  # q, v, tau in; q, v out
        self._k, self._bc = np.zeros((self.n, 3)), np.zeros((self.n, 6))
        self._substeps, self._rest = 1, np.zeros(3)

    def set_constants(self, k, substeps: int, rest) -> None:
        """Each finger's sqrt(s), 1/s^4 and substep in unit time (k, shape (n, 3)), the substeps
        and the passive torque's rest angles (3,): copied in, for every step until set again."""
        self._k[:] = k
        self._substeps, self._rest[:] = int(substeps), rest

    def set_bodies(self, i: int, inertias=None) -> None:
        """Finger i steps on the shared model with these three bodies' pin.Inertia (its own
        masses), or (None) on the shared model itself again."""
        i = int(i)
        if inertias is None:
            self._own.pop(i, None)
            self._chains[i] = self._shared._handle
            return
        numbers = self._numbers.copy()
        numbers[_BODIES_AT : _BODIES_AT + 39] = [x for body in inertias for x in _body_numbers(body)]
        chain = self._own.get(i) or NativeChain(self._lib)
        chain.load_numbers(numbers)
        self._own[i] = chain
        self._chains[i] = chain._handle

    def step(self, q, v, tau, b=None, c=None):
        """(q, v), each (n, 3), after one control step from q, v under tau (N m), each (n, 3);
        with the passive joints, b and c (n, 3) are the passive torque's factors (Scaling.passive)."""
        x, bc = self._x, self._bc
        x[:, 0:3], x[:, 3:6], x[:, 6:9] = q, v, tau
        passive = b is not None
        if passive:
            bc[:, 0:3], bc[:, 3:6] = b, c
        self._lib.finger_step_batch(
            self._chains,
            self.n,
            self._substeps,
            int(passive),
            self._k.ctypes.data,
            bc.ctypes.data,
            self._rest.ctypes.data,
            x.ctypes.data,
        )
        return x[:, 0:3].copy(), x[:, 3:6].copy()


if __name__ == "__main__":
    # `python -m finger_rl.sim.native_step`: build it now (make install does), load and check it, and
    # say where it is (exit 0 either way: without it the Python step runs, so an install goes on)
    build(quiet=True)
    print(f"finger_rl native step: {status()}")
