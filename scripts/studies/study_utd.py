"""Update-to-data ratio and batch of `fast`, by measurement: the speed of each setting beside
its learning result.

    python scripts/studies/study_utd.py                            # the grid below, 3 RL seeds
    python scripts/studies/study_utd.py --grid 1:256 8:256 --rl-seeds 1 --max-minutes 4

A setting K:B is env_steps_per_update = K (one update per K transitions, UTD 1/K) with
batch_size = B; 1:256 is the `fast` config's, the reference.

Speed: every setting's RL loop step (policy, OU noise, env step, buffer insert, its share of
updates with the BC term) on one trainer each, restored from the same post-pretraining
checkpoint and past the critic warm-up, timed in alternating blocks of the same length in this
process (median of --blocks), so load on a shared machine hits all alike. "x ref" is the ratio
to 1:256 of the same run.

Learning: per seed, pretraining runs once (it does not depend on K or B); a seed whose clone
passes the threshold at the evaluation after pretraining needs no RL, so it says nothing about
K or B: it is listed and skipped, until --rl-seeds seeds with RL to do are found. From that
seed's post-pretraining checkpoint each setting trains to the threshold (or --max-minutes in
all). Reported per setting and seed: env steps and RL seconds to the threshold, the run's own
RL env-steps/s (evaluations included) and the noiseless waypoint errors (mean of the 25
waypoints, mm) per evaluation selector at the evaluation that passed.

A setting is "no worse" when every seed reaches the threshold, the mean error over the seeds of
each selector is within the reference's own spread over those seeds (its sample standard
deviation) of the reference's mean, and its summed time to threshold is no more than the
reference's. It "qualifies" when it is also >= 3x the reference's env-steps/s.

Writes the table to results/utd_study.txt (atomically, after every run).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import time
from pathlib import Path

import torch

from finger_rl.io import atomic_write_text
from finger_rl.learn.config import FAST, config_toml
from finger_rl.learn.rundir import CONFIG
from finger_rl.learn.state import CHECKPOINT, LoopState, finished, load_checkpoint
from finger_rl.learn.trainer import Trainer

ROOT = Path(__file__).resolve().parents[2]
REF = (1, 256)


def setting_config(seed, setting):
    k, b = setting
    return FAST.replace(seed=seed, env_steps_per_update=k, batch_size=b)


def label(setting):
    return f"{setting[0]}:{setting[1]}"


def pretrained(seed, work: Path):
    """The run dir after pretraining and its evaluation (cached in `work`), and whether the clone passed."""
    run = work / f"pre-s{seed}"
    loop = load_checkpoint(run / CHECKPOINT)["loop"] if (run / CHECKPOINT).exists() else None
    if loop is None or not loop["evaluated_at_start"]:
        shutil.rmtree(run, ignore_errors=True)
        Trainer(setting_config(seed, REF), run).run(max_steps=0, progress=False)
        loop = load_checkpoint(run / CHECKPOINT)["loop"]
    return run, loop


def trainer_from(pre: Path, config, out: Path) -> Trainer:
    """A trainer that continues the post-pretraining checkpoint in `pre` with `config`, whose RL
    knobs may differ (nothing before RL reads them), in a copy of the run dir."""
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(pre, out)
    atomic_write_text(out / CONFIG, config_toml(config))
    return Trainer(config, out, _checkpoint=load_checkpoint(out / CHECKPOINT))


def speeds(pre: Path, seed, grid, work: Path, steps: int, blocks: int) -> dict:
    """{setting: median env-steps/s of the loop step}, past the warm-up, in alternating blocks."""
    trainers = {}
    for setting in grid:
        t = trainer_from(pre, setting_config(seed, setting), work / f"speed-{label(setting)}")
        t.state.env_steps = t.config.critic_warmup  # the actor learns too from here on
        while len(t.buffer) < t.config.batch_size + steps:
            t.step()
        trainers[setting] = t
    rates = {s: [] for s in grid}
    for _ in range(blocks):
        for setting, t in trainers.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                t.step()
            rates[setting].append(steps / (time.perf_counter() - t0))
    for t in trainers.values():
        t.rundir.close()
    return {s: statistics.median(r) for s, r in rates.items()}


def cached_speeds(pre, seed, grid, work: Path, args) -> dict:
    """speeds(), or those an earlier invocation measured with the same seed, grid and blocks."""
    path = work / "speeds.json"
    key = f"s{seed} {' '.join(map(label, grid))} {args.steps}x{args.blocks}"
    known = json.loads(path.read_text()) if path.exists() else {}
    if key not in known:
        known[key] = {label(g): v for g, v in speeds(pre, seed, grid, work, args.steps, args.blocks).items()}
        atomic_write_text(path, json.dumps(known, indent=1))
    return {g: known[key][label(g)] for g in grid}


def learn(pre: Path, pre_loop: dict, seed, setting, work: Path, max_minutes) -> dict:
    """One setting from a seed's post-pretraining checkpoint to the threshold or the budget; a
    run in `work` of an earlier invocation that reached the threshold, or used up at least this
    budget, is read back instead."""
    out = work / f"s{seed}-{label(setting)}"
    done = load_checkpoint(out / CHECKPOINT)["loop"] if (out / CHECKPOINT).exists() else None
    if done is not None and finished(done, max_minutes=max_minutes):
        s = LoopState.from_dict(done)
    else:
        s = trainer_from(pre, setting_config(seed, setting), out).run(max_minutes=max_minutes, progress=False)
        if s.stop_reason.startswith("signal"):  # the trainer caught it to checkpoint; the study stops too
            raise SystemExit(f"study_utd: stopped by {s.stop_reason[7:]} in {out}")
    rl_s = s.elapsed_s - pre_loop["elapsed_s"]
    row = {
        "reached": s.threshold_wall_s is not None,
        "env_steps": s.threshold_env_steps if s.threshold_wall_s is not None else s.env_steps,
        "rl_s": (s.threshold_wall_s - pre_loop["elapsed_s"]) if s.threshold_wall_s is not None else rl_s,
        "wall_s": s.threshold_wall_s if s.threshold_wall_s is not None else s.elapsed_s,
        "sps": (s.env_steps - pre_loop["env_steps"]) / rl_s if rl_s > 0 else float("nan"),
        "mm": {sel: r["waypoint_mm"] for sel, r in s.last_eval.items()},
    }
    return row


def generalist_fit_rates(batches, updates: int, blocks: int) -> dict:
    """{batch: (updates/s, samples/s)} of the generalist's fitting step (imitation.fit: Adam on
    the action error of its Actor at GeneralistConfig's widths) on random data of its input
    width, median of alternating blocks. Only its cost: what batch and updates do to the
    generalist's result needs its own training runs."""
    import dataclasses

    import numpy as np

    from finger_rl.agents.generalist import Actor
    from finger_rl.learn import imitation as im

    rng = np.random.default_rng(0)
    n = 50_000
    x = rng.normal(size=(n, 25)).astype(np.float32)
    data = im.Data(x, rng.uniform(-1, 1, (n, 3)).astype(np.float32), np.tile(np.arange(1000), n // 1000))
    cfg = im.GeneralistConfig()
    fits = {}
    for b in batches:
        actor = Actor.fitted(cfg.hidden, x)
        fits[b] = (actor, torch.optim.Adam(actor.parameters(), lr=cfg.lr), dataclasses.replace(cfg, batch=b))
        im.fit(actor, fits[b][1], data, 10, fits[b][2], rng)  # warm-up
    rates = {b: [] for b in batches}
    for _ in range(blocks):
        for b, (actor, opt, c) in fits.items():
            t0 = time.perf_counter()
            im.fit(actor, opt, data, updates, c, rng)
            rates[b].append(updates / (time.perf_counter() - t0))
    return {b: (statistics.median(r), b * statistics.median(r)) for b, r in rates.items()}


def verdict(grid, runs, sps, seeds):
    """{setting: (no worse, qualifies, why)} by the rule of the module doc."""
    ref = [runs[(seed, REF)] for seed in seeds]
    sels = list(ref[0]["mm"])
    out = {}
    for setting in grid:
        rows = [runs.get((seed, setting)) for seed in seeds]
        if any(r is None for r in rows):
            out[setting] = (False, False, "not run at every seed")
            continue
        why = []
        if not all(r["reached"] for r in rows):
            why.append("a seed missed the threshold")
        for sel in sels:
            ref_mm = [r["mm"][sel] for r in ref]
            noise = statistics.stdev(ref_mm) if len(ref_mm) > 1 else 0.0
            mean = statistics.mean(r["mm"][sel] for r in rows)
            if mean > statistics.mean(ref_mm) + noise:
                why.append(f"{sel} {mean:.3f} mm > ref {statistics.mean(ref_mm):.3f} + {noise:.3f}")
        time_s, ref_time = sum(r["wall_s"] for r in rows), sum(r["wall_s"] for r in ref)
        if time_s > ref_time:
            why.append(f"time to threshold {time_s:.0f} s > ref {ref_time:.0f} s")
        no_worse = not why
        fast_enough = sps[setting] >= 3 * sps[REF]
        out[setting] = (
            no_worse,
            no_worse and fast_enough,
            "; ".join(why) or ("" if fast_enough else "under 3x the reference's env-steps/s"),
        )
    return out


def table(grid, sps, runs, seeds, skipped, args) -> str:
    lines = [
        f"# scripts/studies/study_utd.py {' '.join(sys.argv[1:])}".rstrip(),
        f"# speed: loop env-steps/s, median of {args.blocks} alternating blocks "
        f"of {args.steps} steps, seed {seeds[0] if seeds else '-'}'s clone",
        *([f"# note: {args.note}"] if args.note else []),
        "# seeds skipped, their clone passing at the evaluation after pretraining "
        f"(0 RL steps for every setting; --skip: known so): {skipped or 'none'}",
        "# runs: env steps, RL seconds and total seconds (pretraining "
        "included) to the threshold or the budget; RL sps = the run's own "
        "env steps per RL second, its evaluations included",
        "",
        f"{'K:B':>7} {'UTD':>6} {'env-steps/s':>11} {'x ref':>6}",
    ]
    for setting in grid:
        lines.append(
            f"{label(setting):>7} {1 / setting[0]:6.3f} {sps[setting]:11.1f} {sps[setting] / sps[REF]:5.2f}x"
        )
    lines += [
        "",
        f"{'K:B':>7} {'seed':>4} {'reached':>7} {'env steps':>9} {'RL s':>7} {'total s':>7} "
        f"{'RL sps':>7}  waypoint mm per selector (at the passing evaluation, else the last)",
    ]
    for setting in grid:
        for seed in seeds:
            r = runs.get((seed, setting))
            if r is None:
                continue
            mm = "  ".join(f"{sel} {v:.3f}" for sel, v in r["mm"].items())
            lines.append(
                f"{label(setting):>7} {seed:4d} {'yes' if r['reached'] else 'no':>7} "
                f"{r['env_steps']:9d} {r['rl_s']:7.1f} "
                f"{r['wall_s']:7.1f} {r['sps']:7.1f}  {mm}"
            )
    complete = [seed for seed in seeds if all((seed, g) in runs for g in grid)]
    if complete:
        lines += [
            "",
            f"verdict over seeds {complete} (no worse: every seed reaches the "
            "threshold, each selector's mean error within the reference's "
            "sample std over the seeds, summed time to threshold <= "
            "the reference's; qualifies: also >= 3x its env-steps/s):",
        ]
        for setting, (ok, q, why) in verdict(grid, runs, sps, complete).items():
            if setting == REF:
                continue
            lines.append(
                f"{label(setting):>7} no worse: {'yes' if ok else 'no'}  "
                f"qualifies: {'yes' if q else 'no'}  {why}"
            )
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--grid", nargs="+", default=["1:256", "4:256", "8:256", "8:512"], help="K:B settings; 1:256 is added"
    )
    p.add_argument(
        "--rl-seeds", type=int, default=3, help="seeds with RL to do (a clone that fails at the start)"
    )
    p.add_argument("--first-seed", type=int, default=0, help="try seeds from here up")
    p.add_argument(
        "--skip",
        type=int,
        nargs="*",
        default=[],
        help="seeds not to try (known to pass with the clone alone)",
    )
    p.add_argument("--max-minutes", type=float, default=6.0, help="budget of each run, pretraining included")
    p.add_argument("--steps", type=int, default=400, help="env steps per timed block")
    p.add_argument("--blocks", type=int, default=5)
    p.add_argument("--work", default="/tmp/study_utd", help="run directories (pretraining is cached here)")
    p.add_argument("--out", default=str(ROOT / "results" / "utd_study.txt"))
    p.add_argument(
        "--note", default="", help="a line for the table's header (e.g. runs read back from another budget)"
    )
    p.add_argument(
        "--generalist",
        action="store_true",
        help="only the generalist's fitting cost per batch (imitation.fit)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.generalist:
        rates = generalist_fit_rates((256, 512, 1024, 2048), updates=args.steps, blocks=args.blocks)
        for b, (ups, sps) in rates.items():
            print(
                f"generalist fit, batch {b:5d}: {ups:7.1f} updates/s, {sps:9.0f} samples/s, "
                f"{ups / rates[512][0]:.2f}x the updates/s of batch 512 (GeneralistConfig's)"
            )
        return 0
    grid = [REF] + [s for s in (tuple(int(x) for x in g.split(":")) for g in args.grid) if s != REF]
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    seeds, skipped, runs, sps = [], [], {}, {}
    seed = args.first_seed
    while len(seeds) < args.rl_seeds:
        if seed in args.skip:
            skipped.append(seed)
            seed += 1
            continue
        pre, pre_loop = pretrained(seed, work)
        if pre_loop["done"]:
            skipped.append(seed)
            print(f"seed {seed}: the clone passed at the start; skipped", flush=True)
        else:
            if not seeds:
                sps = cached_speeds(pre, seed, grid, work, args)
                for setting in grid:
                    print(
                        f"{label(setting)}: {sps[setting]:.1f} "
                        f"env-steps/s, {sps[setting] / sps[REF]:.2f}x ref",
                        flush=True,
                    )
            seeds.append(seed)
            for setting in grid:
                runs[(seed, setting)] = r = learn(pre, pre_loop, seed, setting, work, args.max_minutes)
                print(f"seed {seed} {label(setting)}: {r}", flush=True)
                atomic_write_text(args.out, table(grid, sps, runs, seeds, skipped, args))
        seed += 1
    text = table(grid, sps, runs, seeds, skipped, args)
    atomic_write_text(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
