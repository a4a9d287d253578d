"""The sEMG selector over UDP: what an EMG decoder sends, parsed, checked and counted.

Two datagram formats are accepted, one selector (w_s, w_l) each:

- LibEMG's OnlineEMGRegressor (libemg 2.0.3, emg_predictor.py, OnlineEMGRegressor.write_output):
  `f"{str(predictions)} {str(time_stamp)}\\n"` in UTF-8, predictions the regressor's numpy
  output and time_stamp = time.time() of the sender, e.g. b"[0.3 0.7] 1765790000.123456\\n".
  A 2-output regressor (one output per path) gives the selector.
- Plain text "w_s,w_l", e.g. b"0.3,0.7" (no time stamp).

A datagram is bad, counted under its reason and otherwise ignored (the last good selector
holds), when it is: longer than MAX_DATAGRAM bytes (`truncated`: the kernel cut it, so what
arrived is not what was sent); not UTF-8 text of either form (`malformed`); not exactly two
weights (`wrong_count`); NaN or inf (`non_finite`); outside the simplex, i.e. a weight below
-SIMPLEX_TOLERANCE or a sum off 1 by more than SIMPLEX_TOLERANCE (`outside_simplex`; within
it, the weights are clipped at 0 and renormalised, since a regressor's outputs are only
approximately on the simplex); or, for LibEMG's, time-stamped more than max_age_s before its
arrival, or not after the previous good one (`stale`), or more than FUTURE_TOLERANCE_S after
its arrival (`future`). A bad datagram never moves the newest time stamp seen, so one stamped
in the future cannot make the real ones after it stale; a good one stamped up to
FUTURE_TOLERANCE_S ahead can, for at most that long. The age and future tests compare clocks of
sender and receiver, so they are meant for a sender on the same machine; max_age_s = 0 turns
both off (the stamps are then only compared with each other).

Each poll() reads at most MAX_PER_POLL datagrams, so a flood costs a control step a bounded
time: what is left waits in the socket's receive buffer for the next steps, and what does not
fit there is dropped by the kernel (counted in `flow["kernel_dropped"]` where Linux reports it,
SO_RXQ_OVFL). Of the good datagrams read in one poll only the newest is used; the others are
counted in `flow["superseded"]`, and the polls that stopped at the limit in `flow["capped_polls"]`.
scripts/bench/serve_flood.py measures the loop's missed deadlines under a flood against a quiet run.

Each datagram's arrival time is the kernel's receive time stamp (SO_TIMESTAMPNS, on the
CLOCK_REALTIME of time.time_ns()), so the loop can measure the time from arrival to the torque
that uses it; without it, the time it was read.
"""

from __future__ import annotations

import math
import re
import socket
import struct
import sys
import time
from collections import Counter

import numpy as np

from finger_rl.errors import OutputError

HOST = "127.0.0.1"  # only the loopback interface: a decoder on this machine
SIMPLEX_TOLERANCE = 0.01
MAX_AGE_S = 0.1
# a sender on this machine stamps before it sends, so its stamp is never after the arrival; the
# tolerance leaves room for a clock adjusted between the two, and bounds how long one stamp ahead
# of time can make the real datagrams after it stale
FUTURE_TOLERANCE_S = 0.02
REASONS = ("truncated", "malformed", "wrong_count", "non_finite", "outside_simplex", "stale", "future")
MAX_DATAGRAM = 2048
# one recvmsg and parse cost ~10 us in Python on a busy machine: 8 of them take ~0.1 ms of a
# flooded step's 1 ms, and still keep up with a decoder sending up to 8 datagrams per millisecond
MAX_PER_POLL = 8
_LIBEMG = re.compile(r"^\s*\[([^\[\]]*)\]\s+(\S+)\s*$")
_TIMESPEC = struct.Struct("qq")
_DROPS = struct.Struct("I")
# Linux's SO_RXQ_OVFL (socket.h): each datagram then carries the socket's count of datagrams
# dropped for a full receive buffer; Python's socket module does not name it
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)


class BadDatagram(ValueError):
    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise BadDatagram("malformed", f"{what} {text[:20]!r} is not a number") from None


