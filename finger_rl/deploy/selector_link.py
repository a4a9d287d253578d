"""The sEMG selector over UDP: what an EMG decoder sends, parsed, checked and counted.

Two datagram formats are accepted, one selector (w_s, w_l) each:

- LibEMG's OnlineEMGRegressor (libemg 2.0.3, emg_predictor.py, OnlineEMGRegressor.write_output):
  `f"{str(predictions)} {str(time_stamp)}\\n"` in UTF-8, predictions the regressor's numpy
  output and time_stamp = time.time() of the sender, e.g. b"[0.3 0.7] 1765790000.123456\\n".
  A 2-output regressor (one output per path) gives the selector.
- Plain text "w_s,w_l", e.g. b"0.3,0.7" (no time stamp).

A datagram is bad, counted under its reason and otherwise ignored (the last good selector
holds), when it is: not UTF-8 text of either form (`malformed`); not exactly two weights
(`wrong_count`); NaN or inf (`non_finite`); outside the simplex, i.e. a weight below
-SIMPLEX_TOLERANCE or a sum off 1 by more than SIMPLEX_TOLERANCE (`outside_simplex`; within
it, the weights are clipped at 0 and renormalised, since a regressor's outputs are only
approximately on the simplex); or, for LibEMG's, time-stamped more than max_age_s before its
arrival, or not after the previous good one (`stale`). The age test compares clocks of sender
and receiver, so it is meant for a sender on the same machine; max_age_s = 0 turns it off.

Each datagram's arrival time is the kernel's receive time stamp (SO_TIMESTAMPNS, on the
CLOCK_REALTIME of time.time_ns()), so the loop can measure the time from arrival to the torque
that uses it; without it, the time it was read.
"""

from __future__ import annotations

import math
import re
import socket
import struct
import time
from collections import Counter

import numpy as np

from finger_rl.errors import OutputError

HOST = "127.0.0.1"  # only the loopback interface: a decoder on this machine
SIMPLEX_TOLERANCE = 0.01
MAX_AGE_S = 0.1
REASONS = ("malformed", "wrong_count", "non_finite", "outside_simplex", "stale")
MAX_DATAGRAM = 2048
_LIBEMG = re.compile(r"^\s*\[([^\[\]]*)\]\s+(\S+)\s*$")
_TIMESPEC = struct.Struct("qq")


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
    """A non-blocking UDP socket on 127.0.0.1:port; poll() drains it once per control step."""

    def __init__(self, port: int, max_age_s: float = MAX_AGE_S, host: str = HOST):
        self.max_age_s = float(max_age_s)
        self.counts = Counter({"good": 0, **{r: 0 for r in REASONS}})
        self.last_stamp = -math.inf
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except OSError as exc:
            self.sock.close()

            raise OutputError(f"cannot bind UDP {host}:{port}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.kernel_stamps = hasattr(socket, "SO_TIMESTAMPNS")
        if self.kernel_stamps:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_TIMESTAMPNS, 1)

    @property
    def bad(self) -> int:
        return sum(self.counts[r] for r in REASONS)

    def _receive(self):
        """(bytes, arrival time_ns) of one pending datagram, or None."""
        try:
            if self.kernel_stamps:
                data, ancillary, _, _ = self.sock.recvmsg(MAX_DATAGRAM, socket.CMSG_SPACE(_TIMESPEC.size))
                for level, kind, payload in ancillary:
                    if (
                        level == socket.SOL_SOCKET
                        and kind == socket.SO_TIMESTAMPNS
                        and len(payload) >= _TIMESPEC.size
                    ):
                        sec, nsec = _TIMESPEC.unpack_from(payload)
                        return data, sec * 1_000_000_000 + nsec
                return data, time.time_ns()
            data, _ = self.sock.recvfrom(MAX_DATAGRAM)
            return data, time.time_ns()
        except (BlockingIOError, InterruptedError):
            return None

    def poll(self):
        """The last good selector among the pending datagrams, as ((w_s, w_l), arrival time_ns),
        or None; every bad one is counted."""
        good = None
        while (got := self._receive()) is not None:
            data, arrival_ns = got
            try:
                weights, stamp = parse(data)
                if stamp is not None:
                    age = arrival_ns / 1e9 - stamp
                    if stamp <= self.last_stamp or (self.max_age_s > 0 and age > self.max_age_s):
                        raise BadDatagram(
                            "stale", f"time stamp {age * 1e3:.0f} ms old or not after the previous one"
                        )
                    self.last_stamp = stamp
            except BadDatagram as bad:
                self.counts[bad.reason] += 1
                continue
            self.counts["good"] += 1
            good = (weights, arrival_ns)
        return good

    def close(self):
        self.sock.close()


def libemg_message(predictions, stamp=None) -> bytes:
    """A datagram as OnlineEMGRegressor.write_output builds it (for tests and demo senders):
    str() of the numpy predictions, a space, str() of time.time()."""

    stamp = time.time() if stamp is None else stamp
    return bytes(f"{str(np.asarray(predictions).squeeze())} {str(stamp)}\n", "utf-8")
