"""Benchmark of the dynamics: time per 1 ms control step for each integrator, batched throughput,
and each integrator's fingertip deviation from `paper` over a 1 s episode.

Usage: python scripts/bench/bench_dynamics.py [--quick]

Targets (a 2-core machine, the default integrator): >= 5,000 control steps/s single,
>= 50,000 env-steps/s batched at N = 1024, within 1 um of `paper`. Section 1 also prints, timed
in the same run (best of interleaved rounds), the default integrator's step (in C++ where
finger_rl.sim.native_step is built) against the Python lean step and the generic numpy step it
replaced (FingerDynamics.step_floats and generic_step, the same numbers), the floor of the Python
step's 8 pin.aba calls, and MuJoCo's RK4 with 2 substeps on the same URDF (skipped without MuJoCo).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim import native_step
from finger_rl.sim.batched import BatchedDynamics
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parents[1] / "studies"))  # integrator_study.py
import mujoco_finger  # noqa: E402
from bench_env import best_of  # noqa: E402
from integrator_study import run  # noqa: E402  (the convergence study's closed-loop sequences)

INTEGRATORS = ["paper", "rk4-2", "rk4-3", "rk4-4", "rk4-5"]
SINGLE_TARGET = 5_000  # control steps/s
BATCH_TARGET = 50_000  # env-steps/s at N = 1024
DEVIATION_TARGET = 1e-6  # m
SEQUENCES = ("smooth", "bang-bang", "random")


def _states(rng, n):
    q = rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (n, 3))
    v = rng.uniform(-5, 5, (n, 3))
    tau = rng.uniform(-0.05, 0.05, (n, 3))
    return q, v, tau


def time_single(integrator, min_time=0.4, max_steps=2000):
    """Seconds per step, stepping from 64 varied in-range states until min_time or max_steps."""
    dyn = dy.FingerDynamics(integrator=integrator)
    q, v, tau = _states(np.random.default_rng(0), 64)
    dyn.step(q[0], v[0], tau[0])  # warm up
    n, start = 0, time.perf_counter()
    while True:
        i = n % 64
        dyn.step(q[i], v[i], tau[i])
        n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time or n >= max_steps:
            return elapsed / n


def time_batched(n, integrator=DEFAULT_INTEGRATOR, min_time=0.5):
    rng = np.random.default_rng(1)
    scales = rng.uniform(0.9, 1.25, n)
    batch = BatchedDynamics(n, scales=scales, integrator=integrator)
    q, v, tau = _states(rng, n)
    batch.step(q, v, tau)  # warm up
    steps, start = 0, time.perf_counter()
    while True:
        batch.step(q, v, tau)  # from the same state, so the finger never runs away
        steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time and steps >= 3:
            return n * steps / elapsed, batch.threads


def compare_single():
    """The default control step against the generic numpy step, the ABA floor and MuJoCo."""
    import pinocchio as pin

    dyn = dy.FingerDynamics()
    q, v, tau = _states(np.random.default_rng(2), 1)
    q, v, tau = q[0], v[0], tau[0]

    def repeat(fn):
        def run100():
            for _ in range(100):
                fn()
            return 100

        return run100

    world = pin.Convention.WORLD
    python = dy.FingerDynamics()
    python.use_native(False)
    print(f"the C++ step (finger_rl.sim.native_step): {native_step.status()}")
    candidates = {
        "lean step (FingerDynamics.step)": repeat(lambda: dyn.step(q, v, tau)),
        "Python lean step": repeat(lambda: python.step(q, v, tau)),
        "generic numpy step (before)": repeat(lambda: dyn.generic_step(q, v, tau)),
        "floor: 8 pin.aba": repeat(
            lambda: [pin.aba(dyn.model, dyn.data, q, v, tau, world) for _ in range(8)]
        ),
    }
    loaded = mujoco_finger.load()
    if loaded is not None:
        mujoco, model = loaded
        data = mujoco.MjData(model)

        def mj():
            data.qpos[:], data.qvel[:], data.qfrc_applied[:] = q, v, tau
            mujoco.mj_step(model, data, nstep=mujoco_finger.SUBSTEPS)

        candidates["MuJoCo RK4, 2 substeps"] = repeat(mj)
    else:
        print("(MuJoCo not installed: pip install -e '.[bench]'; its reference is skipped)")
    best = best_of(candidates, 5, 0.2)
    lean = best["lean step (FingerDynamics.step)"]
    print(f"{'':<34} {'us/step':>9} {'lean / it':>10}")
    for name, sec in best.items():
        print(f"{name:<34} {sec * 1e6:9.2f} {sec / lean:9.2f}x")


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="200-step episodes for the deviation study")
    args = parser.parse_args()
    steps = 200 if args.quick else 1000
    integrators = list(dict.fromkeys(INTEGRATORS + [DEFAULT_INTEGRATOR]))
    default = DEFAULT_INTEGRATOR

    print(f"default integrator: {default!r}")
    print("\n1) time per 1 ms control step, single finger (FingerDynamics.step)")
    print(f"{'integrator':<10} {'us/step':>10} {'steps/s':>10}")
    per_step = {}
    for name in integrators:
        per_step[name] = time_single(
            name, min_time=0.3 if name == "paper" else 0.5, max_steps=60 if name == "paper" else 20000
        )
        mark = "  <- default" if name == default else ""
        print(f"{name:<10} {per_step[name] * 1e6:10.1f} {1 / per_step[name]:10.0f}{mark}")
    rate = 1 / per_step[default]
    print(
        f"target >= {SINGLE_TARGET} steps/s single: measured {rate:.0f} ({rate / SINGLE_TARGET:.2f}x target)"
    )
    compare_single()

    print(f"\n2) batched throughput (BatchedDynamics.step, {default!r}, pin.abaInParallel)")
    print(f"{'N':>6} {'threads':>8} {'env-steps/s':>12}")
    batched = {}
    for n in (1, 64, 1024):
        batched[n], threads = time_batched(n)
        print(f"{n:6d} {threads:8d} {batched[n]:12.0f}")
    print(
        f"target >= {BATCH_TARGET} env-steps/s at N = 1024: measured {batched[1024]:.0f} "
        f"({batched[1024] / BATCH_TARGET:.2f}x target)"
    )

    print(f"\n3) max fingertip deviation from 'paper' over a {steps} ms episode (um), closed loop")
    print("   sequences from scripts/studies/integrator_study.py: " + ", ".join(SEQUENCES))
    reference = {kind: run(kind, "paper", steps)[0] for kind in SEQUENCES}
    print(f"{'integrator':<10} " + " ".join(f"{k:>10}" for k in SEQUENCES) + "   within 1 um")
    for name in integrators:
        if name == "paper":
            continue
        devs = [
            float(np.linalg.norm(run(kind, name, steps)[0] - reference[kind], axis=1).max())
            for kind in SEQUENCES
        ]
        ok = "yes" if max(devs) <= DEVIATION_TARGET else "no"
        mark = "  <- default" if name == default else ""
        print(f"{name:<10} " + " ".join(f"{d * 1e6:10.2e}" for d in devs) + f"   {ok}{mark}")


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        main()
