"""A study: on the plain computed-torque base (the shipped generalist's, which knows nothing of the
delay or the lag), a residual that is linear in the policy's own features, its gains a function of
the told delay and lag, beside the base alone and the lag's inversion written by hand (the MLP
residual of finger_rl.learn.hardware on this base is results/bench/hardware_rl_ctbase.txt's).

Usage: python scripts/studies/ctbase_linear_residual.py [--seed 0] [--batches 4] [--dagger 3]
       [--horizon 200] [--ridge 1e-6]

Why: the lag's exact inversion, what the plain base lacks most, is linear in two of the residual's
inputs (the base's command b and the torque u the told lag filter has applied, in action units:
r = k (b - u), k = 1 / (1 - exp(-1 ms / tau)) - 1), with a gain that depends only on the told lag.
A tanh MLP fitted to it is nowhere exact, and on this finger a residual error of 1 % of the reach
on the distal joint leaves the range within a few steps. The residual here is

    r = clip(W . (x' (x) c), -reach, reach),   x' = [CT_FEATURES row, 1],
    c = [1, k, k^2, d/5, (d/5)^2, k d/5]       (d the told delay in steps)

fitted per joint by ridge least squares (one solve, no gradient steps) on the labels of
finger_rl.learn.hardware.teacher_data (computed-torque-hw's command minus the base's, clipped to
the base's residual reach), first with the teacher driving, then `--dagger` rounds with the
student driving and the teacher labelling (DAgger), on `--batches` batches of 16 hardware draws
(finger_rl.learn.hardware.hardware_case) of `--horizon` steps. Then the 51 episodes of
scripts/bench/hardware_rl.py (the reference's 17 conditions at scale 1 on three paths), for the
base alone, the base plus the told lag's exact inversion written by hand (LagInversion: the
residual k (b - u), no learning; what a perfect fit of the lag's part would give) and the linear
residual after each round, with that bench's summary. Nothing here is RL; it asks whether a
residual of this form can carry what the base lacks.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from finger_rl.agents import hardware_policy as hp
from finger_rl.learn import hardware as hw

BENCH = Path(__file__).resolve().parents[1] / "bench"
BASE = "computed-torque"
_DELAY, _LAG = hp.CT_FEATURES.index("delay"), hp.CT_FEATURES.index("lag")


def conditioning(x: torch.Tensor) -> torch.Tensor:
    """c (N, 6) of feature rows x: powers of the lag inversion's gain k and of the delay."""
    tau = x[:, _LAG] * 20.0  # ms (the feature is lag / 20)
    safe = torch.where(tau > 0, tau, torch.ones_like(tau))
    k = torch.where(tau > 0, 1.0 / (-torch.expm1(-1.0 / safe)) - 1.0, torch.zeros_like(tau))
    d = x[:, _DELAY]  # delay / 5
    return torch.stack([torch.ones_like(k), k, k * k, d, d * d, k * d], dim=1)


def design(x: torch.Tensor) -> torch.Tensor:
    """x' (x) c: (N, (F + 1) * 6)."""
    xp = torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], dim=1)
    return (xp[:, :, None] * conditioning(x)[:, None, :]).reshape(len(x), -1)


class LinearGainResidual(nn.Module):
    """The residual r = clip(W . design(x), -reach, reach), in float64 (a ResidualNet's interface:
    its `base`, `action_scale` and a forward from feature rows)."""

    def __init__(self, weights=None):
        super().__init__()
        self.base = BASE
        self.register_buffer("action_scale", torch.as_tensor(hp.CT_REACH, dtype=torch.float64))
        n = (len(hp.CT_FEATURES) + 1) * 6
        self.register_buffer(
            "weights", torch.zeros(n, 3, dtype=torch.float64) if weights is None else weights
        )

    def forward(self, x):
        r = design(x.to(torch.float64)) @ self.weights
        return torch.maximum(torch.minimum(r, self.action_scale), -self.action_scale)


