"""Benchmark: the closed-form chain's forms against Pinocchio, timed in the same run.

Usage: python scripts/bench/bench_chain.py [--quick] [--rounds 7]

Forms (finger_rl.sim.equations is where the equations are written; each form evaluates it):
  - float: one finger in plain Python floats, ChainBatch.mass_matrix_1 and bias_1, what the
    generalist's lean control step calls (finger_rl.agents.generalist_step.FingerMemory);
  - numpy: N fingers as arrays, ChainBatch.mass_matrix, bias and accel, and
    lagrange.BatchedChain.forward_dynamics (the batched env's backend="lagrange");
  - torch: the residual generalist's base (finger_rl.deploy.residual.ComputedTorqueBase), N rows.
Pinocchio's pin.crba and pin.aba on one finger are timed in the same rounds, and every form is
given as us per call and as its ratio to them (per finger for the batched forms). The figure is
the best of `rounds` interleaved rounds (each a loop of calls) in this process's CPU time (one
thread), which other work on a loaded machine disturbs least.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import pinocchio as pin
import torch

from finger_rl.deploy import residual
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim import lagrange
from finger_rl.sim.chain import ChainBatch


def per_call(fn, calls: int) -> float:
    """us of this process's CPU time per call of fn() over `calls` calls."""
    start = time.process_time()
    for _ in range(calls):
        fn()
    return (time.process_time() - start) / calls * 1e6


def cases(n_batch: int, rng):
    """(name, fingers per call, fn, calls per round) of every form."""
    model, _ = dy.load_model(fg.PAPER_FINGER)
    data = model.createData()
    q1, v1, tau1 = fg.REST + 0.3, np.array([1.0, -2.0, 3.0]), np.array([0.05, 0.02, 0.01])
    one = ChainBatch([1.0])
    ql, vl = q1.tolist(), v1.tolist()
    one.mass_matrix_1(ql)  # builds its float constants once, as the control loop's first step does
    scales = rng.uniform(0.9, 1.25, n_batch)
    batch = ChainBatch(scales, rng.uniform(0.8, 1.2, (n_batch, 3)), rng.uniform(0.8, 1.2, (n_batch, 3)))
    q = fg.REST + rng.uniform(-0.3, 0.3, (n_batch, 3))
    v, tau = rng.normal(size=(n_batch, 3)), 0.05 * rng.normal(size=(n_batch, 3))
    closed = lagrange.BatchedChain.from_model(model, n_batch)
    base = residual.ComputedTorqueBase(residual.base_parameters("computed-torque"))
    x = torch.from_numpy(rng.normal(size=(n_batch, 28)))
    x[:, 8] = torch.from_numpy(scales)
    many = max(20, 20_000 // n_batch)
    return [
        ("pin.crba (1 finger)", 1, lambda: pin.crba(model, data, q1), 20_000),
        ("pin.aba (1 finger)", 1, lambda: pin.aba(model, data, q1, v1, tau1), 20_000),
        ("float mass_matrix_1", 1, lambda: one.mass_matrix_1(ql), 20_000),
        ("float bias_1", 1, lambda: one.bias_1(ql, vl), 20_000),
        (f"numpy mass_matrix (N={n_batch})", n_batch, lambda: batch.mass_matrix(q), many),
        (f"numpy bias (N={n_batch})", n_batch, lambda: batch.bias(q, v), many),
        (f"numpy accel (N={n_batch})", n_batch, lambda: batch.accel(q, v, tau), many),
        (f"BatchedChain fwd (N={n_batch})", n_batch, lambda: closed.forward_dynamics(q, v, tau), many),
        (f"torch base (N={n_batch})", n_batch, lambda: base(x), max(20, many // 4)),
    ]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 rounds, a batch of 64 only")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rounds = 3 if args.quick else args.rounds
    batches = (64,) if args.quick else (1, 64, 1024)
    rng = np.random.default_rng(0)
    print(
        f"best of {rounds} interleaved rounds, CPU time, one thread; ratios to one finger's pin.crba, pin.aba"
    )
    print(f"{'form':34s} {'us/call':>9s} {'us/finger':>10s} {'/crba':>7s} {'/aba':>7s}")
    for n in batches:
        forms = cases(n, rng)
        best = {name: float("inf") for name, *_ in forms}
        for _ in range(rounds):
            for name, _, fn, calls in forms:
                best[name] = min(best[name], per_call(fn, max(1, calls // 4)))
        crba, aba = best["pin.crba (1 finger)"], best["pin.aba (1 finger)"]
        for name, fingers, _, _ in forms:
            if n != batches[0] and fingers == 1:
                continue  # the single-finger forms once, with the first batch
            us = best[name]
            each = us / fingers
            print(f"{name:34s} {us:9.2f} {each:10.3f} {each / crba:7.2f} {each / aba:7.2f}")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
