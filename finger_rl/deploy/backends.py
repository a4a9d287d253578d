"""The policy on the serve loop's fastest available path, as obs (obs_dim,) -> torque (3,) N m.

In order of preference (scripts/bench_cpolicy.py measures them):
  "c":     the C export, built here as a shared library with -O3 -march=native (falling back
           to the export's -O2 flags), called through ctypes on buffers bound once;
  "onnx":  the ONNX export in ONNX Runtime on one thread, through an IOBinding bound once;
  "torch": the actor itself (and a residual generalist's base), eager, under inference_mode, one thread.
Each computes the policy's whole torque from its input: for a residual generalist, the actor's
action plus its base (finger_rl.deploy.residual), clipped, x 0.1 N m.
"auto" takes the first that builds. Every backend is checked against the torch actor on
CHECK_N observations before the loop starts (1e-5 N m); a backend that disagrees is refused.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import weakref
from pathlib import Path

import numpy as np
import torch

from finger_rl.deploy import cbuild, cexport
from finger_rl.deploy import export as ex
from finger_rl.deploy import network as nw
from finger_rl.deploy.csource import SOURCE
from finger_rl.deploy.export_formats import INPUT_NAME, OUTPUT_NAME, onnx_session
from finger_rl.deploy.residual import GeneralistTorque
from finger_rl.errors import ExportError, FingerRLError
from finger_rl.io import first_line
from finger_rl.learn.policy import load_policy
from finger_rl.tasks.env_checks import TORQUE_SCALE
from finger_rl.toolchain import cache_root

BACKENDS = ("auto", "c", "onnx", "torch")
FAST_FLAGS = ("-std=c99", "-O3", "-march=native")
CHECK_N = 200
TOLERANCE_NM = 1e-5


class PolicyBackend:
    """`obs` is the input buffer (float32, the actor's width); call() returns the torque."""

    def __init__(self, name: str, obs: np.ndarray, call, keep=None, controller_library=None):
        self.name, self.obs, self.call = name, obs, call
        self._keep = keep  # temp folders, sessions: alive as long as the backend
        self.controller_library = (
            controller_library  # a generalist's C build: its whole step too (ccontroller.py)
        )

    def __call__(self, obs) -> np.ndarray:
        self.obs[:] = obs
        return np.asarray(self.call(), dtype=float).reshape(3)


def cache_dir() -> Path:
    """Where built C policies are kept between runs: the cpolicy folder of toolchain.cache_root()."""
    return cache_root() / "cpolicy"


def _cached_shared(src_dir: Path, flags) -> Path:
    """The shared library of the C in src_dir built with flags, reused when the same source was
    built before by the same compiler (the cache key hashes all three); built atomically."""

    key = hashlib.sha256(
        "\0".join([(src_dir / SOURCE).read_text(), *flags, *cbuild.find_compiler()]).encode()
    ).hexdigest()[:24]
    lib = cache_dir() / f"{key}.so"
    if lib.is_file():
        return lib
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=lib.parent) as build:
            os.replace(cbuild.build_shared(src_dir, build, flags), lib)
    except OSError:  # no writable cache: build beside the source
        return cbuild.build_shared(src_dir, src_dir, flags)
    return lib


def _c_backend(source, tmp: Path, policy):
    if cbuild.find_compiler() is None:
        raise ExportError("no C compiler")
    # checked below, as every backend
    result = cexport.export_c(source, tmp / "c", compile_check=False, policy=policy)
    flags = FAST_FLAGS
    try:
        lib = _cached_shared(tmp / "c", flags)
    except ExportError:  # a compiler without -march=native
        flags = cbuild.C_FLAGS
        lib = _cached_shared(tmp / "c", flags)
    c = cbuild.CPolicy(lib, result.network.obs_dim)
    return PolicyBackend(
        f"c (ctypes, {' '.join(flags[1:3])})",
        c.obs,
        c.step,
        c,
        lib if result.network.controller is not None else None,
    )


