"""The hardware policy's step: its whole C step (finger_rl.deploy.hwcsource, through ctypes, as
`finger-rl serve` calls it) against the Python HardwarePolicy, in the same process, on the same
readings, per (observation delay, action lag).

    python scripts/bench/bench_hwcpolicy.py [--steps 1000] [--repeats 5]

Each row: one swing episode recorded from the Python policy (a seeded random residual net, so the
net runs; it runs every step, its gate letting the residual act in the first 30 ms + lag only),
then the C step (its own state, from a reset) and the Python step (from a reset) timed over the
same readings, the best of --repeats; the ratio Python / C, and max |C - Python| (N m) over the
episode. Writes results/bench/bench_hwcpolicy.txt (scripts/bench/record.py).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from finger_rl.agents.hardware_policy import HardwarePolicy, ResidualNet
from finger_rl.deploy import cbuild, hwcsource, hwcstep
from finger_rl.tasks.env import FingerTrajectoryEnv

CASES = ((0, 0.0), (3, 10.0), (5, 20.0), (10, 30.0))


def policy():
    torch.manual_seed(0)
    net = ResidualNet()
    with torch.no_grad():
        net.body[-1].weight.normal_(0.0, 0.001)  # (0.003 leaves the range at step 3 with a 20 ms lag)
    return HardwarePolicy(net)


def best(run, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if cbuild.find_compiler() is None:
        print("no C compiler: nothing to measure")
        return 1
    pol = policy()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / hwcsource.SOURCE).write_text(hwcsource.source_text(pol))
        (tmp / hwcsource.HEADER).write_text(hwcsource.header_text(pol, {}, "(bench)"))
        c = hwcstep.CHardware(cbuild.build_shared(tmp, tmp))
        print(f"hardware policy step, {args.steps}-step swing episodes, best of {args.repeats}; C built -O2")
        print(
            f"{'delay':>5} {'lag ms':>6} {'steps':>5} {'Python us/step':>14} {'C us/step':>9} "
            f"{'Python / C':>10} {'max |C - Python| N m':>21}"
        )
        for delay, lag in CASES:
            told = (1.0, delay, lag)
            env = FingerTrajectoryEnv("swing", 1.0, observation_delay=delay, action_lag=lag)
            rec = hwcstep.recorded_episode(pol, env, told, steps=args.steps)
            n = len(rec.raw)

            def run_c(rec=rec, told=told):
                c.reset(*told)
                for r in rec.raw:
                    c.raw[:] = r
                    c.step()

            def run_py(rec=rec, delay=delay, lag=lag):
                pol.reset(scale=1.0, observation_delay=delay, action_lag=lag)
                for r in rec.raw:
                    pol(r)

            t_c, t_py = best(run_c, args.repeats), best(run_py, args.repeats)
            diff = np.abs(hwcstep.replayed(c, rec, told, forced=False) - rec.torques).max()
            print(
                f"{delay:>5} {lag:>6g} {n:>5} {1e6 * t_py / n:>14.1f} {1e6 * t_c / n:>9.2f} "
                f"{t_py / t_c:>10.0f} {diff:>21.2e}"
            )
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
