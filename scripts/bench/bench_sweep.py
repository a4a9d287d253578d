"""Benchmark of `finger-rl sweep`: 4 trials (2 seeds x 2 scales) on a local Ray instance with 2
workers, against the same 4 trials run one after another in this process, plus Ray's start-up
overhead (ray.init to the first task's result).

Usage: python scripts/bench/bench_sweep.py [--steps 1000] [--keep DIR]

The trials use a small config (TINY below: few demonstrations, a small buffer) so the whole
benchmark takes a few minutes; --steps sets each trial's env-step budget. The Ray figure is end
to end as a user sees it: ray.init, the trials, ray.shutdown (the driver's status checks and
aggregation, which a sequential run needs too, are timed apart). Both sides run the same
function, finger_rl.learn.sweep.run_trial.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from finger_rl.learn import sweep
from finger_rl.learn.sweep_spec import SweepSpec

TINY = (Path(__file__).resolve().parents[2] / "configs" / "smoke.toml").read_text()  # the smoke-test config
WORKERS = 2


def load():
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def ray_startup():
    """(ray.init s, first trivial task s, first task importing the trainer s, ray.shutdown s)."""
    import logging

    import ray

    t0 = time.perf_counter()
    ray.init(
        address="local",
        num_cpus=WORKERS,
        include_dashboard=False,
        log_to_driver=False,
        logging_level=logging.WARNING,
    )
    t1 = time.perf_counter()
    ray.get(ray.remote(lambda: 1).remote())
    t2 = time.perf_counter()
    ray.get(ray.remote(lambda: __import__("finger_rl.learn.trainer").__name__).remote())
    t3 = time.perf_counter()
    ray.shutdown()
    return t1 - t0, t2 - t1, t3 - t2, time.perf_counter() - t3


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000, help="env-step budget of each trial")
    ap.add_argument("--keep", type=Path, default=None, help="keep the sweep folders here")
    args = ap.parse_args()
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_sweep-"))
    root.mkdir(parents=True, exist_ok=True)
    config = root / "tiny.toml"
    config.write_text(TINY)
    spec = SweepSpec.build(str(config), [0, 1], [1.0, 1.1], None, args.steps, None)
    print(f"bench_sweep: {spec.describe()}; {os.cpu_count()} CPUs, load average {load()} before")

    init_s, first_s, import_s, shutdown_s = ray_startup()
    print(
        f"Ray start-up: ray.init {init_s:.2f} s, first task result {first_s:.2f} s after it "
        f"(start-up overhead {init_s + first_s:.2f} s); a first "
        f"task that imports the trainer {import_s:.2f} s more; "
        f"ray.shutdown {shutdown_s:.2f} s"
    )

    out = root / "ray"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    outcome = sweep.run_sweep(spec, out, num_cpus=WORKERS, log=lambda line: None)
    total_s = time.perf_counter() - t0
    assert not outcome.failed, outcome.failed
    driver_s = total_s - outcome.ray_s
    print(
        f"Ray, {WORKERS} workers: {outcome.ray_s:.1f} s from ray.init "
        f"to ray.shutdown (ray.init {outcome.ray_init_s:.1f} s, "
        f"trials {outcome.trials_s:.1f} s); the driver's status "
        f"checks, aggregation and plots {driver_s:.1f} s more"
    )

    seq = root / "sequential"
    shutil.rmtree(seq, ignore_errors=True)
    trials = spec.trials(seq)
    t0 = time.perf_counter()
    each = []
    for t in trials:
        t1 = time.perf_counter()
        result = sweep.run_trial(t)
        assert result["status"] == "finished", result
        each.append(time.perf_counter() - t1)
    seq_s = time.perf_counter() - t0
    print(f"in sequence, in-process: {seq_s:.1f} s ({', '.join(f'{x:.1f}' for x in each)} s per trial)")
    print(
        f"speed-up with {WORKERS} Ray workers: "
        f"{seq_s / outcome.ray_s:.2f}x end to end (ray.init to shutdown), "
        f"{seq_s / outcome.trials_s:.2f}x on the trials alone; load average {load()} after"
    )
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        main()
