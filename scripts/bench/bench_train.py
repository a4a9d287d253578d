"""Training throughput: agent updates per second, and env steps per second of the RL loop, per
config and algorithm, in one process (one torch thread).

    python scripts/bench/bench_train.py                 # paper and fast, ddpg; td3 and sac on fast
    python scripts/bench/bench_train.py --updates 300

"updates/s" times agent.update alone on a filled buffer, twice on the same batches: as it is now
(the critics frozen during the actor's backward, one foreach soft update over every target) and
as it was before (the critics' weight gradients computed and dropped, a per-parameter soft
update), the previous implementation restored in this process, in alternating blocks (median of
5 each). "new / old" is their ratio; the
two give bit-identical parameters (tests/agents/test_ddpg_parts.py). "env-steps/s" times the whole loop
step (policy, OU noise, vector env step, buffer insert, updates) per transition; with num_envs 8,
8 fingers step together. The last column is each loop's ratio to the paper config's.

The noiseless evaluation together against one by one is timed by scripts/bench/bench_eval.py.

    python scripts/bench/bench_train.py --floor       # where fast's update goes, per batch size

--floor profiles `fast`'s agent.update (torch.profiler, self time per op) at each batch size
and prints the time in its matrix multiplies (aten::addmm, aten::mm). Whatever is done to the
rest, an update of the same algorithm and batch cannot take less than its multiplies, so the
update's unprofiled time over that is an estimate of the most any same-algorithm saving could
give (the profiled multiplies are the same kernels, timed in the same process); a larger one
needs fewer multiplies (a smaller batch or fewer updates per env step, scripts/studies/study_utd.py).
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from finger_rl.agents import base
from finger_rl.learn.config import load_config
from finger_rl.learn.trainer import Trainer

AGENT_MODULES = ("finger_rl.agents.ddpg", "finger_rl.agents.td3", "finger_rl.agents.sac")


def _plain_soft_update(pairs, tau):
    with torch.no_grad():
        for target, source in pairs:
            for t, s in zip(target.parameters(), source.parameters(), strict=True):
                t.mul_(1.0 - tau).add_(s, alpha=tau)


@contextlib.contextmanager
def previous_update():
    """The update without the savings: nothing frozen, per-parameter soft updates."""
    saved = [(base, "frozen", base.frozen)] + [
        (sys.modules[m], "soft_update", sys.modules[m].soft_update) for m in AGENT_MODULES
    ]
    base.frozen = lambda modules: contextlib.nullcontext()
    for m in AGENT_MODULES:
        sys.modules[m].soft_update = _plain_soft_update
    try:
        yield
    finally:
        for module, name, value in saved:
            setattr(module, name, value)


def updates_per_s(old_agent, new_agent, batches, blocks=5):
    """(new, old) updates per second, each the median over `blocks` alternating blocks of the
    same batches, so load on a shared machine hits both alike."""
    for agent, previous in ((old_agent, True), (new_agent, False)):  # warm-up
        with previous_update() if previous else contextlib.nullcontext():
            for b in batches[:10]:
                agent.update(b)
    rates = {True: [], False: []}
    for _ in range(blocks):
        for agent, previous in ((old_agent, True), (new_agent, False)):
            with previous_update() if previous else contextlib.nullcontext():
                t0 = time.perf_counter()
                for b in batches:
                    agent.update(b)
                rates[previous].append(len(batches) / (time.perf_counter() - t0))
    return statistics.median(rates[False]), statistics.median(rates[True])


def measure(config, updates):
    # the modules the switch patches
    import finger_rl.agents.ddpg  # noqa: F401
    import finger_rl.agents.sac
    import finger_rl.agents.td3  # noqa: F401

    with tempfile.TemporaryDirectory() as tmp:
        config = config.replace(bc_updates=0, bc_episodes=0, critic_warmup=0)
        rng = np.random.default_rng(0)
        fill = Trainer(config, Path(tmp) / "fill")
        for i in range(max(config.batch_size, 2000)):
            fill.buffer.add(
                rng.normal(size=8), rng.uniform(-1, 1, 3), -rng.uniform(), rng.normal(size=8), i % 7 == 0
            )
        batches = [
            fill.buffer.sample(rng, config.batch_size, config.failure_fraction) for _ in range(updates)
        ]
        trainer = Trainer(config, Path(tmp) / "new")
        new, old = updates_per_s(Trainer(config, Path(tmp) / "old").agent, trainer.agent, batches)
        trainer.buffer = fill.buffer
        calls = max(1, updates // config.num_envs)
        t0 = time.perf_counter()
        for _ in range(calls):
            trainer.step()  # episodes end and restart on their own
        per_step = (time.perf_counter() - t0) / (calls * config.num_envs)
    return new, old, 1.0 / per_step


def multiply_share(batch_size, updates=20):
    """(ms per update unprofiled, ms per update profiled, ms of it in matrix multiplies) for
    fast's DDPG agent at this batch size, on a filled buffer."""
    from torch.profiler import ProfilerActivity, profile

    config = load_config("fast").replace(batch_size=batch_size, bc_updates=0, bc_episodes=0, critic_warmup=0)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(config, Path(tmp) / "floor")
        rng = np.random.default_rng(0)
        for i in range(max(batch_size, 2000)):
            trainer.buffer.add(
                rng.normal(size=8), rng.uniform(-1, 1, 3), -rng.uniform(), rng.normal(size=8), i % 7 == 0
            )
        batches = [trainer.buffer.sample(rng, batch_size, config.failure_fraction) for _ in range(updates)]
        for b in batches:  # warm-up
            trainer.agent.update(b)
        t0 = time.perf_counter()
        for b in batches:
            trainer.agent.update(b)
        plain = (time.perf_counter() - t0) / updates
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for b in batches:
                trainer.agent.update(b)
        ops = prof.key_averages()
        total = sum(e.self_cpu_time_total for e in ops) / updates
        multiplies = sum(e.self_cpu_time_total for e in ops if e.key in ("aten::addmm", "aten::mm")) / updates
    return plain * 1e3, total / 1e3, multiplies / 1e3


