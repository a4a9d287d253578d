"""A study: what the plain computed-torque base (the shipped generalist's, which knows nothing of the
delay or the lag) lacks on a finger with a late encoder and a lagging actuator, piece by piece, and
how much of it a learned state predictor supplies.

Usage: python scripts/studies/ctbase_what_it_lacks.py [--seed 0] [--rounds 6]

On the 51 episodes of scripts/bench/hardware_rl.py (the hardware reference's 17 conditions at
scale 1 on three paths), each with that bench's summary, its ratio to the base alone's mean error
(failures 10 mm) and the episodes not completed:

1. the base alone (agents.hardware_policy.ComputedTorqueMemory, no residual);
2. + the told lag's exact inversion (LagAware: the base's command is the torque wanted; the command
   sent is the one whose filtered torque is that, the step's change scaled by one factor into what
   the lag can reach), the base's disturbance estimate still told the command sent;
3. + the estimate told the torque the lag filter applied (the policy's own bookkeeping) instead:
   agents.hardware_policy.PredictedMemory with no predictor (the predictor policy's learned parts off);
4. + the base on the finger's true current state (an oracle: what a perfect predictor would give);
5. + the base on a Smith-style prediction by the nominal model over the last d applied torques,
   its estimate paired with the torque d steps back (learn.predictor.SmithMemory: engineered);
6. + the base on a learned prediction (agents.state_predictor.StatePredictor, PredictedMemory's
   predictor; learn.predictor's stage (a), here reported after each fit): an MLP, trained by
   regression on the true state (the env's get_state()), from the observed state, its last three
   velocity changes, the last 5 applied torques, d, the scale, the clock and the base's disturbance
   estimate to the current state's difference from the observed one (zero for d = 0). Its data: 4
   batches of 32 hardware draws driven by SmithMemory, then `--rounds` rounds in which the policy
   of 6 drives 32 new draws and their steps join the data (the targets are the true states,
   whoever drives).
   Reported after each fit.

2-6 are engineered but for 6's predictor; nothing here is RL.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from finger_rl.agents import hardware_policy as hp
from finger_rl.agents.state_predictor import StatePredictor
from finger_rl.learn import hardware as hw
from finger_rl.learn import predictor as pr
from finger_rl.tasks import fleet

BENCH = Path(__file__).resolve().parents[1] / "bench"


class LagAware(hp.PredictedMemory):
    """2: the base through the told lag's exact inversion (PredictedMemory with no predictor), its
    disturbance estimate still told the command sent rather than the torque applied."""

    def estimate_told(self, command, applied):
        return command


def controller(kind, net=None):
    """A fleet controller for variant `kind` (module docstring)."""
    memory_of = {"base": hp.ComputedTorqueMemory, "inversion": LagAware, "smith": pr.SmithMemory}

    class Controller:
        def start(self, batch):
            told = batch.told()
            if kind == "learned":
                self.memory = hp.PredictedMemory(*told, net)
            else:
                self.memory = memory_of.get(kind, hp.PredictedMemory)(*told)

        def act(self, batch, obs):
            m = self.memory
            if kind == "oracle":
                obs = np.concatenate([obs[:, :2], *batch.state()], axis=1)
            m.features(obs)
            return m.command(np.zeros((m.n, 3)))

    return Controller()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rounds", type=int, default=6)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    sys.path.insert(0, str(BENCH))
    import hardware_reference as ref  # the reference's conditions and paths
    import hardware_rl as bench  # its episodes and summary

    fingers, keys = bench.bench_fingers(ref)
    results = {}

    def report(label, kind, net=None):
        rows = fleet.run(fingers, controller(kind, net), seed=0)
        cells = [
            ("yes" if m["completed"] else f"fail@{m['failure_step']}", m["mean_mm"], m["final_mm"])
            for m in rows
        ]
        results[label] = cells
        extra = "" if label == "base alone" else f"; {bench.against_base(cells, results['base alone'])}"
        print(f"{label}: {bench.summary(cells)}{extra}", flush=True)
        missed = [f"{k[0]}/{k[1]} {c[0]}" for k, c in zip(keys, cells, strict=True) if c[0] != "yes"]
        print("  not completed: " + ("; ".join(missed) or "-"), flush=True)

    report("base alone", "base")
    report("+ the lag's inversion", "inversion")
    report("+ the estimate told the applied torque", "applied")
    report("+ the true current state (oracle)", "oracle")
    report("+ the nominal model's Smith prediction", "smith")
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    net = StatePredictor()
    xs, ys = [], []
    for b in range(4):
        x, y, _ = pr.driven([hw.hardware_case(rng) for _ in range(32)], 1000 * args.seed + b)
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    pr.standardise(net, x, y)
    for r in range(args.rounds + 1):
        pr.fit(net, x, y, 8000 if r == 0 else 2000, 512, 1e-3 if r == 0 else 3e-4, rng)
        label = f"+ a learned prediction, fit {r} ({len(x)} samples, {time.perf_counter() - t0:.0f} s)"
        report(label, "learned", net)
        if r < args.rounds:
            cases = [hw.hardware_case(rng) for _ in range(32)]
            dx, dy, kept = pr.driven(cases, 1000 * args.seed + 100 + r, net)
            print(f"  round {r + 1}: it drove 32 new draws, {kept} kept in range", flush=True)
            x, y = np.concatenate([x, dx]), np.concatenate([y, dy])
    return 0


if __name__ == "__main__":
    sys.exit(main())
