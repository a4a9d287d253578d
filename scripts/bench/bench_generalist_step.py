"""Benchmark: one serve step of the generalist three ways, in the same run: its Python input
building on the batch arrays with N = 1 (lean = False), the lean single-finger input building
(GeneralistPolicy.lean, generalist_step.FingerMemory), and the whole step in C (finger_controller_step,
torque_sources.CStepControl: what `finger-rl serve --pretrained` runs when cc is found).

Usage: python scripts/bench/bench_generalist_step.py [--steps 1000] [--repeats 7] [--backend c]

Each times its control's torque() (finger_rl.deploy.torque_sources), what the serve loop calls
each millisecond; the first two around the backend's network (the C export by default). A
repeat runs STEPS steps of a slowly moving finger on each path in turn; the figure is the
median over repeats of the us per step, with the ratios to the array path, and the largest
torque differences to the lean path over the run (arrays: the same numbers, tests hold them to
1e-12; C: float32, tests hold it to 1e-5 N m).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from finger_rl.deploy import backends
from finger_rl.deploy import torque_sources as ts
from finger_rl.learn.policy import load_policy
from finger_rl.model import finger as fg


def run(control, steps):
    """(us per step, torques (steps, 3)) of `steps` calls on a slowly moving finger."""
    out = np.empty((steps, 3))
    start = time.perf_counter()
    for k in range(steps):
        out[k] = control.torque(
            fg.REST + 1e-3 * np.sin(k), np.full(3, 1e-3 * np.cos(k)), (0.5, 0.5), (k % 999) * 1e-3
        )
    return (time.perf_counter() - start) / steps * 1e6, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--backend", default="c")
    args = ap.parse_args(argv)
    backend, policy, note = backends.make_backend("pretrained", args.backend)
    c_backend = (
        backend if backend.controller_library is not None else backends.make_backend("pretrained", "c")[0]
    )
    whole_c = ts.generalist_control(c_backend, load_policy("pretrained"), 1.0)
    arrays = load_policy("pretrained")
    arrays.lean = False
    controls = {
        "arrays (N = 1)": ts.GeneralistControl(backend, arrays, 1.0),
        "lean": ts.GeneralistControl(backend, policy, 1.0),
        "whole step in C": whole_c,
    }
    times = {name: [] for name in controls}
    worst = {"arrays (N = 1)": 0.0, "whole step in C": 0.0}
    for _ in range(args.repeats + 1):  # the first is a warm-up
        torques = {}
        for name, control in controls.items():
            us, torques[name] = run(control, args.steps)
            times[name].append(us)
        for name in worst:
            worst[name] = max(worst[name], float(np.abs(torques[name] - torques["lean"]).max()))
    med = {name: statistics.median(t[1:]) for name, t in times.items()}
    print(
        f"backend {backend.name}{' (' + note + ')' if note else ''}; "
        f"{args.steps} steps x {args.repeats} repeats, median"
    )
    for name, us in med.items():
        print(f"  {name:16s} {us:8.1f} us per step, {us / med['arrays (N = 1)']:6.3f} x the arrays'")
    for name, diff in worst.items():
        print(f"  largest torque difference, {name} against lean: {diff:.2e} N m")


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        main()
