"""Each benchmark's results file: the table it printed, with the command, the machine and the date.

    if __name__ == "__main__":
        with record.recorded(__file__):
            sys.exit(main())

A run that ends normally writes everything it printed on stdout to results/bench/NAME.txt
(NAME: the script's name without .py), atomically, under three header lines: the command, the
machine (CPU model, logical CPUs, OS, Python, torch) and the date. A failed run writes nothing
and leaves the previous file. The docs (docs/benchmarks.md) quote these files, so a figure in
the docs always says which script printed it, on what, and when.
"""

from __future__ import annotations

import contextlib
import datetime
import io
import os
import platform
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[2] / "results" / "bench"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    try:
        import torch

        torch_version = f", torch {torch.__version__}"
    except ImportError:
        torch_version = ""
    return (
        f"{cpu_model()}, {os.cpu_count()} logical CPUs, {platform.system()} {platform.machine()}, "
        f"Python {platform.python_version()}{torch_version}"
    )


def header(script, argv) -> str:
    command = " ".join(["python", f"scripts/bench/{Path(script).name}", *argv])
    return f"# {command}\n# machine: {machine()}\n# date: {datetime.date.today().isoformat()}\n\n"


def write(script, text: str, argv=None, name=None) -> Path:
    """Write results/bench/NAME.txt atomically (a temporary file renamed into place); NAME is the
    script's stem unless `name` is given (a script that writes one file per mode)."""
    from finger_rl.io import atomic_write_text

    path = RESULTS / f"{name or Path(script).stem}.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, header(script, sys.argv[1:] if argv is None else argv) + text)
    return path


class _Tee(io.TextIOBase):
    def __init__(self, *streams):
        self.streams = streams

    def write(self, text):
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self):
        for s in self.streams:
            s.flush()


@contextlib.contextmanager
def recorded(script, name=None):
    """Copy stdout into a buffer while the block runs; write the results file (NAME: `name`, or the
    script's stem) if it ends well."""
    captured = io.StringIO()
    stdout = sys.stdout
    sys.stdout = _Tee(stdout, captured)
    ok = False
    try:
        yield
        ok = True
    except SystemExit as exc:
        ok = exc.code in (None, 0)
        raise
    finally:
        sys.stdout = stdout
        if ok and captured.getvalue().strip():
            print(f"wrote {write(script, captured.getvalue(), name=name)}", file=sys.stderr)
