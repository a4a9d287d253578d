"""Convergence study: which integrator is the fast default?

Three representative 1 s torque sequences along the sinusoidal path, each a fixed feedback law
run in closed loop with every candidate and with `paper` (Dormand-Prince 5(4) at 1e-5 s):

  bang-bang  computed torque at omega_n = 400 rad/s on the linear path: on the 0.1 N m limit
             through the start, and again while braking at the end
  random     gravity compensation + PD + uniform noise of +-0.05 N m, clipped to 0.1 N m
  smooth     computed torque along the path + gentle PD, clipped to 0.1 N m

The default is the fastest candidate whose fingertip stays within 1 um of `paper` at every step
of every sequence. Usage: python scripts/studies/integrator_study.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR
from finger_rl.tasks import trajectory as tr

CANDIDATES = ["euler-10", "euler-50", "rk4-1", "rk4-2", "rk4-3", "rk4-4", "rk4-5", "dopri5-1", "dopri5-2"]
FLOOR_LIMIT_M = 1e-7  # a sequence ranks integrators only if `paper` at half its step agrees to this
TOLERANCE_M = 1e-6


KP = np.array([0.3, 0.05, 0.01])  # N m/rad
KD = np.array([3e-3, 5e-4, 1e-4])  # N m s/rad


def run(kind: str, integrator: str, steps: int, seed: int = 0):
    """Run one closed-loop sequence; returns the fingertip path (steps, 2) and us per step.

    The torques come from a fixed law (plus, for `random`, a noise sequence drawn once from the
    seed), so every integrator sees the same law and the paths differ only by the integration.
    Open-loop replay of a recorded noisy sequence is no test, nor is a hard relay or a full
    square wave: they send the finger spinning or chattering chaotically at hundreds of rad/s,
    far outside any episode the range rule allows, where errors of 1e-20 grow to centimetres.
    The noise floor printed first (`paper` against itself at half the step) shows the
    sequences here are not chaotic.
    """
    seed = seed + (1 if kind.endswith("-2") else 0)
    noise = np.random.default_rng(seed).uniform(-0.05, 0.05, (steps, 3))
    saturating = ComputedTorqueController("linear", omega_n=400.0)
    dyn = dy.FingerDynamics(integrator=integrator)
    q, v = fg.REST.copy(), np.zeros(3)
    tips, elapsed = [], 0.0
    for k in range(1, steps + 1):
        qd, vd, ad = tr.desired_joints("sinusoidal", k * tr.CONTROL_DT)
        if kind == "bang-bang":
            tau = saturating.torque(q, v, k * tr.CONTROL_DT)
        elif kind.startswith("random"):
            tau = dyn.gravity(q) + KP * (qd - q) + KD * (vd - v) + noise[k - 1]
        else:  # smooth: computed torque along the path with gentle PD
            tau = dyn.rnea(qd, vd, ad) + KP * (qd - q) + KD * (vd - v)
        tau = np.clip(tau, -fg.EFFORT_LIMIT, fg.EFFORT_LIMIT)
        start = time.perf_counter()
        q, v = dyn.step(q, v, tau)
        elapsed += time.perf_counter() - start
        tips.append(dyn.fingertip(q))
    return np.array(tips), elapsed / steps


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="200 steps instead of the full 1000")
    args = parser.parse_args()
    steps = 200 if args.quick else tr.EPISODE_STEPS
    kinds = ("bang-bang", "random", "random-2", "smooth")
    reference = {kind: run(kind, "paper", steps)[0] for kind in kinds}
    floor = [
        np.linalg.norm(run(kind, "dopri5-200", steps)[0] - reference[kind], axis=1).max() for kind in kinds
    ]
    print(
        "noise floor: 'paper' against itself at half the step (um): "
        + " ".join(f"{k} {f * 1e6:.2e}" for k, f in zip(kinds, floor, strict=True))
    )
    ranked = [f <= FLOOR_LIMIT_M for f in floor]
    for kind, ok in zip(kinds, ranked, strict=True):
        if not ok:
            print(
                f"  {kind}: not converged even for `paper`, so it "
                "cannot rank integrators at 1 um; shown, not used"
            )
    print(f"max fingertip deviation from 'paper' over {steps} steps (um), and time per 1 ms step (us)")
    print(f"{'integrator':<10} " + " ".join(f"{k:>10}" for k in kinds) + f" {'us/step':>9}")
    passing = []
    for name in CANDIDATES:
        devs, times = [], []
        for kind in kinds:
            tips, per_step = run(kind, name, steps)
            devs.append(np.linalg.norm(tips - reference[kind], axis=1).max())
            times.append(per_step)
        us = 1e6 * float(np.median(times))
        ok = max(d for d, r in zip(devs, ranked, strict=True) if r) <= TOLERANCE_M
        print(
            f"{name:<10} " + " ".join(f"{d * 1e6:10.4f}" for d in devs) + f" {us:9.1f} {'ok' if ok else ''}"
        )
        if ok:
            passing.append((us, name))
    best = min(passing)[1] if passing else None
    print(
        f"fastest within {TOLERANCE_M * 1e6:g} um: {best} "
        f"(finger_rl.sim.dynamics.DEFAULT_INTEGRATOR = {DEFAULT_INTEGRATOR!r})"
    )


if __name__ == "__main__":
    main()