def _onnx_backend(source, tmp: Path, obs_dim: int, policy):
    result = ex.export_policy(source, "onnx", tmp / "policy.onnx", policy=policy)
    session = onnx_session(result.path, threads=1)
    binding = session.io_binding()
    inp, out = np.zeros((1, obs_dim), np.float32), np.zeros((1, 3), np.float32)
    binding.bind_input(INPUT_NAME, "cpu", 0, np.float32, inp.shape, inp.ctypes.data)
    binding.bind_output(OUTPUT_NAME, "cpu", 0, np.float32, out.shape, out.ctypes.data)

    def call():
        session.run_with_iobinding(binding)
        return out[0]

    return PolicyBackend("onnx (ONNX Runtime IOBinding)", inp[0], call, (session, binding, inp, out))


def _torch_backend(policy, obs_dim: int):

    torch.set_num_threads(1)
    obs = np.zeros(obs_dim, np.float32)
    tensor = torch.from_numpy(obs)

    # bound now: a generalist's control later puts this backend in policy.actor's place; a residual
    # generalist's torque is its actor's plus its base, as the exports compute it
    module = GeneralistTorque(policy.actor, TORQUE_SCALE).eval()

    def call():
        with torch.inference_mode():
            return module(tensor[None])[0].numpy()

    return PolicyBackend("torch (eager)", obs, call)


def hardware_library(policy, name: str, folder) -> tuple[Path | None, str]:
    """(the shared library of a HardwarePolicy's whole C step, or None for the Python policy; a
    note of what was skipped) for backend `name`: "c" builds it (ExportError without a compiler),
    "auto" builds it where a compiler is found and the policy's base has a C step, "torch" is the
    Python policy (its net in torch); a hardware policy has no ONNX export."""
    if name not in BACKENDS:
        raise FingerRLError(f"unknown backend {name!r}; use one of {', '.join(BACKENDS)}")
    if name == "onnx":
        raise FingerRLError("a hardware policy has no ONNX backend; use --backend c, torch or auto")
    if name == "torch" or (name == "auto" and cbuild.find_compiler() is None):
        return None, "c: no C compiler" if name == "auto" else ""
    if name == "auto" and not cexport.has_hardware_c(policy):
        return None, f"c: the {policy.base!r} base has no C step"
    src = Path(folder) / "c"
    cexport.export_hardware_c(policy, src, compile_check=False)  # checked by the caller
    try:
        return _cached_shared(src, FAST_FLAGS), ""
    except ExportError:  # a compiler without -march=native
        return _cached_shared(src, cbuild.C_FLAGS), ""


def make_backend(source, name: str = "auto"):
    """(backend, policy, note): the policy of `source` (loaded once) on backend `name`; note says
    what was skipped. A generalist's C backend also names the library of its whole step
    (backend.controller_library; torque_sources.generalist_control)."""

    if name not in BACKENDS:
        raise FingerRLError(f"unknown backend {name!r}; use one of {', '.join(BACKENDS)}")
    policy = load_policy(source)
    # a generalist's: over its own network input
    net = nw.read_actor(policy.actor, TORQUE_SCALE, nw.input_names(policy))
    obs_dim = net.obs_dim
    # the build folder lives as long as the backend that runs from it (removed quietly with it)
    tmp = Path(tempfile.mkdtemp(prefix="finger-rl-serve-"))
    order = ("c", "onnx", "torch") if name == "auto" else (name,)
    notes = []
    for candidate in order:
        try:
            if candidate == "c":
                backend = _c_backend(source, tmp, policy)
            elif candidate == "onnx":
                backend = _onnx_backend(source, tmp, obs_dim, policy)
            else:
                backend = _torch_backend(policy, obs_dim)
        except (FingerRLError, ImportError, OSError) as exc:
            if name != "auto":
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            notes.append(f"{candidate}: {first_line(exc, 100)}")
            continue
        weakref.finalize(backend, shutil.rmtree, tmp, True)
        obs = nw.check_observations(net, CHECK_N)
        want = nw.torch_torque(policy.actor, obs, TORQUE_SCALE)
        got = np.array([backend(o) for o in obs])
        diff = float(np.abs(got - want).max())
        if not diff <= TOLERANCE_NM:
            raise FingerRLError(
                f"the {backend.name} policy disagrees with torch by {diff:.3g} N m; not serving it"
            )
        return backend, policy, "; ".join(notes)
    shutil.rmtree(tmp, ignore_errors=True)
    raise FingerRLError("no policy backend could be built: " + "; ".join(notes))
