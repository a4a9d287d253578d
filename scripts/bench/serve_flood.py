"""`finger-rl serve` under a UDP flood: missed deadlines and the worst step, quiet and flooded.

Usage: python scripts/bench/serve_flood.py [--seconds 5] [--flood-seconds 3] [--flood-max 400000]
                                           [--controller computed-torque | --policy NAME|PATH] [--no-realtime]

Two runs of `finger-rl serve` of the same length, one after the other, through bench_serve's
machinery (a child process on a free port of 127.0.0.1, fed LibEMG datagrams at 50 Hz):

- quiet: the 50 Hz sender only;
- flood: the same sender and, from 1 s after the loop starts, LibEMG-shaped datagrams as fast as
  this process can send them, for at most --flood-seconds and --flood-max datagrams (the flood
  stops by itself; only to 127.0.0.1).

It prints, for each run, the share of missed deadlines (a step's work ending after the next
step's deadline), the worst step's work (from the step's start to its log row, the datagrams'
reading included) and the worst period, then the flooded run's figures as ratios to the quiet
run's. The machine's load goes with each run: on a shared machine, both figures move with it.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from bench_serve import machine_line, run_serve, selector_sender

FLOOD_START_S = 1.0
BATCH = 256  # flood datagrams between two looks at the clock


class FloodSender:
    """send(sock, port, t) for run_serve: the 50 Hz selector sender, and during the flood window
    bursts of LibEMG-shaped datagrams, each stamped with its own time.time()."""

    def __init__(self, rate_hz, flood_seconds, flood_max):
        self.regular = selector_sender(rate_hz)
        self.period, self.next_regular = 1.0 / rate_hz, 0.0
        self.window = (FLOOD_START_S, FLOOD_START_S + flood_seconds)
        self.flood_max, self.flooded = int(flood_max), 0

    def __call__(self, sock, port, t):
        if not (self.window[0] <= t < self.window[1] and self.flooded < self.flood_max):
            return self.regular(sock, port, t)
        sent = 0
        if t >= self.next_regular:  # the decoder's own datagrams go on during the flood
            self.next_regular = t + self.period
            ws = 0.5 + 0.5 * math.cos(2 * math.pi * t / 4.0)
            sent += self._send(sock, port, f"[{ws:.4f} {1 - ws:.4f}] {time.time():.6f}\n".encode())
        burst = 0
        for _ in range(min(BATCH, self.flood_max - self.flooded)):
            burst += self._send(sock, port, f"[0.5000 0.5000] {time.time():.6f}\n".encode())
        self.flooded += burst
        return sent + burst

    @staticmethod
    def _send(sock, port, data) -> int:
        try:
            sock.sendto(data, ("127.0.0.1", port))
        except OSError:  # the receiver's buffer full: the kernel refuses, the flood goes on
            return 0
        return 1


def figures(s: dict) -> dict:
    return {
        "missed fraction": s["missed_deadlines"] / max(s["steps"], 1),
        "worst step work (us)": s["work_us"]["max"],
        "p99 step work (us)": s["work_us"]["p99"],
        "worst period (us)": s["period_us"]["max"],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each run (default 5)")
    parser.add_argument(
        "--flood-seconds", type=float, default=3.0, help="the flood's length at most (default 3 s)"
    )
    parser.add_argument(
        "--flood-max", type=int, default=400_000, help="the flood's datagrams at most (default 400000)"
    )
    parser.add_argument(
        "--rate-hz", type=float, default=50.0, help="the decoder's datagrams per second (default 50)"
    )
    parser.add_argument("--controller", choices=("computed-torque",), default=None)
    parser.add_argument(
        "--policy", default="pretrained", help="the policy served (pretrained, specialist or a path)"
    )
    parser.add_argument("--backend", default="auto")
    parser.add_argument(
        "--no-realtime", action="store_true", help="pass --no-realtime to serve (no SCHED_FIFO)"
    )
    args = parser.parse_args(argv)
    if not 0 < args.flood_seconds <= 60 or not 0 < args.flood_max <= 10_000_000:
        parser.error("--flood-seconds is 0-60 and --flood-max 1-10000000 (the flood is bounded)")
    serve_args = {
        "controller": args.controller,
        "policy": args.policy,
        "backend": args.backend,
        "realtime": not args.no_realtime,
    }
    runs = {}
    for name, send in (
        ("quiet", selector_sender(args.rate_hz)),
        ("flood", FloodSender(args.rate_hz, args.flood_seconds, args.flood_max)),
    ):
        s, first, sent, before, after, load = run_serve(serve_args, send, args.seconds)
        if s is None:
            print(f"{name} run: {first}")
            return 1
        runs[name] = figures(s)
        flooded = f", {send.flooded} of them the flood's" if isinstance(send, FloodSender) else ""
        print(
            f"{name}: {s['controller']}, {s['steps']} steps; {sent} datagrams sent{flooded}; "
            f"realtime {first.split('(realtime ')[1].split(')')[0]}"
        )
        print(f"  {machine_line(before, after, load)}")
        flow = s.get("datagram_flow", "no flow counts (a serve without a bounded poll)")
        print(
            f"  datagrams {s['datagrams']['good']} good, {s['bad_datagrams']} bad; {flow}; "
            f"safe holds {s['safe_holds']}"
        )
    print("| figure | quiet | flood | flood / quiet |")
    print("|---|---|---|---|")
    for key in runs["quiet"]:
        quiet, flood = runs["quiet"][key], runs["flood"][key]
        ratio = f"{flood / quiet:.2f}" if quiet else ("1.00" if not flood else "inf (quiet: none)")
        fmt = (lambda x: f"{100 * x:.3f} %") if key == "missed fraction" else (lambda x: f"{x:.0f}")
        print(f"| {key} | {fmt(quiet)} | {fmt(flood)} | {ratio} |")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
