"""Latency and jitter of `finger-rl serve`: the period's distribution, missed deadlines, and the
time from a datagram's arrival to the torque that uses it, over one run (60 s by default).

Usage: python scripts/bench/bench_serve.py [--seconds 60] [--rate-hz 50] [--policy NAME|PATH]
                                     [--controller computed-torque] [--no-realtime] [--spin-us 1000]

It starts `finger-rl serve POLICY` (default pretrained, the generalist; or the reference) as a
child process on a free port, and sends it LibEMG OnlineEMGRegressor datagrams
(selector_link.libemg_message) at --rate-hz, the selector sweeping sinusoidal -> linear and back
every 4 s. The figures come from the serve's own summary (FILE.summary.json): periods between
step starts (time.perf_counter_ns), deadlines missed (a step's work ending after the next step's
deadline), and arrival -> torque (the kernel's SO_TIMESTAMPNS receive stamp to time.time_ns()
after the torque is computed). Each is printed beside its goal as a ratio, with the
CPU steal, busy share and load average seen in /proc/stat and /proc/loadavg during the run: the
machine may be shared, and every figure depends on it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from finger_rl.deploy.selector_link import libemg_message

GOALS = {"p99 period (us)": 1100.0, "missed deadlines (%)": 0.1, "p99 datagram to torque (us)": 2000.0}


def cpu_stat():
    """(steal, idle + iowait, total) jiffies over all CPUs."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return fields[7], fields[3] + fields[4], sum(fields[:8])


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve_command(
    port, log, seconds, controller=None, policy="pretrained", backend="auto", realtime=True, spin_us=None
):
    """`python -m finger_rl.cli.app serve ...` serving a policy (or the reference) on 127.0.0.1:port."""
    what = ["--controller", controller] if controller else [policy, "--backend", backend]
    return (
        [
            sys.executable,
            "-m",
            "finger_rl.cli.app",
            "serve",
            *what,
            "--udp-port",
            str(port),
            "--seconds",
            str(seconds),
            "--log",
            str(log),
            "--quiet",
        ]
        + ([] if realtime else ["--no-realtime"])
        + ([] if spin_us is None else ["--spin-us", str(spin_us)])
    )


def selector_sender(rate_hz):
    """send(sock, port, t) -> datagrams sent: one LibEMG datagram, the selector sweeping sinusoidal ->
    linear and back every 4 s; then sleeps 1 / rate_hz."""

    def send(sock, port, t):
        ws = 0.5 + 0.5 * math.cos(2 * math.pi * t / 4.0)
        try:
            sock.sendto(libemg_message([ws, 1.0 - ws]), ("127.0.0.1", port))
        except OSError:
            return 0
        finally:
            time.sleep(1.0 / rate_hz)
        return 1

    return send


def run_serve(serve_args: dict, send, seconds: float):
    """Run `finger-rl serve` as a child for `seconds`, calling send(sock, port, t) (t: seconds since
    the loop started) until it exits. Returns (summary, its "serving" line, sent, CPU stats before
    and after, load average), or (None, the error text, ...) if it failed."""
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="bench-serve-") as tmp:
        log = Path(tmp) / "serve.csv"
        child = subprocess.Popen(
            serve_command(port, log, seconds, **serve_args),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        first = child.stdout.readline()  # "serving ..." once the loop is about to start
        if not first.startswith("serving"):
            child.kill()
            return None, f"serve did not start: {first}{child.stderr.read()}", 0, None, None, None
        before, t0 = cpu_stat(), time.monotonic()
        sent = 0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            while child.poll() is None:
                sent += send(sock, port, time.monotonic() - t0)
        after, load = cpu_stat(), os.getloadavg()
        out, err = child.communicate()
        if child.returncode != 0:
            return None, f"serve exited {child.returncode}: {err.strip()[-300:]}", sent, before, after, load
        return json.loads((Path(tmp) / "serve.summary.json").read_text()), first, sent, before, after, load


def machine_line(before, after, load) -> str:
    """The CPU steal, busy share and load average between two cpu_stat() readings."""
    steal = 100 * (after[0] - before[0]) / max(after[2] - before[2], 1)
    busy = 100 * (1 - (after[1] - before[1]) / max(after[2] - before[2], 1))
    return (
        f"machine during the run: CPU steal {steal:.1f} %, all CPUs busy {busy:.0f} %, "
        f"load average {load[0]:.2f} (1 min) on {os.cpu_count()} CPUs"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--rate-hz", type=float, default=50.0, help="datagrams per second (default 50, one per 20 ms)"
    )
    parser.add_argument("--controller", choices=("computed-torque",), default=None)
    parser.add_argument("--backend", default="auto")
    parser.add_argument(
        "--policy",
        default="pretrained",
        help="the policy served: a shipped name (pretrained, specialist) or a path",
    )
    parser.add_argument(
        "--no-realtime", action="store_true", help="pass --no-realtime to serve (no SCHED_FIFO)"
    )
    parser.add_argument(
        "--spin-us",
        type=float,
        default=None,
        help="pass --spin-us to serve (1000: busy-wait the whole period)",
    )
    args = parser.parse_args(argv)
    serve_args = {
        "controller": args.controller,
        "policy": args.policy,
        "backend": args.backend,
        "realtime": not args.no_realtime,
        "spin_us": args.spin_us,
    }
    s, first, sent, before, after, load = run_serve(serve_args, selector_sender(args.rate_hz), args.seconds)
    if s is None:
        print(first)
        return 1
    print(
        f"finger-rl serve, {s['controller']}, {s['steps']} steps; {sent} LibEMG datagrams "
        f"sent at {args.rate_hz:g} Hz; realtime {first.split('(realtime ')[1].split(')')[0]}"
    )
    print(machine_line(before, after, load))
    p, lat = (
        s["period_us"],
        s["datagram_to_torque_us"] or {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0},
    )
    print("| figure | p50 | p99 | max |")
    print("|---|---|---|---|")
    print(f"| period (us) | {p['p50']:.0f} | {p['p99']:.0f} | {p['max']:.0f} |")
    print(
        f"| datagram arrival to torque (us), {lat['n']} datagrams "
        f"| {lat['p50']:.0f} | {lat['p99']:.0f} | {lat['max']:.0f} |"
    )
    w, late = s["work_us"], s["wake_late_us"]
    print(f"| step work (us) | {w['p50']:.0f} | {w['p99']:.0f} | {w['max']:.0f} |")
    print(f"| wake-up after the deadline (us) | {late['p50']:.0f} | {late['p99']:.0f} | {late['max']:.0f} |")
    print(
        f"missed deadlines: {s['missed_deadlines']} of {s['steps']} "
        f"({s['missed_pct']:.3f} %), schedule restarts {s['reanchors']}"
    )
    measured = {
        "p99 period (us)": p["p99"],
        "missed deadlines (%)": s["missed_pct"],
        "p99 datagram to torque (us)": lat["p99"],
    }
    for name, goal in GOALS.items():
        print(
            f"{name}: {measured[name]:.3g} / goal {goal:g} = {measured[name] / goal:.2f} "
            f"({'met' if measured[name] <= goal else 'NOT met'})"
        )
    print(f"datagrams: {s['datagrams']}; safe holds {s['safe_holds']}")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
