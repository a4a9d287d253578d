"""The other learned option for the hand: the single finger's shipped policy on each long finger.

    PYTHONPATH=. python scripts/studies/hand_per_finger.py

Each long finger of the hand is an independent planar chain on a fixed palm, so the shipped
finger policy (finger_rl/pretrained/specialist.pt, the paper's 8 inputs, trained on the index at scale 1)
can drive each chain alone; tests/model/test_hand_model.py shows that a chain in the tree and the
single-finger model of the same digit agree to 1e-9, so the single-finger env with the digit's
own Finger is that chain. Prints, per digit, selector and hand scale: steps survived and the
mean waypoint error (mm).
"""

from __future__ import annotations

import torch

import finger_rl
from finger_rl.eval import evaluate as ev
from finger_rl.model import hand as an


def main():
    torch.set_num_threads(1)
    policy = finger_rl.load_policy("specialist")
    print(f"{'digit':<7} {'selector':<11} {'scale':>5} {'steps':>5} {'mean mm':>8}")
    episodes = [(sel, s) for sel in ("sinusoidal", "linear") for s in (0.9, 1.0, 1.1, 1.25)]
    for digit in an.LONG_FINGERS:  # a digit's 8 episodes at once, one policy call per step
        for (sel, s), ro in zip(
            episodes, ev.rollouts(policy, episodes, finger=an.DIGIT_TEMPLATES[digit]), strict=True
        ):
            e = ev.waypoint_errors_mm(ro)
            done = ro["steps"] == 1000 and not ro["failure"]
            print(f"{digit:<7} {sel:<11} {s:5.2f} {ro['steps']:5d} {e.mean() if done else float('nan'):8.3f}")


if __name__ == "__main__":
    main()
