"""A study: how much error in the predicted state the plain computed-torque base tolerates at each
observation delay, and how much the learned state predictor makes (why the predictor policy
completes the 1-3 ms delays and not the 5 ms ones).

Usage: python scripts/studies/predictor_tolerance.py [--policy predictor]

On the delay rows of scripts/bench/hardware_rl.py (the hardware reference's "delay 2 ms", "delay
3 ms" and "delay 5 ms" at scale 1, each on its three paths; the nominal finger, so the nominal
model's Smith prediction is exact there):

1. the predictor policy's base on an exact prediction with an error put in by hand (Corrupted: the
   nominal model's Smith roll, exact on these fingers, in the learned predictor's place; the base
   and its disturbance estimate then run on it as on the learned one), and the episodes it
   completes of each delay's three:
   - a gain error: the predicted change from the observed state (angles and velocities) times
     1 + e, for each e of GAINS;
   - a random error: Gaussian noise of standard deviation s rad/s on each predicted velocity,
     drawn anew each step (seed 0), for each s of NOISE;
2. the learned predictor's own error, on the same episodes driven by `--policy`'s predictor
   policy (its residual off, so its base runs on the prediction alone): the completed episodes and,
   over the steps before any failure, the RMS velocity error (rad/s) and the predictor's gain: the
   least-squares factor g of predicted - observed = g (true - observed) over the velocities, so
   that g - 1 is the gain error e of 1, over the first FIRST_STEPS steps and over all;
3. the learned predictor's change scaled by each c of SCALES (Scaled): the episodes completed and
   their failure steps (whether raising its gain by hand helps).

Nothing here is trained; it takes about 5 minutes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from torch import nn

from finger_rl import load_policy
from finger_rl.agents import hardware_policy as hp
from finger_rl.agents import state_predictor as sp
from finger_rl.errors import FingerRLError
from finger_rl.tasks import fleet

BENCH = Path(__file__).resolve().parents[1] / "bench"
DELAYS = ("delay 2 ms", "delay 3 ms", "delay 5 ms")
GAINS = (-0.9, -0.8, -0.7, -0.5, -0.2, 0.2, 0.5)
FIRST_STEPS = 20  # the start, where the 5 ms delays fail
SCALES = (1.5, 2.0, 3.0)
NOISE = (0.01, 0.03, 0.1, 0.3, 1.0)


class Corrupted(hp.PredictedMemory):
    """The predictor policy with its learned part off and, in the learned predictor's place, the
    nominal model rolled from the observed state over the last min(d, k) applied torques (exact on
    the nominal finger), carrying a gain error (`gain`) and Gaussian velocity noise (`noise`
    rad/s). Everything after the prediction is PredictedMemory's: the base and its disturbance
    estimate run on the predicted state, as they do on the learned predictor's."""

    gain, noise = 0.0, 0.0

    def __init__(self, scales, delays, lags):
        super().__init__(scales, delays, lags)
        self.rng = np.random.default_rng(0)

    def features(self, obs):
        obs = np.asarray(obs, float)
        unseen = np.minimum(self.delays, self.k)
        q0, v0 = obs[:, 2:5], obs[:, 5:8]
        q, v = hp.smith_roll(self.inner.model, q0, v0, self.history, unseen, np.zeros((self.n, 3)))
        late = (unseen > 0)[:, None]
        predicted = np.array(obs)
        predicted[:, 2:5] = q0 + (1.0 + self.gain) * (q - q0)
        noise = late * self.rng.normal(0.0, self.noise, v.shape)
        predicted[:, 5:8] = v0 + (1.0 + self.gain) * (v - v0) + noise
        return hp.ComputedTorqueMemory.features(self, predicted)


class Scaled(nn.Module):
    """A state predictor whose output, the predicted change, is `c` times `net`'s."""

    def __init__(self, net, c):
        super().__init__()
        self.net, self.c = net, float(c)

    def forward(self, x):
        return self.c * self.net(x)


