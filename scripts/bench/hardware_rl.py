"""The hardware policy on the hardware reference's conditions: base alone, imitation only,
imitation then RL, and computed-torque-hw (from results/bench/hardware_reference.txt).

Usage: python scripts/bench/hardware_rl.py [--seed 0] [--policies DIR]
       [--base computed-torque|computed-torque-predicted [--out DIR]]

Trains the hardware policy (finger_rl.learn.hardware, the default HardwareTrainConfig at --seed;
or reads DIR/imitation.pt and DIR/hardware.pt, written by `python -m finger_rl.learn.hardware`),
then runs every condition of scripts/bench/hardware_reference.py at scale 1 on the sinusoidal,
linear and 50/50 paths, one deterministic episode each, all 48 fingers side by side in the
vector env (finger_rl.tasks.fleet), for the base alone (the policy with no residual), the
policy after imitation, and after imitation then TD3. Each is told the condition's delay and
lag and the scale, nothing else. A cell: completed (or the failing step), the mean error at the
40 ms waypoints reached and the final-point error (mm). The computed-torque-hw cells are the
reference's own file, not re-run (its edge guard takes seconds per episode). Then a summary:
episodes completed, completed with mean and final error <= 1 mm, the mean of the mean errors
(failures counted as 10 mm), the mean error after imitation and after RL on the episodes both
complete, and each training stage's wall time.

--base computed-torque-predicted trains the predictor policy (finger_rl.learn.predictor, the default
PredictorTrainConfig: the state predictor, then TD3 and DDPG on its residual) and writes
results/bench/hardware_rl_predicted.txt: a column for the plain base alone, the policy with its
learned parts off (the lag's inversion, the estimate and bookkeeping alone), the Smith prior alone
(the base on the nominal model's prediction: engineered), the state predictor (the prior plus its
learned correction), then TD3, then DDPG, and computed-torque-hw, with their ratios to the plain
base, to the learned parts off and (the learned columns) to the Smith prior alone, each summary with
its command change per step, and the learners' validation checks per round, then the robustness
table (all its rows) of the prior alone and of each learned policy against the learned parts off;
--out DIR saves DIR/predictor.pt, td3.pt and ddpg.pt, and --policies DIR reads them instead of
training. With --inertias its training draws' phalanx inertias are scaled with their masses
(learn.predictor.rl_config); its file is hardware_rl_predicted_inertias.txt.

--base computed-torque trains the policy on the plain computed-torque base (CT_CONFIG: the shipped
generalist's base, which knows nothing of the delay or the lag; its residual acts all episode),
imitation with DAgger rounds, and writes results/bench/hardware_rl_ctbase.txt: a column for the
base alone, imitation (after its DAgger rounds), imitation then TD3, then DDPG, more imitation
rounds and computed-torque-hw, each learned column's mean error as a ratio to the base's and its
rows worse than the base by more than 10 % and 0.05 mm at once (failures counted 10 mm).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from finger_rl.agents import hardware_policy as hp
from finger_rl.errors import FingerRLError
from finger_rl.eval import robustness as rb
from finger_rl.learn import hardware as hw
from finger_rl.learn import predictor as pr
from finger_rl.tasks import fleet

BENCH = Path(__file__).resolve().parent
REFERENCE = BENCH.parents[1] / "results" / "bench" / "hardware_reference.txt"
FAILURE_MM = 10.0
LABELS = ("base alone", "imitation", "imitation + RL", "computed-torque-hw")
CT_LABELS = (
    "base alone",
    "imitation",
    "imitation + TD3",
    "imitation + DDPG",
    "imitation, more rounds",
    "computed-torque-hw",
)
# the plain base's training: episodes of 200 steps (the base leaves the range with a lag at steps
# 14-60 and with a delay from step 15 on: the residual acts all episode and must hold it past them;
# validation's horizon), the teacher's 4 batches then 3 DAgger rounds, 8 rounds per learner of two
# updates per vector-env step
CT_CONFIG = {
    "base": "computed-torque",
    "horizon": 200,
    "teacher_batches": 4,
    "dagger_batches": 3,
    "bc_updates": 3000,
    "rl_batches": 8,
    "updates_per_step": 2,
}
PREDICTED_LABELS = (
    "the plain base alone",
    "learned parts off",
    "Smith prior alone",
    "state predictor",
    "predictor + TD3",
    "predictor + DDPG",
    "computed-torque-hw",
)


def reference_cells(conditions, paths) -> dict:
    """(condition, path) -> (completed, mean, final) of computed-torque-hw at scale 1, from its file."""
    out = {}
    for line in REFERENCE.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 6 and cells[0] in conditions and cells[1] in paths and cells[2] == "1":
            mean = float("nan") if cells[4] == "-" else float(cells[4])
            final = float("nan") if cells[5] == "-" else float(cells[5])
            out[(cells[0], cells[1])] = (cells[3], mean, final)
    return out


def run(policy, fingers) -> list:
    """The cells of a hardware policy, told each finger's scale, delay and lag, on `fingers`."""
    return cells_of(fleet.run(fingers, rb.Told(policy), seed=0))


