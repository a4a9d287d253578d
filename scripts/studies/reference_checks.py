"""The computed-torque reference on selector streams and on fingers heavier or lighter than the
model: completed or the failure step, and the waypoint error (mm) at the 25 waypoints.

Usage: python scripts/studies/reference_checks.py     (about 30 s; the tables of docs/env.md)
"""

from __future__ import annotations

import numpy as np

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.tasks.env import FingerTrajectoryEnv

STREAMS = ("ramp", "swing", "swing:linear->sinusoidal@0.25", "step")
SCALES = (0.9, 1.0, 1.25)
FACTORS = ((1, 1, 1.2), (1.2, 1.2, 1.2), (0.8, 0.8, 0.8))


def episode(env, ctrl, true_finger=True):
    """(steps, failed, waypoint errors in mm) of one computed-torque episode."""
    obs, _ = env.reset()
    ctrl.reset(selector=env.selector, variation=env.variation if true_finger else None)
    errors = []
    for k in range(1, 1001):
        obs, _, term, trunc, info = env.step(ctrl(obs))
        if k % 40 == 0:
            errors.append(info["error"] * 1e3)
        if term or trunc:
            return k, term, np.array(errors)
    return 1000, False, np.array(errors)


def main():
    print("| stream | scale | steps | mean (mm) | max (mm) |\n|---|---|---|---|---|")
    for stream in STREAMS:
        for scale in SCALES:
            steps, _, err = episode(
                FingerTrajectoryEnv(selector=stream, scale=scale), ComputedTorqueController(scale=scale)
            )
            print(f"| {stream} | {scale:.2f} | {steps} | {err.mean():.3f} | {err.max():.3f} |")
    print("\n| mass and inertia factors | model | result | mean (mm) |\n|---|---|---|---|")
    for factors in FACTORS:
        for true_finger in (False, True):
            env = FingerTrajectoryEnv(selector="sinusoidal", mass_factors=factors, inertia_factors=factors)
            steps, failed, err = episode(env, ComputedTorqueController(), true_finger)
            result = f"fails at step {steps}" if failed else "completes"
            mean = f"{err.mean():.3f}" if err.size else "-"
            print(f"| {factors} | {'true finger' if true_finger else 'nominal'} | {result} | {mean} |")


if __name__ == "__main__":
    main()