def floor(batch_sizes):
    print(f"{'batch':>5} {'ms/update':>10} {'profiled':>9} {'multiplies':>11} {'share':>6} {'ceiling':>8}")
    for b in batch_sizes:
        plain, total, multiplies = multiply_share(b)
        print(
            f"{b:5d} {plain:10.2f} {total:9.2f} {multiplies:11.2f} "
            f"{multiplies / total:6.0%} {plain / multiplies:7.2f}x",
            flush=True,
        )
    print(
        "share: of the profiled ops' self time; ceiling: the "
        "update's unprofiled ms over its multiplies' ms, an estimate\n"
        "of the most any same-algorithm saving could give this batch's update"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=100, help="updates per timed block")
    p.add_argument(
        "--floor",
        type=int,
        nargs="*",
        default=None,
        metavar="BATCH",
        help="only profile fast's update at these batch sizes (default 256 64 32)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.floor is not None:
        floor(args.floor or [256, 64, 32])
        return 0
    rows = [
        ("paper", "ddpg", 1),
        ("fast", "ddpg", 1),
        ("fast", "td3", 1),
        ("fast", "sac", 1),
        ("fast", "ddpg", 8),
    ]
    results = {}
    print(
        f"{'config':<6} {'algo':<5} {'envs':>4} {'batch':>5} "
        f"{'updates/s':>10} {'old upd/s':>10} {'new / old':>9} "
        f"{'env-steps/s':>12} {'loop vs paper':>14}"
    )
    for name, algo, envs in rows:
        config = load_config(name).replace(algo=algo, num_envs=envs)
        new, old, sps = measure(config, args.updates)
        results[(name, algo, envs)] = sps
        ratio = sps / results[("paper", "ddpg", 1)]
        print(
            f"{name:<6} {algo:<5} {envs:4d} {config.batch_size:5d} {new:10.1f} "
            f"{old:10.1f} {new / old:8.2f}x {sps:12.1f} {ratio:13.2f}x",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
