"""A study: what the plain computed-torque base (the shipped generalist's, which knows nothing of the
delay or the lag) lacks on a finger with a late encoder and a lagging actuator, piece by piece.

Usage: python scripts/studies/ctbase_what_it_lacks.py

On the 51 episodes of scripts/bench/hardware_rl.py (the hardware reference's 17 conditions at
scale 1 on three paths), each with that bench's summary, its ratio to the base alone's mean error
(failures 10 mm) and the episodes not completed:

1. the base alone (agents.hardware_policy.ComputedTorqueMemory, no residual);
2. + the told lag's exact inversion (the base's command is the torque wanted; the command sent is
   the one whose filtered torque is that, the step's change scaled by one factor into what the lag
   can reach) and the disturbance estimate paired with the torque applied d steps back, on the
   observed state: agents.hardware_policy.PredictedMemory with neither predictor nor prior (the
   predictor policy's learned parts off);
3. + the base on the finger's true current state (an oracle: what a perfect predictor would give;
   its estimate paired with the last applied torque, as for a finger that is not late);
4. + the base on the nominal model's Smith prediction over the last d applied torques, each less
   the estimate (PredictedMemory's prior alone: engineered).

All of it is engineered but the oracle; nothing here is learned. The learned correction of the
prior and the RL residual are measured beside these by scripts/bench/hardware_rl.py --base
computed-torque-predicted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from finger_rl.agents import hardware_policy as hp
from finger_rl.tasks import fleet

BENCH = Path(__file__).resolve().parents[1] / "bench"


def controller(kind):
    """A fleet controller for variant `kind` (module docstring)."""

    class Controller:
        def start(self, batch):
            told = batch.told()
            if kind == "base":
                self.memory = hp.ComputedTorqueMemory(*told)
            elif kind == "oracle":  # it sees the current state: its estimate pairs it with the last torque
                self.memory = hp.PredictedMemory(told[0], 0, told[2], prior=False)
            else:
                self.memory = hp.PredictedMemory(*told, prior=kind == "smith")

        def act(self, batch, obs):
            m = self.memory
            if kind == "oracle":
                obs = np.concatenate([obs[:, :2], *batch.state()], axis=1)
            m.features(obs)
            return m.command(np.zeros((m.n, 3)))

    return Controller()


def main(argv=None) -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    sys.path.insert(0, str(BENCH))
    import hardware_reference as ref  # the reference's conditions and paths
    import hardware_rl as bench  # its episodes and summary

    fingers, keys = bench.bench_fingers(ref)
    results = {}

    def report(label, kind):
        cells = bench.cells_of(fleet.run(fingers, controller(kind), seed=0))
        results[label] = cells
        extra = "" if label == "base alone" else f"; {bench.against_base(cells, results['base alone'])}"
        print(f"{label}: {bench.summary(cells)}{extra}", flush=True)
        missed = [f"{k[0]}/{k[1]} {c[0]}" for k, c in zip(keys, cells, strict=True) if c[0] != "yes"]
        print("  not completed: " + ("; ".join(missed) or "-"), flush=True)

    report("base alone", "base")
    report("+ the lag's inversion and the paired estimate", "applied")
    report("+ the true current state (oracle)", "oracle")
    report("+ the nominal model's Smith prediction", "smith")
    return 0


if __name__ == "__main__":
    sys.exit(main())
