"""The 71 original rows of the robustness table on every checkpoint that the generalist's training
checks, not only the one it keeps: how steady the table is from one checkpoint to the next.

Usage: python scripts/studies/checkpoint_tables.py SEED [--set KEY=JSON ...]   (a training and
one table per clone check; a few minutes)

One line per clone check: its round, its validation score (failures; waypoint plus half the
final-point error, mm), how many of the 71 rows it meets and which it misses; "kept" marks the
one the training keeps.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from finger_rl.agents.generalist import Actor, save
from finger_rl.eval import robustness as rb
from finger_rl.learn import imitation as im
from finger_rl.learn.policy import load_policy


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("seed", type=int)
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON")
    args = p.parse_args(argv)
    cfg = im.config_for(args.seed, im.parse_overrides(args.set))
    checked = []
    _, summary = im.train(cfg, log=lambda _text: None, on_check=lambda c, w: checked.append((c, w)))
    torch.set_num_threads(1)
    n_inputs = len(im.INPUTS if cfg.disturbance else im.INPUTS_V1)
    print(f"seed {args.seed}, {' '.join(args.set) or 'the default config'}")
    print("| check | round | validation score | meets | rows missed |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for i, (c, weights) in enumerate(checked):
            actor = Actor(cfg.hidden, n_inputs=n_inputs, base=cfg.base)
            actor.load_state_dict(weights)
            path = Path(tmp) / f"check{i}.pt"
            save(path, actor.eval(), {"config": summary["config"]})
            table = rb.robustness_table(load_policy(path), reference=False, rows=rb.original_cases())
            s = rb.summary(table)
            missed = [r["case"] for r in table if not r["meets_goal"]]
            kept = " (kept)" if c["score"] == summary["best_check"]["score"] else ""
            print(
                f"| {i}{kept} | {c['round']} | {c['score'][0]}; {c['score'][1]:.4f} | "
                f"{s['meet_goal']}/{s['rows']} | {'; '.join(missed) or '-'} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
