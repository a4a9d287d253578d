"""The main job of `make run`, and the one place that trains the generalist from the CLI.

    finger-rl main --out out                                      # what `make run` runs
    finger-rl train --config generalist --seed 0 --out runs/gen   # the generalist's training alone

The main job writes the paper preset's URDFs at the four paper scales, rolls out the
computed-torque reference, then (unless --minutes 0) trains the generalist
(finger_rl.learn.imitation: behaviour cloning of the robust demonstrator, DART, DAgger) into
OUT/generalist/best.pt, evaluates it and writes OUT/generalist/report.md and results.json:
the paper's metrics (finger_rl.eval.evaluate), the robustness table (finger_rl.eval.robustness, also as
robustness.txt and robustness.json) with the paper's rows beside the shipped scale-1 specialist,
the paper's figures, a stream figure and a replay.

Reproducible: the training is bit-for-bit the same for the same seed and GeneralistConfig on
CPU, and SHIPPED_SEED with the default config is what finger_rl/pretrained/generalist.pt records
(tests/cli/test_mainjob.py holds the two to each other), so `make run` reproduces the shipped file.

Resuming: the training keeps no checkpoint (it is a few minutes), so a stopped run starts again.
A finished best.pt whose recorded config is the one asked for is kept and only evaluated again;
one trained with another config or seed is an error, never silently replaced.

--minutes is a wall-time limit on the training, checked at each of its progress lines (the
demonstrations, every clone check, each DAgger round). Past it the training stops with a
one-line error and writes nothing: a cut-short imitation run is not the policy the config
describes. --minutes 0 stops after the reference, before any training.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from finger_rl.errors import CheckpointError, ConfigError

# imported by the parser (SHIPPED_SEED): the job's modules are imported inside its functions, so
# that `finger-rl --help` stays quick

SHIPPED_SEED = 0  # the seed of finger_rl/pretrained/generalist.pt (its metadata records it)
POLICY_FILE = "best.pt"  # the name load_policy(run_dir) resolves first


def train_generalist(
    run_dir,
    seed: int = SHIPPED_SEED,
    minutes: float | None = None,
    overrides: dict | None = None,
    say=print,
    threads: int | None = None,
) -> tuple[Path, dict, bool]:
    """(policy file, its training summary, whether it was trained now) for RUN_DIR/best.pt:
    trained by finger_rl.learn.imitation.train_policy, or kept when it already holds this config.
    threads: torch's threads for the training (None: imitation.default_threads())."""
    from finger_rl.agents import generalist
    from finger_rl.io import check_writable_dir, load_safe
    from finger_rl.learn import imitation

    cfg = imitation.config_for(seed, overrides)
    want = imitation.recorded_config(cfg)
    path = Path(run_dir) / POLICY_FILE
    if path.exists():
        data = load_safe(path, "policy file")
        if not generalist.is_generalist_data(data):
            raise CheckpointError(f"{path} holds a policy that is not a generalist; give another --out")
        have = data.get("metadata", {}).get("config", {})
        if have != want:
            differ = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
            raise ConfigError(
                f"{path} was trained with another config (differs in {', '.join(differ)}); "
                "delete it or give another --out"
            )
        say(f"kept {path}: a finished generalist of seed {seed} (delete it to train again)")
        return path, data["metadata"], False
    check_writable_dir(path.parent)
    say(
        f"training the generalist, seed {seed}, into {path}"
        + (f", at most {minutes:g} min" if minutes is not None else "")
    )
    summary = imitation.train_policy(
        cfg,
        path,
        log=say,
        minutes=minutes,
        threads=imitation.default_threads() if threads is None else threads,
    )
    b = summary["best_check"]
    say(
        f"wrote {path}: {summary['wall_s']} s, best clone check {b['failures']} failures, "
        f"{b['mean_mm']:.3f} mm, final {b['final_mm']:.3f} mm"
    )
    return path, summary, True


def train_command(args) -> int:
    """`finger-rl train --config generalist [--seed S] [--out DIR] [--max-minutes M]`."""
    for flag, value in (("--algo", args.algo), ("--scale", args.scale), ("--max-steps", args.max_steps)):
        if value is not None:
            raise ConfigError(
                f"{flag} does not apply to the generalist (imitation learning over scales 0.9-1.25)"
            )
    if args.resume:
        raise ConfigError(
            "the generalist's training keeps no checkpoint; run the same command again "
            "(a finished best.pt in --out is kept)"
        )
    seed = 0 if args.seed is None else args.seed  # as `train` of any config
    out = args.out or Path("runs") / f"generalist-s{seed}"
    train_generalist(out, seed, args.max_minutes, say=note)
    return 0