def cells_of(rows) -> list:
    """fleet's metrics rows as cells: (completed or fail@step, mean mm, final mm, command change)."""
    return [
        (
            "yes" if m["completed"] else f"fail@{m['failure_step']}",
            m["mean_mm"],
            m["final_mm"],
            m["command_change"],
        )
        for m in rows
    ]


def cell(c) -> str:
    done, mean, final = c[:3]
    mean = "-" if math.isnan(mean) else f"{mean:.4f}"
    return f"{done} | {mean} | {'-' if math.isnan(final) else f'{final:.3f}'}"


def error_of(c) -> float:
    return c[1] if c[0] == "yes" else FAILURE_MM


def against_base(cells, base, name="the base") -> str:
    """The mean error (failures 10 mm) as a ratio to the base's, and the rows worse than the base by
    more than 10 % and 0.05 mm at once."""
    mine, theirs = [error_of(c) for c in cells], [error_of(c) for c in base]
    worse = sum(m > 1.1 * b and m > b + 0.05 for m, b in zip(mine, theirs, strict=True))
    return f"ratio to {name} {np.mean(mine) / np.mean(theirs):.3f}, {worse} rows worse than {name}"


def bench_fingers(ref) -> tuple[list, list]:
    """The bench's episodes: (the vector env's finger options, (condition, path) keys), one per
    hardware_reference condition and path."""
    fingers, keys = [], []
    for name, options in ref.CONDITIONS.items():
        for path in ref.PATHS:
            fingers.append({"selector": path, **options})
            keys.append((name, path))
    return fingers, keys


def print_table(keys, results, labels):
    """The side-by-side table: a row per (condition, path), three cells per label."""
    head = " | ".join(f"{label}: completed | mean mm | final mm" for label in labels)
    print(f"| condition | path | {head} |")
    print("|---|---|" + "---|---|---|" * len(labels))
    for i, (name, path) in enumerate(keys):
        print(f"| {name} | {path} | " + " | ".join(cell(results[label][i]) for label in labels) + " |")


def summary(cells) -> str:
    """Completed, within 1 mm, the mean error (failures 10 mm) and, for cells run here, the command's
    mean |change| per step (fleet's command_change) over the completed episodes: a smooth command's
    is near 0.001 of the full range, a chattering one's 0.1 and more."""
    done = sum(c[0] == "yes" for c in cells)
    good = sum(c[0] == "yes" and c[1] <= 1.0 and c[2] <= 1.0 for c in cells)
    mean = np.mean([c[1] if c[0] == "yes" else FAILURE_MM for c in cells])
    out = f"{done}/{len(cells)} completed, {good} with mean and final <= 1 mm, mean error {mean:.3f} mm"
    changes = [c[3] for c in cells if len(c) > 3 and c[0] == "yes"]
    if changes:
        out += f", command change per step {np.mean(changes):.4f} (largest {np.max(changes):.4f})"
    return out


