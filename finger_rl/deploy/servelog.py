"""The serve loop's CSV log: written safely while the loop runs, read back, and replayed.

Rows go to FILE.csv.partial as the loop runs, written and flushed to the OS every FLUSH_ROWS
rows by a writer thread (so a crash leaves everything up to the last write there); at the end
the file is fsynced and renamed to FILE.csv in one step (os.replace), so FILE.csv is never
half-written.

`finger-rl replay --log FILE.csv --out replay.html [--cycle N]` turns one 1 s cycle of the log
into the rollout dict finger_rl.eval.replay.replay_html draws (the existing meshcat replay), the
cycle's selector being the one in force at its end.
"""

from __future__ import annotations

import csv
import os
import queue
import threading
from pathlib import Path

import numpy as np

from finger_rl.errors import FingerRLError, OutputError
from finger_rl.eval import replay
from finger_rl.io import atomic_write_text, check_writable_dir
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr

COLUMNS = (
    "t",
    "wall_s",
    "cycle",
    "t_cycle",
    "mode",
    "w_s",
    "w_l",
    "theta1",
    "theta2",
    "theta3",
    "theta_dot1",
    "theta_dot2",
    "theta_dot3",
    "tau1",
    "tau2",
    "tau3",
    "tip_x",
    "tip_y",
    "target_x",
    "target_y",
    "error_mm",
    "period_us",
    "work_us",
    "datagram_latency_us",
    "bad_datagrams",
)
FLUSH_ROWS = 500
# one row, preformatted: %-formatting a tuple is the cheapest per-step write in Python
_ROW = (
    ",".join(
        ["%.3f", "%.6f", "%d", "%.3f", "%s"]
        + ["%.6f"] * 2
        + ["%.9g"] * 6
        + ["%.9g"] * 3
        + ["%.9g"] * 4
        + ["%.4f", "%.1f", "%.1f", "%s", "%d"]
    )
    + "\n"
)


class LogWriter:
    """Rows are formatted in the loop and, FLUSH_ROWS at a time, joined into bytes there and
    handed to a writer thread that only calls os.write: a write that blocks (the disk busy with
    others' writeback) stalls that thread, not the control loop, and the thread holds the GIL
    for no more than a few statements (it would otherwise delay the loop whenever the OS
    preempts it while holding it)."""

    def __init__(self, path):
        self.path = Path(path)
        if self.path.is_dir():
            raise OutputError(f"--log {self.path} is a folder; give the CSV file to write")
        check_writable_dir(self.path.parent)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.fd = os.open(self.partial, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        self.rows, self.chunk = 0, [",".join(COLUMNS) + "\n"]
        self.queue = queue.SimpleQueue()
        self.thread = threading.Thread(target=self._drain, name="serve-log", daemon=True)
        self.thread.start()

    def _drain(self):
        while (data := self.queue.get()) is not None:
            view = memoryview(data)
            while view:
                view = view[os.write(self.fd, view) :]

    def write(self, values: tuple):
        self.chunk.append(_ROW % values)
        self.rows += 1
        if len(self.chunk) >= FLUSH_ROWS:
            self.queue.put("".join(self.chunk).encode())
            self.chunk = []

    def close(self) -> Path:
        self.queue.put("".join(self.chunk).encode())
        self.queue.put(None)
        self.thread.join()
        os.fsync(self.fd)
        os.close(self.fd)
        os.replace(self.partial, self.path)
        return self.path

    def discard(self):
        """Stop the writer and remove FILE.partial: for a loop that never started."""
        self.queue.put(None)
        self.thread.join()
        os.close(self.fd)
        self.partial.unlink(missing_ok=True)


def read_log(path) -> dict:
    """The log's columns as arrays (mode as strings); a FingerRLError for a file that is not one."""
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise FingerRLError(
                    f"{path} is not a finger-rl serve log (no columns {', '.join(missing[:4])})"
                )
            rows = list(reader)
    except OSError as exc:
        raise FingerRLError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not rows:
        raise FingerRLError(f"{path} holds no rows")
    out = {c: np.array([r[c] for r in rows]) for c in ("mode", "datagram_latency_us")}
    for c in COLUMNS:
        if c not in out:
            out[c] = np.array([float(r[c]) for r in rows])
    return out


def cycle_rollout(log: dict, cycle=None, scale: float = 1.0) -> dict:
    """One cycle of the log as a finger_rl.eval.evaluate.rollout-style dict: q, fingertip, steps,
    selector, scale, lengths, failure. cycle None: the last cycle of 1000 steps, else the longest."""

    cycles = log["cycle"].astype(int)
    numbers, counts = np.unique(cycles, return_counts=True)
    if cycle is None:
        moving = [
            n
            for n, c in zip(numbers, counts, strict=True)
            if np.count_nonzero((cycles == n) & (log["mode"] != "hold")) >= tr.EPISODE_STEPS
        ]
        cycle = moving[-1] if moving else int(numbers[np.argmax(counts)])
    rows = (cycles == cycle) & (log["mode"] != "hold")  # the motion; a safe hold pauses the cycle's clock
    if not rows.any():
        raise FingerRLError(
            f"the log has no motion in cycle {cycle} (cycles {numbers.min()}-{numbers.max()})"
        )
    q = np.stack([log[f"theta{i}"][rows] for i in (1, 2, 3)], axis=1)[: tr.EPISODE_STEPS]
    tip = np.stack([log["tip_x"][rows], log["tip_y"][rows]], axis=1)[: tr.EPISODE_STEPS]
    last = np.flatnonzero(rows)[min(rows.sum(), tr.EPISODE_STEPS) - 1]
    ws = float(np.clip(log["w_s"][last], 0.0, 1.0))
    selector = tr.selector_weights((ws, 1.0 - ws))  # the log's 6 decimals, back on the simplex exactly
    finger = fg.paper_finger(scale)
    return {
        "q": q,
        "fingertip": tip,
        "steps": len(q),
        "selector": selector,
        "scale": float(scale),
        "lengths": finger.lengths,
        "failure": len(q) < tr.EPISODE_STEPS,
        "cycle": int(cycle),
    }


def write_log_replay(log_path, out_path, cycle=None, scale: float = 1.0) -> Path:
    """A meshcat HTML replay (finger_rl.eval.replay) of one cycle of a serve log."""
    ro = cycle_rollout(read_log(log_path), cycle, scale)
    weights = tuple(float(w) for w in ro["selector"])
    page = replay.replay_html(
        {(weights, ro["scale"]): ro},
        [weights],
        [ro["scale"]],
        title=f"finger-rl serve log {Path(log_path).name}, cycle {ro['cycle']}",
    )
    return atomic_write_text(out_path, page)


def add_replay_arguments(parser):
    """`finger-rl replay --log FILE.csv [--cycle N]` (instead of a policy)."""
    parser.add_argument(
        "--log", type=Path, default=None, help="replay a `finger-rl serve` CSV log instead of a policy"
    )
    parser.add_argument(
        "--cycle", type=int, default=None, help="with --log: which 1 s cycle (default the last complete one)"
    )


def replay_log(args) -> int:
    path = write_log_replay(args.log, args.out, args.cycle, args.scale[0] if args.scale else 1.0)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB): cycle of {args.log}")
    return 0
