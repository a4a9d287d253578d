"""The computed-torque controller's call, with and without the shared reference.

Usage: python scripts/bench/bench_controller.py [--rounds R]

A selector's demonstrations (several noise levels and sizes, then the DAgger rounds) are
controllers of the same (selector, margin, beta) stepping through the same clock, so
ComputedTorqueController computes the braked reference of each step once and shares it
(controllers.step_references). This times one episode of calls (1000 steps, a fixed observation)
three ways in the same process, best of R rounds each:

    afresh   torque(q, v, t) computing the reference at every call (what every call did before)
    first    the first controller of new settings: it computes each step's reference and keeps it
    shared   a later controller of the same settings: it reads the reference

and prints the time per call and each against `shared`. All three give the same torques.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from finger_rl.control import controllers as ct
from finger_rl.tasks import trajectory as tr


def episode(controller, obs, afresh=False):
    controller.reset()
    start = time.perf_counter()
    if afresh:
        q, v = obs[2:5], obs[5:8]
        for k in range(tr.EPISODE_STEPS):
            controller.torque(q, v, (k + 0.5) * tr.CONTROL_DT)
    else:
        for _ in range(tr.EPISODE_STEPS):
            controller(obs)
    return (time.perf_counter() - start) / tr.EPISODE_STEPS


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    obs = np.r_[1.0, 0.0, 1.6, 0.1, 0.1, 0.0, 0.0, 0.0]
    best = {"afresh": np.inf, "first": np.inf, "shared": np.inf}
    for r in range(args.rounds):
        beta = 2000.0 + r  # new settings each round: an empty table for `first`
        best["afresh"] = min(
            best["afresh"], episode(ct.ComputedTorqueController("sinusoidal", beta=beta), obs, afresh=True)
        )
        best["first"] = min(best["first"], episode(ct.ComputedTorqueController("sinusoidal", beta=beta), obs))
        best["shared"] = min(
            best["shared"], episode(ct.ComputedTorqueController("sinusoidal", scale=1.1, beta=beta), obs)
        )
    print(
        "ComputedTorqueController, one call per step of a "
        f"{tr.EPISODE_STEPS}-step episode (best of {args.rounds})"
    )
    print(f"   {'':8} {'us/call':>8} {'/ shared':>9}")
    for name, sec in best.items():
        print(f"   {name:8} {sec * 1e6:8.1f} {sec / best['shared']:8.2f}x")


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        main()