def print_rounds(names, runs, before_s):
    """The learners' validation checks side by side, a row per round: kept, score, wall seconds
    (from the training's start: `before_s` before the first check) and updates, per learner."""
    print("| round | " + " | ".join(f"{names[n]}: kept | score mm | wall s | updates" for n in names) + " |")
    print("|---|" + "---|---|---|---|" * len(names))
    for k in range(max(len(r["checks"]) for r in runs.values())):
        cells = []
        for n in names:
            c = runs[n]["checks"][k]
            wall = before_s + c["wall_s"]
            cells.append(f"{c['survived']} | {c['score']:.3f} | {wall:.0f} | {c['updates']}")
        print(f"| {k} | " + " | ".join(cells) + " |")


def time_to_goal(stages, runs):
    """The validation checks of the three learners side by side, and each one's time to the goal
    (finger_rl.learn.hardware.goal_met: as many held-out episodes kept in range as computed-torque-hw
    and a score within 10 % or 0.05 mm of its)."""
    v = stages["validation"]
    t, b = v["teacher"], v["base"]
    print()
    print(
        f"validation: {v['fingers']} held-out hardware draws, {v['horizon']} steps each; "
        f"computed-torque-hw keeps {t['survived']} in range, score {t['score']:.3f} mm "
        f"(failures 10 mm); the base alone {b['survived']}, {b['score']:.3f} mm"
    )
    names = {"td3": "TD3 residual", "ddpg": "DDPG residual", "imitation": "imitation only"}
    imitation_s = stages["imitation"]["wall_s"]
    print_rounds(names, runs, imitation_s)
    for n in names:
        goal = runs[n]["goal"]
        print(
            f"{names[n]}: time to goal "
            + (
                "not reached in budget"
                if goal is None
                else f"{goal['wall_s']:.0f} s (round {goal['round']}, {goal['updates']} updates)"
            )
            + f", total {imitation_s + runs[n]['wall_s']:.0f} s"
        )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policies", default=None)
    parser.add_argument("--base", choices=hp.BASES, default=hp.DEFAULT_BASE)
    parser.add_argument("--out", default=None, help="with the predicted base: save its policies here")
    parser.add_argument(
        "--inertias",
        action="store_true",
        help="with the predicted base: its training draws' inertias scaled with their masses",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(BENCH))
    import hardware_reference as ref  # the reference's conditions and paths

    if args.base == hp.PREDICTED_BASE:
        return main_predicted(args, ref)
    if args.base != hp.DEFAULT_BASE:
        return main_ct(args, ref)
    runs = None
    if args.policies is None:
        result = hw.train(
            hw.HardwareTrainConfig(seed=args.seed),
            log=lambda s: print(s, file=sys.stderr),
            learners=hw.LEARNERS,
        )
        imitation, full, stages, runs = (
            result["imitation"],
            result["policy"],
            result["stages"],
            result["runs"],
        )
    else:
        imitation = hp.load(Path(args.policies) / "imitation.pt")
        full = hp.load(Path(args.policies) / "hardware.pt")
        stages = full.info["stages"]
    fingers, keys = bench_fingers(ref)
    start = time.perf_counter()
    results = side_by_side(ref, LABELS, (hp.HardwarePolicy.base_only(), imitation, full))
    for label in LABELS:
        print(f"{label}: {summary(results[label])}")
    both = [
        i for i in range(len(keys)) if results[LABELS[1]][i][0] == "yes" and results[LABELS[2]][i][0] == "yes"
    ]
    if both:
        pair = [np.mean([results[label][i][1] for i in both]) for label in LABELS[1:3]]
        print(
            f"on the {len(both)} episodes both complete: mean error {pair[0]:.4f} mm after imitation, "
            f"{pair[1]:.4f} mm after imitation + RL"
        )
    if runs is not None:
        for name, label in (("ddpg", "imitation + DDPG"), ("imitation", "imitation, more rounds")):
            print(f"{label}: {summary(run(runs[name]['policy'], fingers))}")
    a, r = stages["imitation"], stages["rl"]
    print(
        f"training (seed {args.seed}): imitation {a['wall_s']:.0f} s "
        f"({a['teacher_s']:.0f} s of teacher episodes, {a['samples']} samples), "
        f"RL {r['wall_s']:.0f} s ({r['updates']} TD3 updates, kept: round {r['kept_round']})"
    )
    if runs is not None:
        time_to_goal(stages, runs)
    print(f"(evaluation {time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return 0


def side_by_side(ref, labels, policies, header=None) -> dict:
    """label -> cells of the bench's episodes: each of `policies` under its label, and the last
    label computed-torque-hw's cells from its results file; printed as the table (after `header`
    and a blank line, when given)."""
    fingers, keys = bench_fingers(ref)
    results = {label: run(p, fingers) for label, p in zip(labels[:-1], policies, strict=True)}
    reference = reference_cells(set(ref.CONDITIONS), set(ref.PATHS))
    results[labels[-1]] = [reference[k] for k in keys]
    if header is not None:
        print(header)
        print()
    print_table(keys, results, labels)
    print()
    return results


def main_ct(args, ref) -> int:
    """--base computed-torque (module docstring)."""
    if args.policies is not None:
        print("error: --policies is not read with --base computed-torque (it trains)", file=sys.stderr)
        return 2
    cfg = hw.HardwareTrainConfig(seed=args.seed, **CT_CONFIG)
    result = hw.train(cfg, log=lambda s: print(s, file=sys.stderr), learners=hw.LEARNERS)
    stages, runs = result["stages"], result["runs"]
    start = time.perf_counter()
    policies = (
        hp.HardwarePolicy.base_only(cfg.base),
        result["imitation"],
        runs["td3"]["policy"],
        runs["ddpg"]["policy"],
        runs["imitation"]["policy"],
    )
    results = side_by_side(ref, CT_LABELS, policies, f"base: {cfg.base}; training: {dataclasses.asdict(cfg)}")
    base = results[CT_LABELS[0]]
    for label in CT_LABELS:
        extra = "" if label == CT_LABELS[0] else f"; {against_base(results[label], base)}"
        print(f"{label}: {summary(results[label])}{extra}")
    a = stages["imitation"]
    rounds = ", ".join(f"{d['student_kept']}/{cfg.fingers}" for d in a["dagger"])
    print(
        f"training (seed {args.seed}): imitation {a['wall_s']:.0f} s ({a['teacher_s']:.0f} s of teacher "
        f"episodes, {a['teacher_samples']} teacher samples, then {len(a['dagger'])} DAgger rounds, the "
        f"student keeping {rounds} of its episodes in range; {a['samples']} samples in all)"
    )
    time_to_goal(stages, runs)
    print(f"(evaluation {time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return 0


def main_predicted(args, ref) -> int:
    """--base computed-torque-predicted (module docstring)."""
    cfg = pr.PredictorTrainConfig(seed=args.seed, rl=pr.rl_config(args.seed, args.inertias))
    if args.policies is None:
        result = pr.train(cfg, log=lambda s: print(s, file=sys.stderr), learners=pr.LEARNERS)
    else:  # the files of an earlier run's --out
        folder = Path(args.policies)
        try:
            warm = hp.load(folder / "predictor.pt")
            loaded = {n: hp.load(folder / f"{n}.pt") for n in pr.LEARNERS}
        except FingerRLError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        stages = warm.info["stages"]
        runs = {n: {"policy": loaded[n], "checks": stages[n]["checks"]} for n in pr.LEARNERS}
        result = {"predictor": warm, "stages": stages, "runs": runs}
    stages, runs = result["stages"], result["runs"]
    config = result["predictor"].info["config"]
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        result["predictor"].save(out / "predictor.pt", stages=stages)
        for name in pr.LEARNERS:
            runs[name]["policy"].save(out / f"{name}.pt", stages=stages)
    start = time.perf_counter()
    warm = result["predictor"]
    policies = (
        hp.HardwarePolicy.base_only(hp.CT_BASE),
        hp.HardwarePolicy(warm.net, residual=False),
        hp.HardwarePolicy(warm.net, residual=False, prior=True),
        warm,
        runs["td3"]["policy"],
        runs["ddpg"]["policy"],
    )
    results = side_by_side(ref, PREDICTED_LABELS, policies, f"base: {hp.PREDICTED_BASE}; training: {config}")
    plain, off = results[PREDICTED_LABELS[0]], results[PREDICTED_LABELS[1]]
    for label in PREDICTED_LABELS:
        extra = "" if label == PREDICTED_LABELS[0] else f"; {against_base(results[label], plain)}"
        if label not in PREDICTED_LABELS[:2]:
            extra += f"; {against_base(results[label], off, 'the learned parts off')}"
        if label in PREDICTED_LABELS[3:6]:
            prior = results[PREDICTED_LABELS[2]]
            extra += f"; {against_base(results[label], prior, 'the Smith prior alone')}"
        print(f"{label}: {summary(results[label])}{extra}")
    a, v = stages["predictor"], stages["validation"]
    kept = ", ".join(f"{r['kept']}/{config['fingers']}" for r in a["rounds"])
    print(
        f"training (seed {config['seed']}): the state predictor {a['wall_s']:.0f} s ({a['samples']} samples; "
        f"its policy kept {kept} of its rounds' episodes in range)"
    )
    print(
        f"validation ({v['fingers']} held-out draws, {v['horizon']} steps, failures 10 mm): the plain base "
        f"alone keeps {v['base']['survived']}, {v['base']['score']:.3f} mm"
    )
    names = {"td3": "TD3 residual", "ddpg": "DDPG residual"}
    print_rounds(names, runs, a["wall_s"] + stages["warm_s"])
    for n in names:
        print(f"{names[n]}: kept round {stages[n]['kept_round']}, {stages[n]['wall_s']:.0f} s of RL")
    print()
    print(
        "the robustness table (finger_rl.eval.robustness, all its rows; a failure counts 10 mm), each "
        "policy against its learned parts off:"
    )
    off_policy = hp.HardwarePolicy(warm.net, residual=False)
    base_table = rb.robustness_table(off_policy, reference=False)
    for label, policy in zip(PREDICTED_LABELS[2:6], policies[2:], strict=True):
        table = rb.robustness_table(policy, reference=False)
        for row, b in zip(table, base_table, strict=True):
            row["base"], row["base_meets_goal"] = b["policy"], b["meets_goal"]
        sm = rb.summary(table)
        h = sm["hardware_set"]
        missed = [r["case"] for r in table if not r["meets_goal"]]
        print(
            f"{label}: original rows {sm['original']['met']}/{sm['original']['rows']}, hardware rows "
            f"{sm['hardware']['met']}/{sm['hardware']['rows']}; hardware set {h['policy_mean_mm']:.3f} mm "
            f"against {h['base_mean_mm']:.3f} mm (ratio {h['ratio']:.3f}); "
            f"{sm['worse_than_base']['rows']} rows worse than the learned parts off; command change per step "
            f"on the hardware rows it completes {sm['command_change']['mean']:.4f} "
            f"(largest {sm['command_change']['largest']:.4f})"
        )
        print("  not met: " + "; ".join(missed))
    sm = rb.summary(base_table)
    print(
        f"learned parts off: original rows {sm['original']['met']}/{sm['original']['rows']}, "
        f"hardware rows {sm['hardware']['met']}/{sm['hardware']['rows']}"
    )
    print(f"(evaluation {time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(BENCH))
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    names = {"computed-torque": "hardware_rl_ctbase", hp.PREDICTED_BASE: "hardware_rl_predicted"}
    name = next((names[a.split("=")[-1]] for a in sys.argv[1:] if a.split("=")[-1] in names), None)
    if name is not None and "--inertias" in sys.argv[1:]:
        name += "_inertias"
    with record.recorded(__file__, name):
        sys.exit(main())