def note(text):
    """A progress line on stderr (a command's `say`): stdout keeps only its results."""
    print(text, file=sys.stderr, flush=True)


def reference_rollouts(out: Path):
    """The URDFs at the paper's scales and the computed-torque reference's errors, printed."""
    from finger_rl.control.controllers import ComputedTorqueController
    from finger_rl.eval import evaluate as ev
    from finger_rl.model import finger as fg
    from finger_rl.model import urdf

    for s in fg.PAPER_SCALES:
        finger = fg.paper_finger(s)
        path = urdf.write_urdf(finger, out / f"urdf_scale_{s:g}")
        print(urdf.mass_property_table(finger))
        print(f"wrote {path}\n")
    print("computed-torque reference (RNEA + PD), waypoint error in mm at the 25 waypoint instants:")
    print(f"{'selector':<11} {'scale':>5} {'steps':>5} {'return':>8} {'mean':>7} {'std':>7} {'max':>7}")
    for sel in ev.PAPER_SELECTORS + ev.MIXTURES[1:2]:
        for s in fg.PAPER_SCALES:
            ro = ev.rollout(ComputedTorqueController(sel, s), sel, s)
            e = ev.waypoint_errors_mm(ro)
            print(
                f"{sel:<11} {s:5.2f} {ro['steps']:5d} {ro['ret']:8.1f} "
                f"{e.mean():7.3f} {e.std():7.3f} {e.max():7.3f}"
            )


def robustness_section(table) -> str:
    """The report's markdown of the robustness table and the paper's rows beside the specialist."""
    from finger_rl.eval import robustness as rb

    s = rb.summary(table)
    return "\n".join(
        [
            "## Robustness",
            "",
            "; ".join(rb.summary_lines(s)) + ". "
            "CT nominal: the computed-torque reference with the "
            "nominal Table 1 model. Also in robustness.txt and robustness.json; "
            "`finger-rl evaluate POLICY --robustness [--json]` prints it.",
            "",
            "```",
            rb.format_table(table),
            "```",
            "",
            "## The paper's rows: generalist beside the scale-1 specialist",
            "",
            "```",
            rb.format_paper_rows(table),
            "```",
        ]
    )


def robustness_files(policy, run_dir: Path, rows=None, reference=True) -> list:
    """The robustness table of `policy` (every row of robustness.cases(), or `rows`; beside the
    nominal-model reference unless reference=False) with the shipped specialist on the paper's
    rows, written as run_dir/robustness.txt and .json."""
    from finger_rl.eval import robustness as rb
    from finger_rl.io import atomic_write_text
    from finger_rl.learn.policy import load_policy

    table = rb.beside_specialist(rb.robustness_table(policy, reference, rows), load_policy("specialist"))
    atomic_write_text(
        run_dir / "robustness.txt", rb.format_table(table) + "\n\n" + rb.format_paper_rows(table) + "\n"
    )
    atomic_write_text(run_dir / "robustness.json", rb.to_json(table) + "\n")
    return table


def evaluate_and_report(policy, run_dir: Path, title: str):
    """The generalist's report in run_dir: paper metrics, robustness table, figures, replay."""
    from finger_rl.eval import evaluate as ev
    from finger_rl.eval import figures, replay
    from finger_rl.eval import robustness as rb

    t0 = time.perf_counter()
    results = ev.evaluate_policy(policy)
    results["policy"] = policy.source
    table = robustness_files(policy, run_dir)
    results["robustness"] = json.loads(rb.to_json(table))
    paths = figures.write_figures(policy, run_dir)
    paths.append(rb.stream_figure(policy, run_dir / "stream_swing.png"))
    html = replay.write_replay(policy, run_dir / "replay.html", selectors=figures.figure_selectors(policy))
    print(f"wrote {len(paths)} figures and {html}")
    json_path, report_path = ev.write_results(
        results, run_dir, title, policy.source, paths, sections=[robustness_section(table)]
    )
    print(ev.summary_table(results))
    print()
    print(rb.format_table(table))
    print(f"wrote {json_path} and {report_path} (evaluation {time.perf_counter() - t0:.0f} s)")
    return results


def run(args) -> int:
    """`finger-rl main`: see the module docstring."""
    from finger_rl.learn.policy import load_policy

    out = Path(args.out)
    reference_rollouts(out)
    if args.minutes == 0:
        return 0
    run_dir = out / "generalist"
    path, summary, _ = train_generalist(run_dir, args.seed, args.minutes, say=lambda s: print(s, flush=True))
    print(f"generalist {path}: trained in {summary['wall_s']} s (seed {args.seed})")
    policy = load_policy(path)  # one torch thread (load_policy's default)
    evaluate_and_report(policy, run_dir, f"finger_rl main job: the generalist (seed {args.seed})")
    return 0
