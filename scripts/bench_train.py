"""Training throughput: agent updates per second and env steps per second of the RL loop, per
config and algorithm, in one process (one torch thread).

    python scripts/bench_train.py                 # paper and fast, ddpg; td3 and sac on fast
    python scripts/bench_train.py --updates 300

"updates/s" times agent.update alone on a filled buffer; "env-steps/s" times the whole loop
step (policy, OU noise, env step, buffer insert, updates) of Trainer._env_step, or with
num_envs 8 of Trainer._vector_step (8 fingers through the batched env, 8 transitions and 8
updates per call), per transition. The last column is each row's ratio to the paper config's
loop, measured in the same process.

Then the noiseless evaluation of configs/all_scales.toml (both trajectories at 8 scales, 16
episodes): through the batched env (evaluate.batched_check) against the same 16 episodes one
by one (evaluate.noiseless_check), on the pretrained actor.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from finger_rl import evaluate as ev
from finger_rl.config import load_config
from finger_rl.policy import load_policy
from finger_rl.train import Trainer

ROOT = Path(__file__).resolve().parents[1]


def measure(config, updates):
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(dataclasses.replace(config, bc_updates=0, bc_episodes=0, critic_warmup=0).validate(), tmp)
        rng = np.random.default_rng(0)
        for i in range(max(config.batch_size, 2000)):
            trainer.buffer.add(rng.normal(size=8), rng.uniform(-1, 1, 3), -rng.uniform(), rng.normal(size=8), i % 7 == 0)
        agent = trainer.agent
        batches = [trainer.buffer.sample(rng, config.batch_size, config.failure_fraction) for _ in range(updates)]
        for b in batches[:10]:
            agent.update(b)
        t0 = time.perf_counter()
        for b in batches:
            agent.update(b)
        per_update = (time.perf_counter() - t0) / updates
        # the loop: start an episode and keep stepping (episodes end and restart on their own)
        trainer.state.in_episode = False
        step = trainer._vector_step if trainer.vector else trainer._env_step
        calls = max(1, updates // config.num_envs)
        t0 = time.perf_counter()
        for _ in range(calls):
            step()
        per_step = (time.perf_counter() - t0) / (calls * config.num_envs)
    return 1.0 / per_update, 1.0 / per_step


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=200)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = [("paper", "ddpg", 1), ("fast", "ddpg", 1), ("fast", "td3", 1), ("fast", "sac", 1), ("fast", "ddpg", 8)]
    results = {}
    print(f"{'config':<6} {'algo':<5} {'envs':>4} {'batch':>5} {'updates/s':>10} {'env-steps/s':>12} {'loop vs paper':>14}")
    for name, algo, envs in rows:
        config = dataclasses.replace(load_config(name), algo=algo, num_envs=envs).validate()
        ups, sps = measure(config, args.updates)
        results[(name, algo, envs)] = sps
        ratio = sps / results[("paper", "ddpg", 1)]
        print(f"{name:<6} {algo:<5} {envs:4d} {config.batch_size:5d} {ups:10.1f} {sps:12.1f} {ratio:13.2f}x", flush=True)
    scales = load_config(ROOT / "configs" / "all_scales.toml").eval_scales
    policy = load_policy("pretrained")
    ev.batched_check(lambda obs, s: policy(obs), scales)  # build and cache the models first
    t0 = time.perf_counter()
    ev.batched_check(lambda obs, s: policy(obs), scales)
    batched = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in scales:
        ev.noiseless_check(policy, s)
    alone = time.perf_counter() - t0
    print(f"noiseless evaluation, 2 trajectories x {len(scales)} scales: batched env {batched:.2f} s, "
          f"one by one {alone:.2f} s, {alone / batched:.1f}x faster batched")
    return 0


if __name__ == "__main__":
    sys.exit(main())
