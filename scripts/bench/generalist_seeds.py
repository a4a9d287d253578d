"""The generalist's default config trained with several seeds, each held to its robustness table.

Usage: python scripts/bench/generalist_seeds.py [--seeds 0 1 2] [--out DIR] [--jobs 2] [--set KEY=JSON ...]

Each seed trains the default GeneralistConfig exactly as `make run` does
(finger_rl.cli.mainjob.train_generalist, with its torch threads, or one each with --jobs 2 or
more; seed 0 is `make run`'s; a finished policy of the same config in --out is kept, as `make run`
keeps it), then runs the 71-row robustness table on it. A row per seed: rows completed, rows
meeting their goal, the training's wall time (as the policy file records it) and the rows missed
with their settled mean and final-point error (mm). The trained weights depend on the CPU kind
(docs/reproducibility.md), so the results file names the machine.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from finger_rl.cli import mainjob
from finger_rl.eval import robustness as rb
from finger_rl.learn import imitation
from finger_rl.learn.policy import load_policy


def one_seed(seed: int, out: Path, overrides: dict | None = None, threads: int | None = None) -> str:
    path, summary, _ = mainjob.train_generalist(
        out / f"seed{seed}", seed, overrides=overrides, say=lambda _text: None, threads=threads
    )
    wall = summary["wall_s"]  # the training's own time, as its policy file records it
    table = rb.robustness_table(load_policy(path), reference=False, rows=rb.original_cases())
    s = rb.summary(table)
    missed = []
    for r in table:
        if not r["meets_goal"]:
            p = r["policy"]
            mean = (r["settling"] or {}).get("policy_mean_mm", p["mean_mm"])
            status = "completed" if p["completed"] else f"fail@{p['failure_step']}"
            missed.append(f"{r['case']} ({status}, mean {mean:.3f}, final {p['final_mm']:.3f})")
    return (
        f"| {seed} | {s['completed']}/{s['rows']} | {s['meet_goal']}/{s['rows']} | {wall:.0f} s | "
        f"{'; '.join(missed) or '-'} |"
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--out", type=Path, default=None, help="where the policies go (default: a temp dir)")
    p.add_argument("--jobs", type=int, default=1, help="seeds trained at once, one process each (default 1)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=JSON", help="override a GeneralistConfig field"
    )
    args = p.parse_args(argv)
    overrides = imitation.parse_overrides(args.set)
    if overrides:
        print(f"config overrides: {json.dumps(overrides)}")
    print("| seed | completed | meet their goal | training | rows missed (settled mean, final; mm) |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        if args.jobs > 1:  # the training's wall time then includes the other jobs' share of the cores
            n = len(args.seeds)  # one torch thread each: two jobs of two threads on two cores collapse
            with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
                for line in pool.map(one_seed, args.seeds, [out] * n, [overrides] * n, [1] * n):
                    print(line, flush=True)
        else:
            for seed in args.seeds:
                print(one_seed(seed, out, overrides), flush=True)
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
