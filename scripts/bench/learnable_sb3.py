"""How far Stable-Baselines3 gets on the learnable variant in a fixed wall-clock budget.

    python scripts/sb3_learnable.py --algo sac --minutes 60 --out runs/sb3-learnable-sac

Trains SB3's SAC or TD3 on finger_rl/FingerTrajectoryLearnable-v0 (the paper's task with a
failure that charges the discounted steps it cuts off, and gravity compensation) with the
hyperparameters of configs/rl_zoo3/<algo>.yml, and every --eval-minutes runs the deterministic
policy through the noiseless check the trainer uses (both paper trajectories, scale 1, the
paper's reward: failure_cost "paper", gravity compensation kept since the policy acts through
it). Writes evaluations.csv and prints one row per evaluation: env steps, steps completed,
return, waypoint error (mm).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import gymnasium as gym
import torch
import yaml

import finger_rl
from finger_rl import evaluate as ev

HERE = Path(__file__).resolve().parent.parent


def hyperparameters(algo: str) -> dict:
    """The rl-zoo3 file's entry for the learnable env, as SB3 keyword arguments."""
    spec = yaml.safe_load((HERE / "configs" / "rl_zoo3" / f"{algo}.yml").read_text())[finger_rl.LEARNABLE_ENV_ID]
    spec = {k: v for k, v in spec.items() if k not in ("n_timesteps", "policy")}
    if spec.pop("noise_type", None) == "normal":  # rl-zoo3's way of naming TD3's action noise
        import numpy as np
        from stable_baselines3.common.noise import NormalActionNoise

        spec["action_noise"] = NormalActionNoise(np.zeros(3), np.full(3, spec.pop("noise_std")))
    return spec


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", choices=("sac", "td3"), default="sac")
    p.add_argument("--minutes", type=float, default=60.0)
    p.add_argument("--eval-minutes", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    env = gym.make(finger_rl.LEARNABLE_ENV_ID, selector="sinusoidal")
    model = getattr(sb3, args.algo.upper())("MlpPolicy", env, seed=args.seed, verbose=0, device="cpu", **hyperparameters(args.algo))
    log = args.out / "evaluations.csv"
    fields = ["wall_min", "env_steps"] + [f"{s}_{k}" for s in ev.PAPER_SELECTORS for k in ("steps", "return", "waypoint_mm")]
    with open(log, "w", newline="") as fh:
        csv.DictWriter(fh, fields).writeheader()

    def evaluate(wall_min):
        check = ev.noiseless_check(lambda obs: model.predict(obs, deterministic=True)[0], 1.0, gravity_compensation=True)
        row = {"wall_min": round(wall_min, 2), "env_steps": model.num_timesteps}
        for sel, r in check.items():
            row.update({f"{sel}_steps": r["steps"], f"{sel}_return": round(r["return"], 1), f"{sel}_waypoint_mm": round(r["waypoint_mm"], 3)})
        with open(log, "a", newline="") as fh:
            csv.DictWriter(fh, fields).writerow(row)
        print(row, flush=True)

    class Budget(BaseCallback):
        """Stops at the wall-clock budget; evaluates every eval_minutes; alternates the trajectory."""

        def __init__(self):
            super().__init__()
            self.t0 = time.perf_counter()
            self.next_eval = args.eval_minutes
            self.episodes = 0

        def _on_step(self) -> bool:
            if self.locals["dones"][0]:  # the paper's Algorithm 1 alternates the two trajectories
                self.episodes += 1
                self.training_env.env_method("reset", options={"selector": ev.PAPER_SELECTORS[self.episodes % 2]})
            minutes = (time.perf_counter() - self.t0) / 60
            if minutes >= self.next_eval:
                self.next_eval += args.eval_minutes
                evaluate(minutes)
            return minutes < args.minutes

    model.learn(total_timesteps=10**9, callback=Budget())
    evaluate(args.minutes)


if __name__ == "__main__":
    main()
