"""Each of the `fast` config's deviations from `paper`, reverted one at a time.

    python scripts/studies/ablate_fast.py --seeds 0 1 2 --minutes 0   # pretraining only (about 1 min a trial)
    python scripts/studies/ablate_fast.py --seeds 0 1 2 --minutes 10  # plus 10 minutes of RL per trial

A trial trains `fast` with one field set back to the paper's value (bc_episodes, bc_noise and
bc_updates go back together, as "no demonstrations", since each needs the others) and reports
whether both noiseless episodes completed above -650, their returns and waypoint errors, and the
wall time. --minutes 0 stops after the evaluation that follows pretraining, which is what
the demonstration, cloning, normalisation and action-scale deviations act on; the RL-stage
deviations (mask, failure penalty, tau, noise, learning rate, batch, warm-up, Q weight) need
minutes > 0. Writes OUT/ablation.csv and OUT/ablation.md.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

from finger_rl.io import atomic_write_text
from finger_rl.learn.config import FAST, FAST_DEVIATIONS, PAPER, get
from finger_rl.learn.trainer import Trainer

GROUPS = {"demonstrations": ("bc.episodes", "bc.noise", "bc.updates", "bc.weight", "bc.margin")}


def variants():
    yield "fast (all deviations)", {}
    grouped = {k for keys in GROUPS.values() for k in keys}
    for name, keys in GROUPS.items():
        yield f"without {name}", {k: get(PAPER, k) for k in keys}
    for key in FAST_DEVIATIONS:
        if key not in grouped:
            yield f"without {key}", {key: get(PAPER, key)}


def trial(overrides, seed, minutes):
    config = FAST.replace(seed=seed, stop_at_threshold=False, **overrides)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(config, tmp)
        t0 = time.perf_counter()
        if minutes > 0:
            trainer.run(max_minutes=minutes, progress=False)
        else:
            trainer.run(max_steps=0, progress=False)  # pretraining and the evaluation after it
        if not trainer.state.last_eval:
            trainer.evaluate()
        ev_ = trainer.state.last_eval
        return {
            "seed": seed,
            "passed": trainer.state.threshold_wall_s is not None,
            "wall_s": round(time.perf_counter() - t0, 1),
            **{f"{sel}_{k}": ev_[sel][k] for sel in ev_ for k in ("return", "steps", "waypoint_mm")},
        }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--minutes", type=float, default=0.0)
    p.add_argument("--only", nargs="*", default=None, help="variant names to run (substring match)")
    p.add_argument("--out", type=Path, default=Path("runs/ablation"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, overrides in variants():
        if args.only and not any(o in name for o in args.only):
            continue
        for seed in args.seeds:
            row = {"variant": name, **trial(overrides, seed, args.minutes)}
            rows.append(row)
            print(row, flush=True)
    with open(args.out / "ablation.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [
        f"RL budget per trial: {args.minutes:g} min; seeds {args.seeds}",
        "",
        "| variant | passed | sinusoidal steps | linear steps | "
        "sinusoidal return | linear return | sinusoidal mm | linear mm |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in dict.fromkeys(r["variant"] for r in rows):
        rs = [r for r in rows if r["variant"] == name]

        def col(k, f, rs=rs):
            return " / ".join(f.format(r[k]) for r in rs)

        lines.append(
            f"| {name} | {sum(r['passed'] for r in rs)}/{len(rs)} | "
            f"{col('sinusoidal_steps', '{}')} | {col('linear_steps', '{}')} | "
            f"{col('sinusoidal_return', '{:.0f}')} | {col('linear_return', '{:.0f}')} "
            f"| {col('sinusoidal_waypoint_mm', '{:.2f}')} | "
            f"{col('linear_waypoint_mm', '{:.2f}')} |"
        )
    atomic_write_text(args.out / "ablation.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
