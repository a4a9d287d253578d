"""A study: where the shipped predictor policy stops holding, beyond the robustness table's rows:
delays of 3-10 steps, alone on the nominal finger and with each of the table's flaws.

Usage: python scripts/studies/predictor_limits.py

One deterministic episode per (delay, flaw, path) in the vector env (finger_rl.tasks.fleet), for
the Smith prior alone (HardwarePolicy(net, residual=False, prior=True), engineered), the prior and
the learned correction (the shipped net with its RL residual's last layer zeroed: its warm start)
and the shipped policy (load_policy("predictor"): the prior, its learned correction and the TD3
residual), each told the delay and the lag. The flaws: none; the masses x(1.2, 0.8, 1.2); 3 mN m of friction;
gravity turned 90 degrees; the physiological damping and stiffness; and all of those with a 10 ms
lag ("combined", the table's combined rows at this delay). Paths: sinusoidal and the 50/50 blend.
A row: the delay and flaw, then per policy the episodes completed, the mean waypoint error over
them (failures 10 mm), the failing steps and the command change per step (fleet's command_change,
the mean over the completed episodes). About 4 min.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import torch

import finger_rl
from finger_rl.agents import hardware_policy as hp

BENCH = Path(__file__).resolve().parents[1] / "bench"
PHYSIOLOGICAL = {"damping": "physiological", "stiffness": "physiological"}
FLAWS = {
    "none": {},
    "masses x(1.2, 0.8, 1.2)": {"mass_factors": (1.2, 0.8, 1.2)},
    "friction 3 mN m": {"joint_friction": 0.003},
    "gravity turned 90 deg": {"gravity_angle": float(np.pi / 2)},
    "physiological joints": PHYSIOLOGICAL,
    "combined, lag 10 ms": {
        "mass_factors": (1.2, 0.8, 1.2),
        "joint_friction": 0.003,
        **PHYSIOLOGICAL,
        "action_lag": 10.0,
    },
}
DELAYS = (3, 4, 5, 6, 8, 10)
PATHS = ("sinusoidal", "M5050")


def main(argv=None) -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    sys.path.insert(0, str(BENCH))
    import hardware_rl as bench  # its episodes' runner and cells

    shipped = finger_rl.load_policy("predictor")
    warm = copy.deepcopy(shipped.net)
    with torch.no_grad():
        warm.body[-1].weight.zero_()
        warm.body[-1].bias.zero_()
    policies = {
        "Smith prior alone": hp.HardwarePolicy(shipped.net, residual=False, prior=True),
        "+ learned correction": hp.HardwarePolicy(warm),
        "+ TD3 residual (shipped)": shipped,
    }
    keys = [(d, flaw, path) for d in DELAYS for flaw in FLAWS for path in PATHS]
    fingers = [{"selector": path, "observation_delay": d, **FLAWS[flaw]} for d, flaw, path in keys]
    cells = {name: bench.run(p, fingers) for name, p in policies.items()}
    print("# python scripts/studies/predictor_limits.py")
    head = " | ".join(f"{name}: completed | mean mm | failures | command change" for name in policies)
    print(f"| delay | flaw | {head} |")
    print("|---|---|" + "---|---|---|---|" * len(policies))
    for d in DELAYS:
        for flaw in FLAWS:
            row = [i for i, k in enumerate(keys) if k[:2] == (d, flaw)]
            parts = []
            for name in policies:
                mine = [cells[name][i] for i in row]
                done = [c for c in mine if c[0] == "yes"]
                mean = np.mean([bench.error_of(c) for c in mine])
                fails = ", ".join(c[0].removeprefix("fail@") for c in mine if c[0] != "yes") or "-"
                change = f"{np.mean([c[3] for c in done]):.4f}" if done else "-"
                parts.append(f"{len(done)}/{len(mine)} | {mean:.3f} | {fails} | {change}")
            print(f"| {d} | {flaw} | " + " | ".join(parts) + " |")
    for name in policies:
        print(f"{name}: {bench.summary(cells[name])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
