"""A study: TD3 or DDPG on top of the learned state predictor of ctbase_what_it_lacks.py, on the plain
computed-torque base: does RL add something measurable to it?

Usage: python scripts/studies/ctbase_predictor_rl.py --predictor FILE [--seed 0] [--rounds 8]
       [--reach 0.05 0.02 0.005] [--learner td3|ddpg]

FILE is written by `python scripts/studies/ctbase_what_it_lacks.py --save FILE`. The policy is
that study's variant 6 (the base on the learned prediction, through the told lag's inversion, its
estimate told the applied torque) plus a torque residual added to the torque wanted before the
inversion: a ResidualNet of the "computed-torque" base (its 60 inputs, computed on the predicted
state; tanh times `--reach`, in units of 0.1 N m; its last layer zero, so round 0 is variant 6
itself). The residual is trained by the project's TD3 or DDPG update
(finger_rl.learn.hardware.ResidualTD3, ResidualDDPG) with the hardware policy's learners'
settings: episodes of 16 fresh hardware draws, 200 steps, then 2 updates per step of the batch
(after its episodes, where the hardware policy's learners update during them), the shaped reward
(1 - min(e, 2) per step, -10 at a failure, masked), Gaussian exploration of 0.1 of the reach, and
the TD3+BC anchor pulling the residual toward zero (the warm start) on the warm start's own steps.
After each round, a check on 32 held-out hardware draws (200 steps, failures 10 mm); the kept
residual is the best checked one, round 0 included. Then the 51 episodes of
scripts/bench/hardware_rl.py for round 0 and the kept one, with that bench's summary and their
ratios to the plain base alone.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from finger_rl.agents import hardware_policy as hp
from finger_rl.learn import hardware as hw
from finger_rl.tasks import fleet
from finger_rl.tasks.env_checks import TORQUE_SCALE as TS

HERE = Path(__file__).resolve().parent
BASE = "computed-torque"


def memory_class(lacks, predictor):
    """The memory of variant 6 plus a torque residual (module docstring)."""

    class Predicted(lacks.ToldApplied):
        def features(self, obs):
            return super().features(lacks.predicted(predictor, self, np.asarray(obs, float)))

        def command(self, residual):
            return self.commit(self.propose(np.asarray(residual, float) * TS))

    return Predicted


class Policy:
    """The batched form that finger_rl.learn.hardware.validate drives: batched(scales, d, lag)."""

    def __init__(self, memory, actor=None):
        self.memory, self.actor = memory, actor

    def __call__(self, batch):
        return self

    def batched(self, scales, delays, lags):
        m = self.memory(scales, delays, lags)

        def act(obs):
            x = m.features(obs)
            zero = np.zeros((m.n, 3))
            return m.command(zero if self.actor is None else hp.residual_of(self.actor, x))

        return act


def rollouts(memory, actor, cases, seed, horizon, noise=None, torch_gen=None):
    """One batch: (x, a, reward, next x, failed) per step of the fingers in range, the steps' x and
    the batch's step count."""
    batch = fleet.episodes(cases, seed, horizon)
    m = memory(*hw.told(batch))
    reach = actor.action_scale.numpy().astype(float)
    out, pending, xs = [], None, []
    while not batch.done:
        alive = batch.alive.copy()
        x = m.features(batch.obs)
        xs.append(x[alive])
        if pending is not None:
            rows, px, pa, pr = pending
            out.append((px[rows], pa[rows], pr[rows], x[rows], np.zeros(rows.sum())))
        a = hp.residual_of(actor, x)
        if noise:
            a = a + torch.randn((m.n, 3), generator=torch_gen).numpy() * noise * reach
        a = np.clip(a, -reach, reach)
        batch.step(m.command(a))
        reward, failed = hw.step_reward(batch, alive)
        out.append((x[failed], a[failed], reward[failed], x[failed], np.ones(failed.sum())))
        pending = (alive & ~failed, x, a, reward)
    batch.env.close()
    return out, np.concatenate(xs), batch.k


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--predictor", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--reach", type=float, nargs=3, default=(0.05, 0.02, 0.005))
    p.add_argument("--learner", choices=("td3", "ddpg"), default="td3")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(HERE.parent / "bench"))
    import ctbase_what_it_lacks as lacks  # the predictor and the variants
    import hardware_reference as ref
    import hardware_rl as bench

    saved = torch.load(args.predictor, weights_only=True)
    predictor = lacks.Predictor(saved["n_inputs"])
    predictor.load_state_dict(saved["state"])
    predictor.eval()
    memory = memory_class(lacks, predictor)
    cfg = hw.HardwareTrainConfig(seed=args.seed, base=BASE, horizon=200, updates_per_step=2)
    rng = np.random.default_rng([args.seed, 7])
    torch_gen = torch.Generator().manual_seed(args.seed)
    actor = hp.ResidualNet(base=BASE, action_scale=tuple(args.reach))
    t0 = time.perf_counter()
    _, demo_x, _ = rollouts(memory, actor, [hw.hardware_case(rng) for _ in range(16)], 9000 + args.seed, 200)
    actor.standardise(demo_x)
    demos = (demo_x, np.zeros((len(demo_x), 3)))
    agent = hw.make_agent(args.learner, cfg, actor)
    replay = hw.Replay(args.rounds * 16 * 201, actor.n_inputs)  # (a failure adds one row more)
    cases = hw.validation_cases(args.seed, 32)

    def check():
        return hw.validate(Policy(memory, actor.eval()), cases, 200)

    first = check()
    best = (first["score"], {k: v.clone() for k, v in actor.state_dict().items()}, 0)
    print(f"round 0: validation {first['survived']}/32 kept, score {first['score']:.3f} mm", flush=True)
    for r in range(1, args.rounds + 1):
        actor.train()
        batch_steps = rollouts(
            memory,
            actor,
            [hw.hardware_case(rng) for _ in range(16)],
            9100 + 100 * args.seed + r,
            200,
            0.1,
            torch_gen,
        )
        steps, _, n_steps = batch_steps
        for chunk in steps:
            replay.add(*chunk)
        for _ in range(cfg.updates_per_step * n_steps):
            if replay.size >= cfg.batch_size:
                idx = rng.integers(0, len(demos[0]), cfg.batch_size)
                agent.update(
                    replay.sample(rng, cfg.batch_size),
                    (demos[0][idx], demos[1][idx]),
                    update_actor=agent.updates >= cfg.critic_warmup,
                )
        row = check()
        print(
            f"round {r}: validation {row['survived']}/32 kept, score {row['score']:.3f} mm, "
            f"{agent.updates} updates, {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
        if row["score"] < best[0]:
            best = (row["score"], {k: v.clone() for k, v in actor.state_dict().items()}, r)
    fingers, keys = bench.bench_fingers(ref)

    base = bench.run(Policy(hp.ComputedTorqueMemory), fingers)
    warm = bench.run(Policy(memory), fingers)
    actor.load_state_dict(best[1])
    kept = bench.run(Policy(memory, actor.eval()), fingers)
    for label, cells in (("round 0 (the predictor policy)", warm), (f"kept, round {best[2]}", kept)):
        print(f"{label}: {bench.summary(cells)}; {bench.against_base(cells, base)}")
        missed = [f"{k[0]}/{k[1]} {c[0]}" for k, c in zip(keys, cells, strict=True) if c[0] != "yes"]
        print("  not completed: " + ("; ".join(missed) or "-"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
