"""The generalist's training time (`make run`'s, seed 0, the default config) in this tree against
another revision's, each trained alone on the machine, as `make run` trains it.

Usage: python scripts/bench/generalist_train_time.py --against REV [--seed 0] [--rounds 1]

REV's tree is unpacked from git (`git archive REV`) into a temporary folder, and each tree runs
`python -m finger_rl.learn.imitation --seed S --out FILE` (the training `finger-rl main` runs,
finger_rl.learn.imitation.train_policy) with this checkout's Python; each tree's own finger_rl
is first on its path. The trainings run one at a time in the order this, REV, REV, this, once
per round, so that a drift in the machine's load falls on both trees alike. A row per training:
its wall time as its policy file records it (summary["wall_s"]), its demonstrations' time (the
training's first progress line) and its best clone check; then the ratio of the trees' median
wall times (this tree / REV).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]


def unpack(rev: str, into: Path) -> Path:
    """REV's tree (git archive) in `into`/tree."""
    archive = into / "tree.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), rev], check=True)
    tree = into / "tree"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    return tree


def start(tree: Path, seed: int, out: Path, log: Path) -> subprocess.Popen:
    """The training of `tree` (its finger_rl first on the path: -m puts the cwd first)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-m", "finger_rl.learn.imitation", "--seed", str(seed), "--out", str(out)]
    return subprocess.Popen(cmd, cwd=tree, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)


def row(name: str, out: Path, log: Path) -> tuple[str, float]:
    meta = torch.load(out, weights_only=True)["metadata"]
    demos = re.search(r"^demonstrations: .*?, (\d+) s$", log.read_text(), re.M)
    b = meta["best_check"]
    return (
        f"| {name} | {meta['wall_s']:.0f} s | {demos.group(1) if demos else '?'} s | "
        f"{b['failures']} failures, {b['mean_mm']:.3f} mm, final {b['final_mm']:.3f} mm |",
        float(meta["wall_s"]),
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", required=True, help="the git revision to compare with (e.g. a commit)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rounds", type=int, default=1, help="rounds of this, REV, REV, this (default 1)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = {"this tree": ROOT, f"{args.against}": unpack(args.against, tmp)}
        order = ["this tree", args.against, args.against, "this tree"] * max(args.rounds, 1)
        rows, walls = [], {name: [] for name in trees}
        for i, name in enumerate(order):
            out, log = tmp / f"policy{i}.pt", tmp / f"log{i}.txt"
            if start(trees[name], args.seed, out, log).wait() != 0:
                print(f"{name}: the training failed:\n{log.read_text()[-2000:]}", file=sys.stderr)
                return 1
            text, wall = row(name, out, log)
            rows.append(text)
            walls[name].append(wall)
        print(f"seed {args.seed}, each training alone, in the order {', '.join(order)}")
        print("| tree | training | demonstrations | best clone check |")
        print("|---|---|---|---|")
        print("\n".join(rows))
        this, other = (statistics.median(walls[name]) for name in trees)
        print(f"ratio of the median training times (this tree / {args.against}): {this / other:.2f}")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