class LagInversion(LinearGainResidual):
    """The residual k (b - u) (module docstring): the weights that pick k times base minus applied."""

    def __init__(self):
        w = torch.zeros(len(hp.CT_FEATURES) + 1, 6, 3, dtype=torch.float64)
        for j in range(3):
            w[hp.CT_FEATURES.index(f"base{j + 1}"), 1, j] = 1.0
            w[hp.CT_FEATURES.index(f"applied{j + 1}"), 1, j] = -1.0
        super().__init__(w.reshape(-1, 3))


def ridge(x: np.ndarray, y: np.ndarray, lam: float) -> torch.Tensor:
    """The ridge least-squares weights (columns standardised for the penalty, then undone)."""
    a = design(torch.as_tensor(x, dtype=torch.float64)).numpy()
    scale = a.std(0)
    scale[scale < 1e-9] = 1.0
    scale[-6:] = 1.0  # ... except the constant's (its columns are the conditioning itself)
    an = a / scale
    gram = an.T @ an + lam * len(an) * np.eye(an.shape[1])
    w = np.linalg.solve(gram, an.T @ y) / scale[:, None]
    return torch.as_tensor(w)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batches", type=int, default=4, help="teacher batches of 16 draws (default 4)")
    p.add_argument("--dagger", type=int, default=3, help="DAgger rounds of 16 draws each (default 3)")
    p.add_argument("--horizon", type=int, default=200)
    p.add_argument("--ridge", type=float, default=1e-6)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(BENCH))
    import hardware_reference as ref  # the reference's conditions and paths
    import hardware_rl as bench  # its episodes, runner and summary

    rng = np.random.default_rng(args.seed)
    fingers, keys = bench.bench_fingers(ref)

    def report(label, cells):
        print(f"{label}: {bench.summary(cells)}; {bench.against_base(cells, base)}")
        done = [f"{k[0]}/{k[1]}" for k, c in zip(keys, cells, strict=True) if c[0] == "yes"]
        print("  completed: " + ("; ".join(done) or "-"))

    base = bench.run(hp.HardwarePolicy.base_only(BASE), fingers)
    print(f"base alone: {bench.summary(base)}")
    report(
        "base + the lag's inversion by hand", bench.run(hp.HardwarePolicy(LagInversion(), base=BASE), fingers)
    )
    t0 = time.perf_counter()
    xs, ys = [], []
    for b in range(args.batches):
        cases = [hw.hardware_case(rng) for _ in range(16)]
        x, y, _ = hw.teacher_data(cases, 1000 * args.seed + b, args.horizon, only_kept=False, base=BASE)
        xs.append(x)
        ys.append(y)
    student = LinearGainResidual(ridge(np.concatenate(xs), np.concatenate(ys), args.ridge))
    for r in range(args.dagger + 1):
        if r:
            cases = [hw.hardware_case(rng) for _ in range(16)]
            seed = 1000 * args.seed + args.batches + r
            x, y, rows = hw.teacher_data(cases, seed, args.horizon, base=BASE, student=student)
            xs.append(x)
            ys.append(y)
            kept = sum(m["failure_step"] is None for m in rows)
            student = LinearGainResidual(ridge(np.concatenate(xs), np.concatenate(ys), args.ridge))
            print(f"DAgger round {r}: the student kept {kept}/16 in range for {args.horizon} steps")
        cells = bench.run(hp.HardwarePolicy(student, base=BASE), fingers)
        fit = np.mean((student(torch.as_tensor(np.concatenate(xs))).numpy() - np.concatenate(ys)) ** 2, 0)
        rms = ", ".join(f"{math.sqrt(v):.4f}" for v in fit)
        label = f"linear residual after round {r} ({sum(map(len, xs))} samples, fit rms {rms}"
        report(f"{label}; {time.perf_counter() - t0:.0f} s)", cells)
    return 0


if __name__ == "__main__":
    sys.exit(main())
