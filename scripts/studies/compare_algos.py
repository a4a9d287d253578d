"""DDPG, TD3 and SAC (ours) and Stable-Baselines3's TD3 at equal wall-clock budgets.

    python scripts/studies/compare_algos.py --minutes 10 60 --seeds 0 1 2 --jobs 2 --out runs/compare

Each (algorithm, seed) is one trial, trained once up to the largest budget and measured at each
budget on the way ("marks"), so the 10-minute figures are those of the 60-minute run at its 10th
minute. A trial writes OUT/<algo>-s<seed>/mark-<M>min.json at each mark; a re-run skips the marks
it has and continues a trial from its checkpoint to the next one (budgets are totals, as in
`finger-rl train`). So `--minutes 10` first and `--minutes 10 60` later costs no more than one
run. OUT/compare.csv and OUT/compare.md are rebuilt from every mark file in OUT.

Ours run the `fast` config (or --config) with the threshold stop off, so training goes on for
the whole budget. At each mark a trial records:
- the wall time to the paper's threshold (both noiseless episodes complete with return > -650),
  when it happened;
- the noiseless waypoint error of its best policy so far (best.pt: most episodes completed,
  then most steps, then the lowest worst-case error; the policy one would deploy);
- the same for the policy at the end of the budget (the last one), which shows drift.

SB3's TD3 runs with its defaults on `finger_rl/FingerTrajectory-v0`, unchanged (two envs, one per
trajectory), checked the same way every 2000 steps; it keeps its best model the same way, and
continues from its saved model and replay buffer (not bit-identically: SB3 does not save its RNG).

--jobs N runs N trials at once, each a process with one torch thread; on this 2-core machine
2 jobs give each trial a core of its own. Anything else on the machine shares those cores, so the
command is best run alone.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

from finger_rl.eval import evaluate as ev
from finger_rl.io import atomic_write_text, load_safe
from finger_rl.learn.config import load_config
from finger_rl.tasks import trajectory as tr

SELECTORS = ev.PAPER_SELECTORS
FIELDS = [
    "algo",
    "seed",
    "minutes",
    "threshold_s",
    "env_steps",
    "best_sinusoidal_mm",
    "best_linear_mm",
    "best_sinusoidal_steps",
    "best_linear_steps",
    "last_sinusoidal_mm",
    "last_linear_mm",
    "last_sinusoidal_steps",
    "last_linear_steps",
]
PAPER_THRESHOLD = load_config("paper").reward_threshold  # -650, the one our trainers use


def mark_path(trial_dir: Path, minutes: float) -> Path:
    return trial_dir / f"mark-{minutes:g}min.json"


def _row(algo, seed, minutes, threshold_s, env_steps, best: dict, last: dict) -> dict:
    row = {"algo": algo, "seed": seed, "minutes": minutes, "threshold_s": threshold_s, "env_steps": env_steps}
    for tag, res in (("best", best), ("last", last)):
        for sel in SELECTORS:
            row[f"{tag}_{sel}_mm"] = res[sel]["waypoint_mm"]
            row[f"{tag}_{sel}_steps"] = res[sel]["steps"]
    return row


# -- our algorithms: a train run directory per trial ---------------------------------------------
def run_ours(algo, seed, marks, config, trial_dir: Path):
    from finger_rl.learn.state import BEST
    from finger_rl.learn.trainer import Trainer

    c = load_config(config).replace(algo=algo, seed=seed, stop_at_threshold=False)
    trainer = Trainer.resume(trial_dir) if (trial_dir / "checkpoint.pt").exists() else Trainer(c, trial_dir)
    for minutes in marks:
        s = trainer.run(max_minutes=minutes, progress=False)
        if s.stop_reason != "max_minutes":  # interrupted: the next run continues from the checkpoint
            raise SystemExit(f"{algo} seed {seed}: stopped before {minutes:g} min ({s.stop_reason})")
        last, _ = trainer.evaluate()  # the policy at the end of the budget
        best = load_safe(trial_dir / BEST)["evaluation"]
        row = _row(algo, seed, minutes, s.threshold_wall_s, s.env_steps, best, last)
        atomic_write_text(mark_path(trial_dir, minutes), json.dumps(row, indent=1))


# -- SB3's TD3 with its defaults -----------------------------------------------------------------
def run_sb3_td3(seed, marks, trial_dir: Path, check_every=2000):
    import gymnasium as gym
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    import finger_rl  # noqa: F401  (registers the env)

    torch.set_num_threads(1)
    env = DummyVecEnv([lambda sel=sel: gym.make(finger_rl.ENV_ID, selector=sel) for sel in SELECTORS])
    state_file, model_file, buffer_file = (
        trial_dir / "state.json",
        trial_dir / "model.zip",
        trial_dir / "replay.pkl",
    )
    if state_file.exists():
        state = json.loads(state_file.read_text())
        model = TD3.load(str(model_file), env=env, device="cpu")
        model.load_replay_buffer(str(buffer_file))
    else:
        state = {"elapsed_s": 0.0, "threshold_s": None, "best_key": None, "best": None}
        model = TD3("MlpPolicy", env, seed=seed, verbose=0, device="cpu")

    def predict(obs):
        return model.predict(obs, deterministic=True)[0]

    def check():  # what Trainer.evaluate does for ours
        res = ev.noiseless_check(predict)
        if ev.passes(res, PAPER_THRESHOLD) and state["threshold_s"] is None:
            state["threshold_s"] = state["elapsed_s"]
        if state["best_key"] is None or ev.rank_key(res) > state["best_key"]:
            state["best_key"], state["best"] = ev.rank_key(res), res
            model.save(str(trial_dir / "best"))
        return res

    def save():
        model.save(str(model_file))
        model.save_replay_buffer(str(buffer_file))
        atomic_write_text(state_file, json.dumps(state))

    for minutes in marks:
        t0 = time.perf_counter() - state["elapsed_s"]

        class Budget(BaseCallback):
            start, limit_s = t0, 60 * minutes  # this mark's, bound as the class is made

            def _on_step(self):
                state["elapsed_s"] = time.perf_counter() - self.start
                if self.num_timesteps % check_every < env.num_envs:
                    check()
                return state["elapsed_s"] < self.limit_s

        if state["elapsed_s"] < 60 * minutes:
            model.learn(total_timesteps=10**9, callback=Budget(), reset_num_timesteps=False)
        last = check()
        save()
        row = _row(
            "sb3-td3", seed, minutes, state["threshold_s"], int(model.num_timesteps), state["best"], last
        )
        atomic_write_text(mark_path(trial_dir, minutes), json.dumps(row, indent=1))


# -- the table -----------------------------------------------------------------------------------
def _pm(values) -> str:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "n/a"
    return f"{statistics.mean(v):.3f} ± {statistics.stdev(v):.3f}" if len(v) > 1 else f"{v[0]:.3f}"


def table(rows) -> str:
    """One line per budget and algorithm. Errors are averaged over the seeds whose episode
    completed; the `completed` columns count them (so "n/a, 0/3" means none completed). The env
    steps a trial reached within its budget show the compute it got: fewer than the same
    algorithm's other seeds at the same budget may mean it shared its core."""
    lines = [
        "| algo | budget (min) | seeds | reached the threshold | time to it (s) "
        "| env steps (thousands) | best: sinusoidal (mm) | best: linear (mm) "
        "| best completed (sin / lin) | last: sinusoidal (mm) "
        "| last: linear (mm) | last completed (sin / lin) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted(
        {(float(r["minutes"]), r["algo"]) for r in rows},
        key=lambda k: (k[0], ALGOS.index(k[1]) if k[1] in ALGOS else 99),
    )
    for minutes, algo in keys:
        rs = sorted(
            (r for r in rows if r["algo"] == algo and float(r["minutes"]) == minutes),
            key=lambda r: int(r["seed"]),
        )
        reached = [float(r["threshold_s"]) for r in rs if r["threshold_s"] not in (None, "")]
        steps = " / ".join(f"{int(r['env_steps']) / 1e3:.1f}" for r in rs)  # per seed, in the seeds' order
        cells = [
            algo,
            f"{minutes:g}",
            ",".join(str(r["seed"]) for r in rs),
            f"{len(reached)}/{len(rs)}",
            _pm(reached),
            steps,
        ]
        for tag in ("best", "last"):
            done = {
                sel: [r for r in rs if int(r[f"{tag}_{sel}_steps"]) == tr.EPISODE_STEPS] for sel in SELECTORS
            }
            cells += [_pm([float(r[f"{tag}_{sel}_mm"]) for r in done[sel]]) for sel in SELECTORS]
            cells.append(f"{len(done['sinusoidal'])}/{len(rs)} / {len(done['linear'])}/{len(rs)}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def collect(out: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(out.glob("*-s*/mark-*min.json"))]


def write_outputs(out: Path) -> str:
    rows = collect(out)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(sorted(rows, key=lambda r: (float(r["minutes"]), r["algo"], int(r["seed"]))))
    atomic_write_text(out / "compare.csv", buf.getvalue())
    text = table(rows)
    atomic_write_text(out / "compare.md", text)
    return text


# -- running -------------------------------------------------------------------------------------
ALGOS = ["ddpg", "td3", "sac", "sb3-td3"]


def run_trial(job) -> str:
    algo, seed, marks, config, out = job
    trial_dir = Path(out) / f"{algo}-s{seed}"
    trial_dir.mkdir(parents=True, exist_ok=True)
    todo = [m for m in marks if not mark_path(trial_dir, m).exists()]
    t0 = time.perf_counter()
    if todo:
        if algo == "sb3-td3":
            run_sb3_td3(seed, todo, trial_dir)
        else:
            run_ours(algo, seed, todo, config, trial_dir)
    return (
        f"{algo} seed {seed}: marks {', '.join(f'{m:g}' for m in todo) or 'all done before'} "
        f"({time.perf_counter() - t0:.0f} s)"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--minutes", type=float, nargs="+", default=[10.0, 60.0], help="budgets (marks) in minutes"
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--algos", nargs="+", default=ALGOS, choices=ALGOS)
    p.add_argument("--config", default="fast")
    p.add_argument("--jobs", type=int, default=1, help="trials at once (one core each)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument(
        "--table-only", action="store_true", help="rebuild compare.csv/md from the mark files and stop"
    )
    args = p.parse_args(argv)
    if any(not (m > 0 and math.isfinite(m)) for m in args.minutes) or args.jobs < 1:
        p.error("--minutes must be positive and --jobs at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.table_only:
        marks = sorted(set(args.minutes))
        jobs = [(a, s, marks, args.config, str(args.out)) for a in args.algos for s in args.seeds]
        if args.jobs == 1:
            for j in jobs:
                print(run_trial(j), flush=True)
                write_outputs(args.out)
        else:
            with mp.get_context("spawn").Pool(args.jobs, maxtasksperchild=1) as pool:
                for line in pool.imap_unordered(run_trial, jobs):
                    print(line, flush=True)
                    write_outputs(args.out)
    print(write_outputs(args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
