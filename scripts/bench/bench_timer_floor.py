"""The machine's own floor for a 1 kHz loop: what any control loop here can reach, measured by a
C program that does no work at all, beside `finger-rl serve` in the same run.

Usage: python scripts/bench/bench_timer_floor.py [--seconds 60] [--serve [--policy NAME]]

The C loop (compiled with the project's `cc`, as the C policy export is) runs under SCHED_FIFO
(when the kernel grants it) with its memory locked. Each millisecond it sleeps with
clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) to the next deadline, then reads the clock. A
wake-up later than one period after its deadline is a missed deadline, exactly as serve counts
one (its step's work ends after the next deadline), with zero work. The CPU steal seen in
/proc/stat during the run (time the hypervisor ran something else on this VM's vCPUs) and the
load average are printed beside it.

(A busy-waiting probe would not measure the machine here: under SCHED_FIFO the kernel's RT
throttling, sched_rt_runtime_us = 950000 of 1000000, takes 50 ms of every second away from it.)

With --serve it then runs scripts/bench/bench_serve.py for the same length, so the serve loop's
missed-deadline share is printed as a ratio to this floor (measured minutes apart on the same
machine: the floor moves with the host's load, so compare within one run).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from bench_serve import cpu_stat

from finger_rl.deploy.cbuild import find_compiler

PERIOD_NS = 1_000_000
C_SOURCE = r"""
#define _GNU_SOURCE
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/mman.h>
#include <time.h>

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

/* argv: periods, period_ns; prints each wake-up's lateness after its deadline (ns), one a line. */
int main(int argc, char **argv) {
    if (argc != 3) return 2;
    long long n = atoll(argv[1]), period = atoll(argv[2]);
    struct sched_param sp = {.sched_priority = 80};
    int rt = sched_setscheduler(0, SCHED_FIFO, &sp) == 0;
    int locked = mlockall(MCL_CURRENT | MCL_FUTURE) == 0;
    fprintf(stderr, "realtime %s, memory %s\n", rt ? "SCHED_FIFO" : "not granted", locked ? "locked" : "not locked");
    long long *late = malloc(sizeof(long long) * (size_t)n);
    if (late == NULL) return 1;
    long long deadline = now_ns();
    struct timespec next;
    for (long long k = 0; k < n; k++) {
        deadline += period;
        next.tv_sec = deadline / 1000000000LL;
        next.tv_nsec = deadline % 1000000000LL;
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        late[k] = now_ns() - deadline;
    }
    for (long long k = 0; k < n; k++) printf("%lld\n", late[k]);
    return 0;
}
"""  # noqa: E501 (C source, emitted line for line)


def build(tmp: Path) -> Path:
    cc = find_compiler()
    if cc is None:
        sys.exit("no C compiler: set $CC or put `cc` on PATH")
    src, exe = tmp / "timer_floor.c", tmp / "timer_floor"
    src.write_text(C_SOURCE)
    subprocess.run([*cc, "-O2", "-std=c99", "-o", str(exe), str(src)], check=True)
    return exe


def run(exe: Path, seconds: float):
    """(how it ran, periods, each wake-up's lateness in ns, steal % of all CPU time, load average)."""
    periods = int(seconds * 1e9 / PERIOD_NS)
    before = cpu_stat()
    done = subprocess.run(
        [str(exe), str(periods), str(PERIOD_NS)], capture_output=True, text=True, check=True
    )
    after = cpu_stat()
    late = np.array([int(x) for x in done.stdout.split()], dtype=np.int64)
    steal = 100 * (after[0] - before[0]) / max(after[2] - before[2], 1)
    return done.stderr.strip(), periods, late, steal, os.getloadavg()[0]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--serve", action="store_true", help="then run scripts/bench/bench_serve.py for as long, and compare"
    )
    parser.add_argument(
        "--policy",
        default="pretrained",
        help="the policy bench_serve serves (pretrained, specialist or a path)",
    )
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="timer-floor-") as tmp:
        exe = build(Path(tmp))
        how, periods, late, steal, load = run(exe, args.seconds)
        missed = int((late > PERIOD_NS).sum())
        p50, p99, worst = np.percentile(late, 50) / 1e3, np.percentile(late, 99) / 1e3, late.max() / 1e3
        print(f"C 1 kHz sleep loop, no work, {periods} periods ({how}):")
        print(f"  wake-up after the deadline (us): p50 {p50:.0f}, p99 {p99:.0f}, max {worst:.0f}")
        print(
            f"  missed deadlines (woke more than one period late): {missed} ({100 * missed / periods:.3f} %)"
        )
        print(
            f"  machine during the run: CPU steal {steal:.2f} % "
            f"of all CPU time, load average {load:.2f} (1 min) "
            f"on {os.cpu_count()} CPUs"
        )
    if args.serve:
        print("\nfinger-rl serve, same length, right after:", flush=True)
        bench = Path(__file__).with_name("bench_serve.py")
        done = subprocess.run(
            [sys.executable, str(bench), "--seconds", str(args.seconds), "--policy", args.policy],
            capture_output=True,
            text=True,
        )
        print(done.stdout, end="")
        for line in done.stdout.splitlines():
            if line.startswith("missed deadlines:"):
                pct = float(line.split("(")[1].split("%")[0])
                floor = 100 * missed / periods
                ratio = f"{pct / floor:.2f}x the C floor" if floor > 0 else "the C floor missed none"
                print(f"serve's missed share {pct:.3f} % against the C no-work floor {floor:.3f} %: {ratio}")
        return done.returncode
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
