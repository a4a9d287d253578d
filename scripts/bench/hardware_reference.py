"""What an engineered controller reaches on a finger with hardware's flaws, the bar for learning.

Usage: python scripts/bench/hardware_reference.py [--scales 1 0.9 1.25] [--controllers hw ct generalist]

For the computed-torque-hw controller (finger_rl.control.hardware, told the condition's delay,
lag and passive joints, not the masses, the friction or gravity), the plain computed-torque
controller (finger_rl.control.controllers, told the passive joints) and the shipped generalist
(finger_rl.load_policy("generalist")), on the sinusoidal, linear and 50/50 paths, each condition
below: one deterministic episode each, in the env with those options. A row: completed or the
failing step, the mean error at the 40 ms waypoints reached and the final-point error (mm).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.control.hardware import HardwareComputedTorqueController
from finger_rl.eval import evaluate as ev
from finger_rl.model import finger as fg

PATHS = ("sinusoidal", "linear", "M5050")
PHYSIOLOGICAL_STIFFNESS = np.array(fg.PASSIVE_PRESETS["physiological"]["stiffness"])
CONDITIONS = {
    "nominal": {},
    "delay 2 ms": {"observation_delay": 2},
    "delay 3 ms": {"observation_delay": 3},
    "delay 5 ms": {"observation_delay": 5},
    "lag 5 ms": {"action_lag": 5.0},
    "lag 10 ms": {"action_lag": 10.0},
    "lag 20 ms": {"action_lag": 20.0},
    "friction 1 mN m": {"joint_friction": 1e-3},
    "friction 3 mN m": {"joint_friction": 3e-3},
    "friction 5 mN m": {"joint_friction": 5e-3},
    "masses x(1.3, 0.7, 1.3)": {"mass_factors": (1.3, 0.7, 1.3)},
    "masses x(0.7, 1.3, 0.7)": {"mass_factors": (0.7, 1.3, 0.7)},
    "gravity turned 90 deg": {"gravity_angle": math.pi / 2},
    "gravity turned 180 deg": {"gravity_angle": math.pi},
    "stiffness 2x physiological": {"stiffness": tuple(2 * PHYSIOLOGICAL_STIFFNESS)},
}
for _name, _masses in (
    ("combined, masses x(1.2, 0.8, 1.2)", (1.2, 0.8, 1.2)),
    ("combined, masses x(0.8, 1.2, 0.8)", (0.8, 1.2, 0.8)),
):
    CONDITIONS[_name] = {
        "observation_delay": 3,
        "action_lag": 10.0,
        "joint_friction": 3e-3,
        "mass_factors": _masses,
        "damping": "physiological",
        "stiffness": "physiological",
    }
CONTROLLERS = ("hw", "ct", "generalist")
LABELS = {"hw": "computed-torque-hw", "ct": "computed-torque", "generalist": "generalist"}


def controller(kind, options, generalist):
    passive = {k: options.get(k, "none") for k in ("damping", "stiffness")}
    if kind == "hw":
        return HardwareComputedTorqueController(
            observation_delay=options.get("observation_delay", 0),
            action_lag=options.get("action_lag", 0.0),
            **passive,
        )
    if kind == "ct":
        return ComputedTorqueController(**passive)
    return generalist


def cell(m) -> str:
    done = "yes" if m["completed"] else f"fail@{m['steps']}"
    mean = m["waypoint_error_mm"]["mean"]
    mean = "-" if math.isnan(mean) else f"{mean:.4f}"
    final = "-" if math.isnan(m["final_error_mm"]) else f"{m['final_error_mm']:.3f}"
    return f"{done} | {mean} | {final}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.9, 1.25])
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    args = parser.parse_args(argv)
    generalist = None
    if "generalist" in args.controllers:
        import finger_rl

        generalist = finger_rl.load_policy("generalist")
    head = " | ".join(f"{LABELS[c]}: completed | mean mm | final mm" for c in args.controllers)
    print(f"| condition | path | scale | {head} |")
    print("|---|---|---|" + "---|---|---|" * len(args.controllers))
    summary = {c: {"completed": 0, "rows": 0} for c in args.controllers}
    start = time.perf_counter()
    for scale in args.scales:
        for name, options in CONDITIONS.items():
            episodes = [(path, scale) for path in PATHS]
            results = {}
            for kind in args.controllers:
                policy = controller(kind, options, generalist)
                results[kind] = [ev.metrics(ro) for ro in ev.rollouts(policy, episodes, **options)]
                summary[kind]["completed"] += sum(m["completed"] for m in results[kind])
                summary[kind]["rows"] += len(episodes)
            for i, (path, _) in enumerate(episodes):
                cells = " | ".join(cell(results[kind][i]) for kind in args.controllers)
                print(f"| {name} | {path} | {scale:g} | {cells} |", flush=True)
    print()
    for kind in args.controllers:
        s = summary[kind]
        print(f"{LABELS[kind]}: {s['completed']}/{s['rows']} episodes completed")
    print(f"({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
