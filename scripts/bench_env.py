"""Benchmark of the environment: env.step throughput (reward and observation included) for the
single env with the default and the `paper` integrator, and for the batched env at N = 64, 1024.

Usage: python scripts/bench_env.py

Targets (issue 3, this 2-core machine, the default integrator): >= 5,000 steps/s single and
>= 50,000 env-steps/s batched at N = 1024.

The actions replay one computed-torque episode on the sinusoidal path, so the fingers move as in
a real episode; episodes that end are reset (single) or autoreset (batched), and that cost is
included.
"""

from __future__ import annotations

import time

import numpy as np

from finger_rl import dynamics as dy
from finger_rl import env as fenv
from finger_rl.controllers import ComputedTorqueController

SINGLE_TARGET = 5_000
BATCH_TARGET = 50_000


def recorded_actions():
    env = fenv.FingerTrajectoryEnv(selector="sinusoidal")
    ctrl = ComputedTorqueController("sinusoidal")
    obs, _ = env.reset(seed=0)
    actions = []
    for _ in range(1000):
        a = ctrl(obs)
        actions.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return np.array(actions, dtype=np.float32)


def time_single(integrator, actions, min_time=1.0, max_steps=5000):
    env = fenv.FingerTrajectoryEnv(selector="sinusoidal", integrator=integrator)
    env.reset(seed=0)
    k, n, start = 0, 0, time.perf_counter()
    while True:
        _, _, term, trunc, _ = env.step(actions[k])
        k += 1
        n += 1
        if term or trunc or k == len(actions):
            env.reset()
            k = 0
        elapsed = time.perf_counter() - start
        if elapsed >= min_time or n >= max_steps:
            return n / elapsed


def time_batched(n, actions, min_time=1.5):
    rng = np.random.default_rng(0)
    selectors = [("sinusoidal", "linear", "M2575", "M5050", "M7525")[i % 5] for i in range(n)]
    venv = fenv.FingerTrajectoryVectorEnv(num_envs=n, selectors=selectors, scales=rng.uniform(0.9, 1.25, n))
    venv.reset(seed=0)
    batch = np.repeat(actions[:, None, :], n, axis=1)
    venv.step(batch[0])  # warm up
    k, steps, start = 1, 0, time.perf_counter()
    while True:
        venv.step(batch[k % len(actions)])
        k += 1
        steps += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time and steps >= 5:
            return n * steps / elapsed, venv.dynamics.threads


def main():
    actions = recorded_actions()
    default = dy.DEFAULT_INTEGRATOR
    print(f"env.step throughput (reward, observation and info included); default integrator {default!r}")
    print(f"\n{'env':<28} {'steps/s':>12} {'target':>10} {'ratio':>7}")
    single = time_single(default, actions)
    print(f"{'single, ' + default:<28} {single:12.0f} {SINGLE_TARGET:10d} {single / SINGLE_TARGET:6.2f}x")
    paper = time_single("paper", actions, min_time=1.0, max_steps=150)
    print(f"{'single, paper':<28} {paper:12.0f} {'-':>10} {'':>7}")
    for n in (64, 1024):
        rate, threads = time_batched(n, actions)
        target = BATCH_TARGET if n == 1024 else None
        label = f"batched N={n} ({threads} thr)"
        if target:
            print(f"{label:<28} {rate:12.0f} {target:10d} {rate / target:6.2f}x")
        else:
            print(f"{label:<28} {rate:12.0f} {'-':>10} {'':>7}")


if __name__ == "__main__":
    main()
