"""The hand env's step against the finger env's, timed in the same process (ratios first).

    PYTHONPATH=. python scripts/bench_hand.py [--steps 3000] [--repeats 5]

Goal (issue 18): a hand env step (16 joints, one ABA over the tree per RK stage) at most 3x a
single finger env step. Both are stepped with zero torque after set_state to a mid-range pose,
so no episode ends; each figure is the best of --repeats runs (the machine is shared), in us.
Also: N hands through HandTrajectoryVectorEnv against N fingers through the finger's vector env.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from finger_rl import finger as fg
from finger_rl.env import FingerTrajectoryEnv, FingerTrajectoryVectorEnv
from finger_rl.hand import anthropometry as an
from finger_rl.hand.env import HandTrajectoryEnv, HandTrajectoryVectorEnv


def _best(fn, steps, repeats):
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn(steps)
        best = min(best, (time.perf_counter() - start) / steps * 1e6)
    return best


def _stepper(env, q, action, batched):
    """Step `env` with `action`, put back to the mid-range pose q every 900 steps and whenever a
    single env's episode ends (a joint drifts out of its range under zero torque; the vector envs
    reset themselves)."""
    def run(steps):
        ended = False
        for k in range(steps):
            if ended or k % 900 == 0:
                env.reset()
                if batched:
                    env._q[:] = q
                else:
                    env.set_state(q, np.zeros_like(q))
            _, _, terminated, truncated, _ = env.step(action)
            ended = not batched and (terminated or truncated)
    return run


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--batch", type=int, default=32)
    args = p.parse_args()
    mid_finger = (fg.JOINT_LOWER + fg.JOINT_UPPER) / 2
    mid_hand = (an.LOWER + an.UPPER) / 2
    finger = _best(_stepper(FingerTrajectoryEnv(), mid_finger, np.zeros(3), False), args.steps, args.repeats)
    hand = _best(_stepper(HandTrajectoryEnv(), mid_hand, np.zeros(an.NQ), False), args.steps, args.repeats)
    n = args.batch
    fvec = _best(_stepper(FingerTrajectoryVectorEnv(n, threads=1), mid_finger, np.zeros((n, 3)), True), args.steps // 5, args.repeats) / n
    hvec = _best(_stepper(HandTrajectoryVectorEnv(n), mid_hand, np.zeros((n, an.NQ)), True), args.steps // 5, args.repeats) / n
    print(f"single env step: hand / finger = {hand / finger:.2f}x  (hand {hand:.1f} us, finger {finger:.1f} us; goal <= 3x)")
    print(f"batched, {n} at once, per env: hand / finger = {hvec / fvec:.2f}x  (hand {hvec:.1f} us, finger {fvec:.1f} us)")


if __name__ == "__main__":
    main()
