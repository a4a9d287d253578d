"""The generalist's training time (`make run`'s, seed 0, the default config) in this tree against
another revision's, both trained at the same time so that they share the machine's load.

Usage: python scripts/bench/generalist_train_time.py --against REV [--seed 0]

REV's tree is unpacked from git (`git archive REV`) into a temporary folder, and both trees run
`python -m finger_rl.learn.imitation --seed S --out FILE` (the training `finger-rl main` runs,
finger_rl.learn.imitation.train_policy) side by side with this checkout's Python; each tree's
own finger_rl is first on its path. A row per tree: the training's wall time as its policy file
records it (summary["wall_s"]), its demonstrations' time (the training's first progress line)
and its best clone check; then the ratio of the wall times (this tree / REV).
"""

from __future__ import annotations

import argparse
import os
import re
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
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = {"this tree": ROOT, f"{args.against}": unpack(args.against, tmp)}
        jobs = {}
        for i, (name, tree) in enumerate(trees.items()):
            out, log = tmp / f"policy{i}.pt", tmp / f"log{i}.txt"
            jobs[name] = (start(tree, args.seed, out, log), out, log)
        for name, (proc, _, log) in jobs.items():
            if proc.wait() != 0:
                print(f"{name}: the training failed:\n{log.read_text()[-2000:]}", file=sys.stderr)
                return 1
        print(f"seed {args.seed}, both trainings at the same time")
        print("| tree | training | demonstrations | best clone check |")
        print("|---|---|---|---|")
        walls = []
        for name, (_, out, log) in jobs.items():
            text, wall = row(name, out, log)
            walls.append(wall)
            print(text)
        print(f"ratio of the training times (this tree / {args.against}): {walls[0] / walls[1]:.2f}")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
