"""The two export formats, TorchScript and ONNX: the bytes of a file, and a numpy callable
loaded back from them (to check an export before it is written, and for tests, benchmarks and
tools). finger_rl.deploy.export builds the module to export and checks it; these only serialise and run.

TorchScript is traced, then frozen and optimised by torch.jit.optimize_for_inference (plain aten
ops, loadable by any torch). torch 2.13 marks torch.jit deprecated but supports it; the
deprecation warning is silenced here. ONNX uses torch.onnx.export with a dynamic batch axis:
the torch.export-based exporter when onnxscript is installed, else the TorchScript-based one.
The metadata is stored in the file: TorchScript's extra file META_FILE, ONNX's metadata_props.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import logging
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from finger_rl.errors import ExportError
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr

INPUT_NAME, OUTPUT_NAME = "observation", "torque"
META_FILE = "finger_rl.json"  # TorchScript extra file with the metadata
ONNX_OPSET = 18
INSTALL_HINT = "pip install .[export]"
CHECK_OBSERVATIONS = 512  # what an export is checked on
CHECK_SCALES = (0.9, 1.0, 1.1, 1.25)  # the 9th input of the check observations, for observe_scale policies


def onnx_exporter() -> str:
    """Which torch.onnx exporter export_policy uses here: "dynamo" if onnxscript is installed,
    else "torchscript"."""
    try:
        importlib.import_module("onnxscript")
    except ImportError:
        return "torchscript"
    return "dynamo"


def require(module: str, what: str):
    """The imported `module`, or an ExportError naming what needs it and how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ExportError(
            f"{what} needs the {module} package, which is not installed: {INSTALL_HINT}"
        ) from None


def torchscript_bytes(module, example, metadata) -> bytes:
    """`module` traced on `example`, frozen and optimised, as TorchScript bytes carrying `metadata`."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        # optimize_for_inference freezes the traced module and pre-transposes the Linear weights
        frozen = torch.jit.optimize_for_inference(torch.jit.trace(module, example))
        buffer = io.BytesIO()
        torch.jit.save(frozen, buffer, _extra_files={META_FILE: json.dumps(metadata)})
    return buffer.getvalue()


def torchscript_runner(data: bytes):
    """A numpy callable float32 rows -> numpy outputs for TorchScript bytes."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        module = torch.jit.load(io.BytesIO(data))

    def run(obs):
        with torch.inference_mode():
            return module(torch.from_numpy(np.ascontiguousarray(obs, np.float32))).numpy()

    return run


def onnx_bytes(module, example, metadata: dict, exporter: str) -> bytes:
    """`module` (any torch module taking one (N, inputs) float32 tensor) as a serialized,
    checked ONNX model with a dynamic batch axis, `metadata` stored as JSON model properties.
    export_policy uses it on FoldedTorquePolicy; scripts/bench_policy.py on TorquePolicy."""
    onnx = require("onnx", "ONNX export")
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings(), _quiet_torch_onnx():
        warnings.simplefilter("ignore")
        path = Path(tmp) / "policy.onnx"
        if exporter == "dynamo":
            program = torch.onnx.export(
                module,
                (example,),
                dynamo=True,
                input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME],
                dynamic_shapes=({0: torch.export.Dim("batch")},),
                opset_version=ONNX_OPSET,
                verbose=False,
            )
            program.save(path, external_data=False)
        else:
            torch.onnx.export(
                module,
                (example,),
                path,
                dynamo=False,
                input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME],
                dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
                opset_version=ONNX_OPSET,
            )
        model = onnx.load(path)
    onnx.helper.set_model_props(model, {key: json.dumps(value) for key, value in metadata.items()})
    onnx.checker.check_model(model)
    return model.SerializeToString()


@contextlib.contextmanager
def _quiet_torch_onnx():
    """The exporters print progress to stdout and log notes (e.g. about torchvision) to stderr."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        logger.setLevel(level)


def onnx_session(data, threads: int = 1):
    """An onnxruntime CPU session for ONNX bytes or a path, on `threads` intra- and inter-op threads."""
    ort = require("onnxruntime", "Running an ONNX export")
    if not isinstance(data, bytes):
        data = Path(data).read_bytes()
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = threads
    return ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])


def onnx_runner(data: bytes, threads: int = 1):
    """A numpy callable float32 rows -> numpy outputs for ONNX bytes, on onnx_session."""
    session = onnx_session(data, threads)

    def run(obs):
        return session.run(None, {INPUT_NAME: np.ascontiguousarray(obs, np.float32)})[0]

    return run


def load_exported(path, threads: int = 1):
    """A numpy callable (N, 8) float32 -> (N, 3) torque in N m for an exported file (TorchScript
    if it is a zip archive, else ONNX); for tests, benchmarks and tools."""
    data = Path(path).read_bytes()
    if _is_onnx(data):
        return onnx_runner(data, threads)
    return torchscript_runner(data)


def read_metadata(path) -> dict:
    """The metadata an export carries (source, config, algo, units ...)."""
    data = Path(path).read_bytes()
    if _is_onnx(data):
        onnx = require("onnx", "Reading an ONNX export")
        model = onnx.load_from_string(data)
        return {p.key: _json_or_text(p.value) for p in model.metadata_props}
    extra = {META_FILE: ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.load(io.BytesIO(data), _extra_files=extra)
    return json.loads(extra[META_FILE])


def _json_or_text(text):
    try:
        return json.loads(text)
    except ValueError:
        return text


def _is_onnx(data: bytes) -> bool:
    return not data.startswith(b"PK")  # TorchScript files are zip archives; ONNX is a protobuf


def check_observations(n: int = CHECK_OBSERVATIONS, seed: int = 0, with_scale: bool = False) -> np.ndarray:
    """Deterministic float32 observations: each named selector, angles over the joint range and
    a little beyond, velocities up to +-30 rad/s, and the rest state first; with_scale appends
    a finger-scale column cycling through CHECK_SCALES."""
    rng = np.random.default_rng(seed)
    names = ("sinusoidal", "linear", "M2575", "M5050", "M7525")
    weights = np.stack([tr.selector_weights(names[i % len(names)]) for i in range(n)])
    span = fg.JOINT_UPPER - fg.JOINT_LOWER
    q = rng.uniform(fg.JOINT_LOWER - 0.1 * span, fg.JOINT_UPPER + 0.1 * span, (n, 3))
    v = rng.uniform(-30.0, 30.0, (n, 3))
    q[0], v[0] = fg.REST, 0.0
    columns = [weights, q, v]
    if with_scale:
        columns.append(np.resize(np.array(CHECK_SCALES), n)[:, None])
    return np.concatenate(columns, axis=1).astype(np.float32)