def run_smith(fingers, gain=0.0, noise=0.0) -> list:
    """Each finger's failure step (None: completed) with the corrupted exact prediction."""
    Corrupted.gain, Corrupted.noise = gain, noise
    batch = fleet.episodes(fingers, 0)
    memory, zero = Corrupted(*batch.told()), np.zeros((len(fingers), 3))
    while not batch.done:
        memory.features(batch.obs)
        batch.step(memory.command(zero))
    batch.env.close()
    return [m["failure_step"] for m in batch.metrics()]


def run_learned(fingers, net, c=1.0) -> tuple:
    """(failure steps, run rows) of the predictor policy on `fingers`, its predicted change times c."""
    batch = fleet.episodes(fingers, 0)
    predictor = net.predictor if c == 1.0 else Scaled(net.predictor, c)
    memory, zero = hp.PredictedMemory(*batch.told(), predictor), np.zeros((len(fingers), 3))
    rows = []  # (step, predicted - observed, true - observed) of each finger still in range
    while not batch.done:
        alive, obs = batch.alive.copy(), batch.obs
        memory.features(obs)
        predicted = sp.predict(predictor, obs, memory.predictor_x, memory.delays)[:, 5:8]
        v = batch.state()[1]
        for i in np.flatnonzero(alive):
            rows.append((batch.k, predicted[i] - obs[i, 5:8], v[i] - obs[i, 5:8]))
        batch.step(memory.command(zero))
    batch.env.close()
    return [m["failure_step"] for m in batch.metrics()], rows


def gain(rows) -> float:
    """The least-squares g of predicted change = g x true change over `rows` (run_learned's)."""
    p, t = np.array([r[1] for r in rows]), np.array([r[2] for r in rows])
    return float((p * t).sum() / (t * t).sum())


def completed(steps) -> str:
    return f"{sum(s is None for s in steps)}/{len(steps)}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="predictor", help="a predictor policy: a file or 'predictor'")
    args = parser.parse_args(argv)
    try:
        policy = load_policy(args.policy)
        if getattr(policy, "base", None) != hp.PREDICTED_BASE:
            raise FingerRLError(f"{args.policy}: not a policy on base {hp.PREDICTED_BASE!r}")
    except FingerRLError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(BENCH))
    import hardware_reference as ref

    rows = {name: [{"selector": path, **ref.CONDITIONS[name]} for path in ref.PATHS] for name in DELAYS}
    print(f"# python scripts/studies/predictor_tolerance.py --policy {args.policy}")
    print("the base on an exact prediction with an error put in: episodes completed of each delay's three\n")
    head = ["gain error e"] + [f"{g:+.2f}" for g in (0.0, *GAINS)]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for name in DELAYS:
        cells = [completed(run_smith(rows[name], gain=g)) for g in (0.0, *GAINS)]
        print(f"| {name} | " + " | ".join(cells) + " |")
    head = ["velocity noise, rad/s"] + [f"{s:g}" for s in NOISE]
    print("\n| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for name in DELAYS:
        print(f"| {name} | " + " | ".join(completed(run_smith(rows[name], noise=s)) for s in NOISE) + " |")
    print(f"\nthe learned predictor ({args.policy}, its residual off) on the same episodes\n")
    print(
        "| condition | completed | failure steps | RMS velocity error, rad/s "
        f"| gain, first {FIRST_STEPS} steps | gain, all steps |\n|---|---|---|---|---|---|"
    )
    for name in DELAYS:
        steps, found = run_learned(rows[name], policy.net)
        rms = np.sqrt(np.mean([np.square(p - t) for _, p, t in found]))
        first = [r for r in found if r[0] < FIRST_STEPS]
        fails = ", ".join("-" if s is None else str(s) for s in steps)
        gains = f"{gain(first):.2f} | {gain(found):.2f}"
        print(f"| {name} | {completed(steps)} | {fails} | {rms:.3f} | {gains} |")
    print("\nthe learned predictor's change times c: episodes completed (failure steps)\n")
    print("| c | " + " | ".join(DELAYS) + " |\n|" + "---|" * (len(DELAYS) + 1))
    for c in SCALES:
        cells = []
        for name in DELAYS:
            steps = run_learned(rows[name], policy.net, c)[0]
            cells.append(f"{completed(steps)} ({', '.join('-' if s is None else str(s) for s in steps)})")
        print(f"| {c:g} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
