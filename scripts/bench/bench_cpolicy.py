"""Benchmark: one call of the exported C policy against ONNX Runtime, in the same run.

Usage: python scripts/bench/bench_cpolicy.py [specialist|RUN_DIR|CHECKPOINT] [--calls N] [--repeats R]
       [--rollouts]

Each backend gets the same one observation and returns the (3,) torque in N m:
  - C via ctypes: `finger-rl export --format c` built as a shared library in a temp folder
    (cc -O2, the export's flags; and -O3 -march=native, what serve builds), called through
    CPolicy.step() on buffers bound once, as the serve loop calls it; float32 and int8 weights;
  - C timing loop: the same -O2 build timed in C (clock_gettime around N calls), no Python;
  - ONNX Runtime through an IOBinding bound once (scripts/bench/bench_policy.py's bound_session), on
    one thread, the `--format onnx` export.
Figures: median over R repeats of N calls after a warm-up, the backends taking turns within
each repeat, with the ratio C / ONNX Runtime
(goal: <= 2), and the CPU steal seen in /proc/stat during the runs. --rollouts
also runs the closed loop (finger_rl.eval.evaluate.rollout, scale 1) on the arrays the C holds,
float32 and int8, and prints their waypoint errors beside each other.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_policy import bound_session, cpu_times  # noqa: E402

from finger_rl.deploy import cbuild, cexport  # noqa: E402
from finger_rl.deploy import export as ex  # noqa: E402
from finger_rl.deploy import network as nw  # noqa: E402
from finger_rl.deploy.csource import HEADER, SOURCE  # noqa: E402
from finger_rl.deploy.export_formats import load_exported, onnx_session

GOAL_RATIO = 2.0
FAST_FLAGS = ("-std=c99", "-O3", "-march=native", "-Wall")
C_LOOP = f"""#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "{HEADER}"
int main(int argc, char **argv)
{{
    long n = argc > 1 ? atol(argv[1]) : 10000, i;
    float obs[FINGER_POLICY_OBS_DIM], torque[3], sink = 0.0f;
    struct timespec t0, t1;
    for (i = 0; i < FINGER_POLICY_OBS_DIM; ++i) obs[i] = (float)atof(argv[2 + i]);
    for (i = 0; i < n / 10; ++i) finger_policy(obs, torque);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n; ++i) {{ obs[0] += 0.0f * torque[0]; finger_policy(obs, torque); sink += torque[0]; }}
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("%.4f %g\\n", ((t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec)) / n / 1e3, sink);
    return 0;
}}
"""


def time_interleaved(rows, obs, calls: int, repeats: int) -> dict:
    """{name: (median, best) us per call}: each repeat times every backend in turn, so a change
    in the machine's load hits all of them alike and the ratios stay comparable."""
    for _, fn in rows:
        for _ in range(calls // 10):
            fn(obs)
    per_call = {name: [] for name, _ in rows}
    for _ in range(repeats):
        for name, fn in rows:
            start = time.perf_counter()
            for _ in range(calls):
                fn(obs)
            per_call[name].append((time.perf_counter() - start) / calls * 1e6)
    return {name: (statistics.median(v), min(v)) for name, v in per_call.items()}


def c_loop_us(src_dir: Path, build: Path, obs, calls: int, repeats: int) -> float:
    (build / "loop.c").write_text(C_LOOP)
    exe = build / "loop"
    cc = cbuild.find_compiler()
    subprocess.run(
        [
            *cc,
            *cbuild.C_FLAGS,
            "-I",
            str(src_dir),
            str(build / "loop.c"),
            str(src_dir / SOURCE),
            "-o",
            str(exe),
            "-lm",
        ],
        check=True,
        capture_output=True,
    )
    runs = [
        float(
            subprocess.run(
                [str(exe), str(calls), *map(str, obs)], check=True, capture_output=True, text=True
            ).stdout.split()[0]
        )
        for _ in range(repeats)
    ]
    return float(np.median(runs))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "source",
        nargs="?",
        default="specialist",
        help="a run directory, checkpoint, policy file or shipped name (default specialist)",
    )
    parser.add_argument("--calls", type=int, default=20_000, help="calls per repeat")
    parser.add_argument("--repeats", type=int, default=7, help="repeats; the median is reported")
    parser.add_argument(
        "--rollouts",
        action="store_true",
        help="also the closed-loop waypoint errors of float32 and int8 weights",
    )
    args = parser.parse_args(argv)
    if cbuild.find_compiler() is None:
        print("no C compiler ($CC or cc on PATH): nothing to time")
        return 1
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="bench-cpolicy-") as tmp:
        tmp = Path(tmp)
        rows, c_rows = [], []
        for weights in cexport.WEIGHTS:
            result = cexport.export_c(args.source, tmp / weights, weights)
            for label, flags in (("-O2", cbuild.C_FLAGS), ("-O3 -march=native", FAST_FLAGS)):
                build = tmp / f"{weights}{len(flags)}"
                build.mkdir()
                c = cbuild.CPolicy(cbuild.build_shared(tmp / weights, build, flags), result.network.obs_dim)
                obs = nw.check_observations(result.network, 8)[3]
                c.obs[:] = obs
                name = f"C {weights} via ctypes ({label})"
                rows.append((name, lambda _x, c=c: c.step()))
                c_rows.append(name)
        onnx = ex.export_policy(args.source, "onnx", tmp / "policy.onnx")
        obs1 = obs[None, :].copy()
        rows.append(("ONNX Runtime IOBinding", bound_session(onnx_session(onnx.path, threads=1), obs1)))
        print(
            f"policy: {result.network.kind}, obs dim {result.network.obs_dim}; one observation per call; "
            f"median of {args.repeats} x {args.calls} calls"
        )
        print(f"{'backend':<40} {'us/call':>9} {'best':>8} {'/ ONNX RT':>10}")
        before = cpu_times()
        medians = time_interleaved(rows, obs1, args.calls, args.repeats)
        loop = c_loop_us(tmp / "float32", tmp, obs, args.calls, args.repeats)
        after = cpu_times()
        ort = medians["ONNX Runtime IOBinding"][0]
        for name, (median, best) in medians.items():
            print(f"{name:<40} {median:9.2f} {best:8.2f} {median / ort:9.2f}x")
        print(f"{'C float32 timing loop in C (-O2)':<40} {loop:9.2f} {'':>8} {loop / ort:9.2f}x")
        for name in c_rows[
            :2
        ]:  # float32, as exported (-O2, portable) and as serve builds it (-O3 -march=native)
            ratio = medians[name][0] / ort
            print(
                f"{name} / ONNX Runtime: {ratio:.2f} (goal <= {GOAL_RATIO:g}: "
                f"{'met' if ratio <= GOAL_RATIO else 'not met'})"
            )
        if before and after and after[1] > before[1]:
            print(
                f"CPU steal during the runs: {100 * (after[0] - before[0]) / (after[1] - before[1]):.1f} %; "
                f"load average {Path('/proc/loadavg').read_text().split()[0]}"
            )
        ref = load_exported(onnx.path)(obs1)[0]
        print(f"max |C float32 - ONNX| on this observation: {np.abs(rows[0][1](obs1) - ref).max():.2e} N m")
    if args.rollouts:
        closed_loop(args.source)
    return 0


def closed_loop(source):
    """Waypoint error (mm) of the rollouts (the specialist by default) at scale 1 with the C's
    arithmetic, float32 and int8."""
    from finger_rl.eval import evaluate as ev
    from finger_rl.learn.policy import load_policy
    from finger_rl.tasks.env_checks import TORQUE_SCALE

    actor = load_policy(source).actor
    float32 = nw.read_actor(actor, TORQUE_SCALE)
    for net in (float32, nw.quantise_int8(float32)):

        def policy(obs, net=net):
            return nw.torque(net, np.asarray(obs, np.float32)[None])[0] / TORQUE_SCALE

        for selector in ("sinusoidal", "linear"):
            ro = ev.rollout(policy, selector, 1.0)
            e = ev.waypoint_errors_mm(ro)
            print(
                f"closed loop, {net.weights} weights, {selector}: {ro['steps']} "
                f"steps, waypoint error {e.mean():.3f} +- {e.std():.3f} mm"
            )


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
