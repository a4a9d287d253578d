"""Atomic file writes: write beside the target, fsync, then os.replace, so a crash or a full
disk never leaves a half-written checkpoint or result in place of a good one."""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

from finger_rl.errors import CheckpointError, OutputError


def _umask_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _temporary(path: Path, write) -> str:
    """write(fh) to a temporary file beside path, flushed and fsynced, with the usual permissions."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _umask_mode())  # mkstemp makes 0600; give the file the usual permissions
    except BaseException as exc:
        _unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
    return tmp


def _unlink(tmp):
    try:
        os.unlink(tmp)
    except OSError:
        pass


def _atomic(path, write):
    return atomic_write_all({Path(path): write})[0]


def atomic_write_all(writes: dict) -> list:
    """{path: write(fh)}: every file written to a temporary beside its target first, then all
    renamed into place back to back, so a failure while writing leaves every old file as it was
    (and none of the new ones); the paths."""
    temporaries = {}
    try:
        for path, write in writes.items():
            temporaries[Path(path)] = _temporary(Path(path), write)
        for path, tmp in list(temporaries.items()):
            try:
                os.replace(tmp, path)
            except OSError as exc:
                raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
            del temporaries[path]
    finally:
        for tmp in temporaries.values():
            _unlink(tmp)
    return [Path(p) for p in writes]


def atomic_write_texts(texts: dict) -> list:
    """{path: text}, written as atomic_write_all does: all appear together; the paths."""
    return atomic_write_all({path: _writer(text.encode()) for path, text in texts.items()})


def _writer(data: bytes):
    return lambda fh: fh.write(data)


def atomic_write_bytes(path, data: bytes):
    return _atomic(path, _writer(data))


def atomic_write_text(path, text: str):
    return atomic_write_bytes(path, text.encode())


def atomic_torch_save(path, obj):
    # torch takes seconds to import: only where it is used
    import torch

    return _atomic(path, lambda fh: torch.save(obj, fh))


def check_writable_dir(path) -> Path:
    """Create the folder if needed, or OutputError naming why it cannot be written."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, prefix=".probe-")
        probe.close()
    except OSError as exc:
        raise OutputError(f"cannot write to {path}: {exc.strerror or exc}") from None
    return path


# -- checkpoints and policies that load without executing code ---------------------------------------
# Files are written by torch.save holding only dicts, lists, tuples, str, numbers, None and
# tensors; numpy arrays go in as {"__ndarray__": tensor} and come back as arrays. They are read
# with torch.load(weights_only=True), whose unpickler builds only those types and refuses every
# other global (a pickle that would run code gets a one-line CheckpointError, and runs nothing).
# Files written before this held numpy arrays in numpy's own pickle form; the few numpy globals
# that rebuild a plain array are allowed for them (LEGACY_NUMPY), nothing else.
NDARRAY = "__ndarray__"


def pack(obj):
    """obj with every numpy array as {NDARRAY: tensor} and numpy scalars as Python numbers."""
    import numpy as np
    import torch

    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError("object arrays cannot be saved safely")
        return {NDARRAY: torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: pack(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(pack(v) for v in obj)
    return obj


def unpack(obj):
    """The inverse of pack."""
    if isinstance(obj, dict):
        if set(obj) == {NDARRAY}:
            return obj[NDARRAY].numpy()
        return {k: unpack(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(unpack(v) for v in obj)
    return obj


def atomic_safe_save(path, obj):
    """torch.save of pack(obj), atomically: a file load_safe reads back without running code."""
    return atomic_torch_save(path, pack(obj))


def _legacy_numpy_globals():
    import numpy as np

    try:
        multiarray = np._core.multiarray
    except AttributeError:  # numpy < 2
        multiarray = np.core.multiarray
    # plain numbers only
    dtypes = [type(np.dtype(t)) for t in (np.float64, np.float32, np.int64, np.int32, np.uint8, np.bool_)]
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype, bytes] + dtypes


def exported_kind(path) -> str | None:
    """'TorchScript' or 'ONNX' if the file is a `finger-rl export` output, else None."""
    import zipfile

    path = Path(path)
    if zipfile.is_zipfile(path):
        try:
            names = zipfile.ZipFile(path).namelist()
        except (zipfile.BadZipFile, OSError):
            return None
        return (
            "TorchScript" if any("/code/" in n or n.endswith("extra/finger_rl.json") for n in names) else None
        )
    with open(path, "rb") as fh:
        head = fh.read(2)
    return (
        "ONNX" if head[:1] == b"\x08" else None
    )  # ONNX's ModelProto starts with ir_version (field 1, varint)


# torch names the global its weights_only unpickler refuses as "GLOBAL module.name" ("Unsupported
# global: GLOBAL x" before 2.6, "Trying to load unsupported GLOBAL x whose module ..." since)
_REFUSED_GLOBAL = re.compile(r"\bGLOBAL ([A-Za-z_][\w.]*)")


def load_safe(path, what="checkpoint") -> object:
    """A file written by atomic_safe_save (or by finger_rl before it), unpacked, or a one-line
    CheckpointError. Never executes code from the file."""
    import pickle

    # torch takes seconds to import: only where it is used
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no {what} at {path}")
    kind = exported_kind(path)
    if kind:
        raise CheckpointError(
            f"{path} is an exported {kind} policy (for controllers, "
            "not for finger-rl); give the run directory or "
            f"checkpoint it was exported from, or read it with finger_rl.deploy.export.load_exported"
        )
    try:
        with torch.serialization.safe_globals(_legacy_numpy_globals()):
            data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = str(exc)
        refused = _REFUSED_GLOBAL.search(text)
        if refused:
            name = refused.group(1).rstrip(".")
            raise CheckpointError(
                f"{path} is not a finger_rl {what}: loading it "
                f"would call {name}, which finger_rl never saves "
                f"and will not run"
            ) from None
        first = first_line(text)
        raise CheckpointError(f"{path} is not a readable {what} (UnpicklingError: {first})") from None
    except Exception as exc:  # torch raises many types for a truncated or foreign file
        first = first_line(exc)
        raise CheckpointError(f"{path} is not a readable {what} ({type(exc).__name__}: {first})") from None
    return unpack(data)


def first_line(text, limit: int = 120) -> str:
    """The first line of an error's text, cut to `limit` characters ("" for an empty text): what a
    one-line error quotes of the exception underneath."""
    text = str(text).strip()
    return text.splitlines()[0][:limit] if text else ""


def strict_json(obj, **kwargs) -> str:
    """JSON that strict parsers accept: NaN and infinities become null, numpy values plain."""
    import math

    import numpy as np

    def clean(x):
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, np.generic):
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            return None
        return x

    return json.dumps(clean(obj), allow_nan=False, **kwargs)