def parse(data: bytes):
    """((w_s, w_l), sender time stamp or None) of one datagram, or BadDatagram(reason)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise BadDatagram("malformed", "not UTF-8 text") from None
    m = _LIBEMG.match(text)
    if m:
        fields, stamp = m.group(1).split(), _number(m.group(2), "time stamp")
    elif "," in text and "[" not in text:
        fields, stamp = [f.strip() for f in text.strip().split(",")], None
    else:
        raise BadDatagram("malformed", f"neither '[w_s w_l] time' nor 'w_s,w_l': {text[:40]!r}")
    weights = [_number(f, "weight") for f in fields]
    if len(weights) != 2:
        raise BadDatagram("wrong_count", f"{len(weights)} weights, expected 2 (w_s, w_l)")
    if not all(math.isfinite(w) for w in weights) or (stamp is not None and not math.isfinite(stamp)):
        raise BadDatagram("non_finite", "NaN or inf")
    return simplex(weights), stamp


def simplex(weights):
    """(w_s, w_l) on the simplex, or BadDatagram("outside_simplex")."""
    ws, wl = weights
    if min(ws, wl) < -SIMPLEX_TOLERANCE or abs(ws + wl - 1.0) > SIMPLEX_TOLERANCE:
        raise BadDatagram("outside_simplex", f"({ws:g}, {wl:g}) is not a mixture (weights >= 0 summing to 1)")
    ws, wl = max(ws, 0.0), max(wl, 0.0)
    return ws / (ws + wl), wl / (ws + wl)


class SelectorReceiver:
    """A non-blocking UDP socket on 127.0.0.1:port; poll() reads it once per control step."""

    def __init__(
        self, port: int, max_age_s: float = MAX_AGE_S, host: str = HOST, max_per_poll: int = MAX_PER_POLL
    ):
        self.max_age_s = float(max_age_s)
        self.max_per_poll = int(max_per_poll)
        self.counts = Counter({"good": 0, **{r: 0 for r in REASONS}})
        self.flow = Counter({"superseded": 0, "capped_polls": 0, "kernel_dropped": 0})
        self.last_stamp = -math.inf
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except OSError as exc:
            self.sock.close()

            raise OutputError(f"cannot bind UDP {host}:{port}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.kernel_stamps = _enable(self.sock, getattr(socket, "SO_TIMESTAMPNS", None))
        self.kernel_drops = _enable(self.sock, SO_RXQ_OVFL)
        self.ancillary = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_DROPS.size)
        self.with_recvmsg = hasattr(self.sock, "recvmsg")

    @property
    def bad(self) -> int:
        return sum(self.counts[r] for r in REASONS)

    def _receive(self):
        """(bytes or None if the datagram was longer than MAX_DATAGRAM, arrival time_ns) of one
        pending datagram, or None."""
        try:
            if not self.with_recvmsg:
                data, _ = self.sock.recvfrom(MAX_DATAGRAM + 1)  # one byte more shows a longer datagram
                return (data if len(data) <= MAX_DATAGRAM else None), time.time_ns()
            data, ancillary, flags, _ = self.sock.recvmsg(MAX_DATAGRAM, self.ancillary)
        except (BlockingIOError, InterruptedError):
            return None
        arrival_ns = None
        for level, kind, payload in ancillary:
            if level != socket.SOL_SOCKET:
                continue
            if self.kernel_stamps and kind == socket.SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(payload)
                arrival_ns = sec * 1_000_000_000 + nsec
            elif self.kernel_drops and kind == SO_RXQ_OVFL and len(payload) >= _DROPS.size:
                self.flow["kernel_dropped"] = _DROPS.unpack_from(payload)[0]  # the socket's running total
        return (None if flags & socket.MSG_TRUNC else data), arrival_ns or time.time_ns()

    def _check_stamp(self, stamp: float, arrival_ns: int):
        """BadDatagram unless a LibEMG time stamp is after the last good one and, with the age
        test on, neither older than max_age_s nor more than FUTURE_TOLERANCE_S ahead."""
        if self.max_age_s > 0:
            age = arrival_ns / 1e9 - stamp
            if age < -FUTURE_TOLERANCE_S:
                raise BadDatagram("future", f"time stamp {-age:.3g} s after its arrival")
            if age > self.max_age_s:
                raise BadDatagram("stale", f"time stamp {age * 1e3:.0f} ms old")
        if stamp <= self.last_stamp:
            raise BadDatagram("stale", "time stamp not after the previous good one")

    def poll(self):
        """The newest good selector among at most max_per_poll pending datagrams, as
        ((w_s, w_l), arrival time_ns), or None; every bad one is counted."""
        good = None
        for _ in range(self.max_per_poll):
            got = self._receive()
            if got is None:
                break
            data, arrival_ns = got
            try:
                if data is None:
                    raise BadDatagram("truncated", f"longer than {MAX_DATAGRAM} bytes")
                weights, stamp = parse(data)
                if stamp is not None:
                    self._check_stamp(stamp, arrival_ns)
                    self.last_stamp = stamp
            except BadDatagram as bad:
                self.counts[bad.reason] += 1
                continue
            self.counts["good"] += 1
            self.flow["superseded"] += good is not None
            good = (weights, arrival_ns)
        else:
            self.flow["capped_polls"] += 1
        return good

    def close(self):
        self.sock.close()


def _enable(sock, option) -> bool:
    """Turn a SOL_SOCKET flag on; False where the platform has not got it."""
    if option is None:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, option, 1)
    except OSError:
        return False
    return True


def libemg_message(predictions, stamp=None) -> bytes:
    """A datagram as OnlineEMGRegressor.write_output builds it (for tests and demo senders):
    str() of the numpy predictions, a space, str() of time.time()."""

    stamp = time.time() if stamp is None else stamp
    return bytes(f"{str(np.asarray(predictions).squeeze())} {str(stamp)}\n", "utf-8")
