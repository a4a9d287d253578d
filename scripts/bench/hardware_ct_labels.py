"""The labels of the hardware policy on the plain computed-torque base: computed-torque-hw's command
minus the base's, unclipped, over hardware draws, per joint (what sets agents.hardware_policy.CT_REACH).

Usage: python scripts/bench/hardware_ct_labels.py [--fingers 16] [--horizon 200] [--seed 0]

computed-torque-hw drives `fingers` draws of the training randomisation (finger_rl.learn.hardware.
hardware_case) for `horizon` steps in the vector env; each step's label is its command minus the
base's (both in units of 0.1 N m). Printed per joint: the largest |label|, its 99th and 99.9th
percentiles, and the fraction of labels beyond CT_REACH (clipped in training).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from finger_rl.agents import hardware_policy as hp
from finger_rl.learn import hardware as hw

BENCH = Path(__file__).resolve().parent


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fingers", type=int, default=16)
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    cases = [hw.hardware_case(rng) for _ in range(args.fingers)]
    _, y, rows = hw.teacher_data(cases, args.seed, args.horizon, base="computed-torque", reach=np.inf)
    a = np.abs(y)
    print(
        f"{args.fingers} hardware draws, {args.horizon} steps, {len(y)} labels (steps before a failure; "
        f"computed-torque-hw kept {sum(m['failure_step'] is None for m in rows)} in range)"
    )
    print()
    print("| joint | max abs label | 99th percentile | 99.9th percentile | reach | beyond the reach |")
    print("|---|---|---|---|---|---|")
    for j in range(3):
        reach = hp.CT_REACH[j]
        print(
            f"| {j + 1} | {a[:, j].max():.3f} | {np.percentile(a[:, j], 99):.3f} | "
            f"{np.percentile(a[:, j], 99.9):.3f} | {reach:g} | {100 * np.mean(a[:, j] > reach):.2f} % |"
        )
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(BENCH))
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
