"""The hardware policy's step: its whole C step (finger_rl.deploy.hwcsource, or hwcpredicted for
base computed-torque-predicted, through ctypes, as `finger-rl serve` calls it) against the Python
HardwarePolicy, in the same process, on the same readings, per (observation delay, action lag).

    python scripts/bench/bench_hwcpolicy.py [--steps 1000] [--repeats 5] [--base BASE]

Each row: one swing episode recorded from the Python policy, then the C step (its own state, from
a reset) and the Python step (from a reset) timed over the same readings, the best of --repeats;
the ratio Python / C, and max |C - Python| (N m) over the episode. The default base's policy has a
seeded random residual net (so the net runs; it runs every step, its gate letting the residual act
in the first 30 ms + lag only); --base computed-torque-predicted times the shipped predictor policy
(finger_rl.load_policy("predictor")), and where it leaves the range before the episode's end (its
30 ms lags) the readings are those of a finger the default base's C step drives ("driven"), the
policy stepping on them. For it, max |C - Python| is two columns: each C step from the Python
policy's state over those readings (forced), and the C driving its own finger against the Python
policy driving its own, over the steps the Python policy kept its finger in range ("own steps"; on
readings its commands do not move, the C on its own state is not bounded at delays of 4 steps and
more, the Python policy's own loop growing a 1e-9 N m nudge to 0.1 N m: tests/deploy/
test_hwcpredicted.py). Writes results/bench/bench_hwcpolicy.txt, or bench_hwcpolicy_predicted.txt
for the predicted base (scripts/bench/record.py).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import finger_rl
from finger_rl.agents import hardware_policy as hp
from finger_rl.deploy import cbuild, cexport, hwcsource, hwcstep
from finger_rl.tasks.env import FingerTrajectoryEnv

CASES = ((0, 0.0), (3, 10.0), (5, 20.0), (10, 30.0))
RESULTS = {hp.DEFAULT_BASE: None, hp.PREDICTED_BASE: "bench_hwcpolicy_predicted"}  # results file names


def policy(base=hp.DEFAULT_BASE):
    if base == hp.PREDICTED_BASE:
        return finger_rl.load_policy("predictor")
    torch.manual_seed(0)
    net = hp.ResidualNet()
    with torch.no_grad():
        net.body[-1].weight.normal_(0.0, 0.001)  # (0.003 leaves the range at step 3 with a 20 ms lag)
    return hp.HardwarePolicy(net)


def built(pol, folder: Path) -> hwcstep.CHardware:
    """The C step of `pol`, built -O2 in folder."""
    writer = cexport.hardware_c(pol)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / hwcsource.SOURCE).write_text(writer.source_text(pol))
    (folder / hwcsource.HEADER).write_text(writer.header_text(pol, {}, "(bench)"))
    return hwcstep.CHardware(cbuild.build_shared(folder, folder), pol.base)


def best(run, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return min(times)


def swing(told):
    _, delay, lag = told
    return FingerTrajectoryEnv("swing", 1.0, observation_delay=delay, action_lag=lag)


def recording(pol, told, steps, driver):
    """(the Python policy's recording on a swing episode, its own episode): its own finger, or,
    where it leaves the range first, the driver's finger (hwcstep.in_range_recording)."""
    return hwcstep.in_range_recording(pol, lambda: swing(told), told, steps, driver)


def own_finger_diff(c, own, told, steps) -> float:
    """max |C - Python| N m, the C driving its own finger against the Python policy's own episode,
    over the steps both drove."""
    _, torques = hwcstep.driven_episode(c, swing(told), told, steps=steps)
    n = min(len(torques), len(own.torques))
    return float(np.abs(torques[:n] - own.torques[:n]).max())


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--base", choices=tuple(RESULTS), default=hp.DEFAULT_BASE)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if cbuild.find_compiler() is None:
        print("no C compiler: nothing to measure")
        return 1
    pol = policy(args.base)
    predicted = args.base == hp.PREDICTED_BASE
    with tempfile.TemporaryDirectory() as tmp:
        c = built(pol, Path(tmp) / "c")
        driver = built(hp.HardwarePolicy.base_only(), Path(tmp) / "driver") if predicted else None
        what = "the shipped predictor policy" if predicted else "hardware policy"
        print(f"{what} step, {args.steps}-step swing episodes, best of {args.repeats}; C built -O2")
        diffs = (
            f"{'forced N m':>10} {'own finger N m':>14} {'own steps':>9} {'readings':>8}"
            if predicted
            else f"{'max |C - Python| N m':>21}"
        )
        print(
            f"{'delay':>5} {'lag ms':>6} {'steps':>5} {'Python us/step':>14} {'C us/step':>9} "
            f"{'Python / C':>10} {diffs}"
        )
        for delay, lag in CASES:
            told = (1.0, delay, lag)
            rec, own = recording(pol, told, args.steps, driver)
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
            if predicted:
                forced = np.abs(hwcstep.replayed(c, rec, told) - rec.torques).max()
                closed = own_finger_diff(c, own, told, args.steps)
                readings = "own" if rec is own else "driven"
                diffs = f"{forced:>10.2e} {closed:>14.2e} {len(own.raw):>9} {readings:>8}"
            else:
                diffs = f"{np.abs(hwcstep.replayed(c, rec, told, forced=False) - rec.torques).max():>21.2e}"
            print(
                f"{delay:>5} {lag:>6g} {n:>5} {1e6 * t_py / n:>14.1f} {1e6 * t_c / n:>9.2f} "
                f"{t_py / t_c:>10.0f} {diffs}"
            )
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    name = next((RESULTS[a.split("=")[-1]] for a in sys.argv[1:] if a.split("=")[-1] in RESULTS), None)
    with record.recorded(__file__, name):
        sys.exit(main())
