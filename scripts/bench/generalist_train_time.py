"""The generalist's training time (`make run`'s, seed 0, the default config) in this tree against
another revision's, each trained alone on the machine, as `make run` trains it.

Usage: python scripts/bench/generalist_train_time.py --against REV [--seed 0] [--rounds 1] [--same-work]

REV's tree is unpacked from git (`git archive REV`) into a temporary folder, and each tree runs
`python -m finger_rl.learn.imitation --seed S --out FILE` (the training `finger-rl main` runs,
finger_rl.learn.imitation.train_policy) with this checkout's Python; each tree's own finger_rl
is first on its path. The trainings run one at a time in the order this, REV, REV, this, once
per round, so that a drift in the machine's load falls on both trees alike. A row per training:
its wall time as its policy file records it (summary["wall_s"]), its demonstrations' time (the
training's first progress line) and its best clone check; then the ratio of the trees' median
wall times (this tree / REV). --same-work adds two trainings of this tree with REV's amount of
work (the fields of WORK_FIELDS where REV's default config differs, given by --set), last, and
their median's ratio to REV's: the time of the same work in both trees.
"""

from __future__ import annotations

import argparse
import json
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


def start(tree: Path, seed: int, out: Path, log: Path, sets=()) -> subprocess.Popen:
    """The training of `tree` (its finger_rl first on the path: -m puts the cwd first), its config's
    fields overridden by `sets` (KEY=JSON)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-m", "finger_rl.learn.imitation", "--seed", str(seed), "--out", str(out)]
    cmd += [arg for item in sets for arg in ("--set", item)]
    return subprocess.Popen(cmd, cwd=tree, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)


WORK_FIELDS = ("demos", "dagger_rounds", "dagger_episodes", "bc_updates", "round_updates", "batch")


def config_of(tree: Path) -> dict:
    """The default GeneralistConfig of `tree`, as JSON-able values."""
    code = (
        "import dataclasses, json; from finger_rl.learn.imitation import GeneralistConfig; "
        "print(json.dumps(dataclasses.asdict(GeneralistConfig())))"
    )
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True)
    return json.loads(done.stdout)


def same_work(this: Path, other: Path) -> list:
    """KEY=JSON overrides that give this tree's training the other tree's amount of work (its
    demonstrations, DAgger rounds and episodes, fit updates and batch)."""
    mine, theirs = config_of(this), config_of(other)
    return [
        f"{k}={json.dumps(theirs[k])}"
        for k in WORK_FIELDS
        if k in mine and k in theirs and mine[k] != theirs[k]
    ]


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
    p.add_argument(
        "--same-work",
        action="store_true",
        help="also train this tree twice with REV's amount of work (its demos, DAgger and update counts)",
    )
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = {"this tree": ROOT, f"{args.against}": unpack(args.against, tmp)}
        order = ["this tree", args.against, args.against, "this tree"] * max(args.rounds, 1)
        sets = {"this tree": [], args.against: []}
        if args.same_work:
            same = "this tree, REV's work"
            trees[same], sets[same] = ROOT, same_work(ROOT, trees[args.against])
            order += [same, same]
        rows, walls = [], {name: [] for name in trees}
        for i, name in enumerate(order):
            out, log = tmp / f"policy{i}.pt", tmp / f"log{i}.txt"
            if start(trees[name], args.seed, out, log, sets[name]).wait() != 0:
                print(f"{name}: the training failed:\n{log.read_text()[-2000:]}", file=sys.stderr)
                return 1
            text, wall = row(name, out, log)
            rows.append(text)
            walls[name].append(wall)
        print(f"seed {args.seed}, each training alone, in the order {', '.join(order)}")
        print("| tree | training | demonstrations | best clone check |")
        print("|---|---|---|---|")
        print("\n".join(rows))
        medians = {name: statistics.median(walls[name]) for name in trees}
        this, other = medians["this tree"], medians[args.against]
        print(f"ratio of the median training times (this tree / {args.against}): {this / other:.2f}")
        if args.same_work:
            print(
                f"this tree with {args.against}'s work ({' '.join(sets[same])}): ratio of the median "
                f"training times to {args.against}'s {medians[same] / other:.2f}"
            )
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
