"""The generalist's C step (finger_controller_step) against the Python/torch generalist over
whole 1000-step episodes, three ways (finger_rl.deploy.cstep's docstring), as a table.

Usage: python scripts/studies/c_controller_agreement.py [--seed 3]

Per episode: max |C torque - Python torque| per step (N m) with each C step started from the
Python policy's state on the same float32 readings; with the C driving its own finger (closed
loop), and the largest angle gap between the two fingers; and with the C keeping its own state
on the Python episode's readings; and, for comparison, the Python input building around the C
network (GeneralistControl's path, serve's with --backend onnx or torch and before the whole step
moved to C) keeping its own float64 state on the same readings. Needs a C compiler ($CC or cc);
the export is built with the export's own -Werror flags (cbuild.C_FLAGS).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

import finger_rl
from finger_rl.deploy import backends, cbuild, cexport, cstep
from finger_rl.deploy.torque_sources import BackendActor
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import TORQUE_SCALE

RANDOMISED = dict(
    mass_factors=(1.1, 0.9, 1.2),
    inertia_factors=(0.8, 1.2, 1.1),
    damping="physiological",
    stiffness="physiological",
    angle_noise=1e-3,
    velocity_noise=0.02,
    observation_delay=1,
)
EPISODES = [
    ("sinusoidal, size 1", "sinusoidal", 1.0, {}),
    ("linear, 0.9", "linear", 0.9, {}),
    ("swing stream, 1.1", "swing", 1.1, {}),
    ("ramp stream, 1", "ramp", 1.0, {}),
    ("step stream, 1.25, randomised", "step", 1.25, RANDOMISED),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    if cbuild.find_compiler() is None:
        print("no C compiler: set $CC or put `cc` on PATH")
        return 1
    policy = finger_rl.load_policy("pretrained")
    backend, python_input, _ = backends.make_backend("pretrained", "c")
    # as GeneralistControl: the C network's torque holds the base
    python_input.actor, python_input.base = (
        BackendActor(backend),
        "none",
    )
    with tempfile.TemporaryDirectory(prefix="c-controller-") as tmp:
        cexport.export_c("pretrained", tmp, compile_check=False, policy=policy)
        controller = cstep.CController(cbuild.build_shared(Path(tmp), Path(tmp)))
        print(
            "| episode | steps | each C step from the policy's state | C "
            "driving its own finger (max angle gap) | C's own state on the"
            " policy's readings | Python input + C network, own state, same readings |"
        )
        print("|---|---|---|---|---|---|")
        for label, selector, scale, options in EPISODES:
            rec = cstep.recorded_episode(
                policy, FingerTrajectoryEnv(selector, scale, **options), scale, seed=args.seed
            )
            forced, _ = cstep.replayed(controller, rec, scale, forced=True)
            free, _ = cstep.replayed(controller, rec, scale, forced=False)
            raw, closed = cstep.driven_episode(
                controller, FingerTrajectoryEnv(selector, scale, **options), scale, seed=args.seed
            )
            n = min(len(raw), len(rec.raw))
            python_input.reset(scale=scale)
            mixed = np.array([TORQUE_SCALE * python_input(r.astype(float)) for r in rec.raw])
            print(
                f"| {label} | {len(rec.raw)} | {np.abs(forced - rec.torques).max():.2g} N m | "
                f"{np.abs(closed[:n] - rec.torques[:n]).max():.2g} N m "
                f"({np.abs(raw[:n, 2:5] - rec.raw[:n, 2:5]).max():.2g} rad) | "
                f"{np.abs(free - rec.torques).max():.2g} N m | {np.abs(mixed - rec.torques).max():.2g} N m |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
