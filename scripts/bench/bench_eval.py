"""Benchmark of batched policy inference: evaluations, the robustness table and the
clone checks, every episode as a finger of one env with one policy call per step, against the
same episodes one by one (the same code with one finger), in the same run.

Usage: PYTHONPATH=. python scripts/bench/bench_eval.py [--skip-robustness]

  1. `finger-rl evaluate --pretrained` (the generalist) and the specialist's paper tables:
     evaluate.evaluate_policy's 11 episodes (4 scales x 2 paths, Table 2's 3 mixtures);
  2. `finger-rl evaluate --pretrained --robustness`: robustness.robustness_table, the policy and
     the computed-torque reference on every row, and the specialist on the paper's rows (as
     the main job's report adds it);
  3. the clone checks: the generalist's (imitation.check, 32 validation fingers) and the
     specialist training's (training.evaluator: evaluate.batched_check over configs/all_scales.toml's
     eval_scales x 2 paths).

Each line prints both times in seconds, the ratio, and how far the two agree: the largest
difference of a waypoint error (mm) over the episodes without sensor noise (a finger alone
draws other noise than inside a batch, so noisy episodes are not the same episodes) and
whether every such episode ended at the same step. torch runs on one thread.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from finger_rl.agents.generalist import BatchedStudent  # noqa: E402
from finger_rl.eval import evaluate as ev  # noqa: E402
from finger_rl.eval import robustness as rb  # noqa: E402
from finger_rl.learn import imitation as im  # noqa: E402
from finger_rl.learn.config import load_config  # noqa: E402
from finger_rl.learn.policy import load_policy  # noqa: E402
from finger_rl.model import finger as fg  # noqa: E402
from finger_rl.tasks import fleet  # noqa: E402


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def line(what, together_s, alone_s, agree):
    print(f"{what:<46} {together_s:8.2f} {alone_s:9.2f} {alone_s / together_s:7.2f}x  {agree}", flush=True)


def agreement(pairs) -> str:
    """pairs: (together, alone) of waypoint errors (mm, NaN past a failure) and end steps."""
    d = np.concatenate(
        [np.abs(np.asarray(a, float) - np.asarray(b, float)).ravel() for (a, _), (b, _) in pairs]
        or [np.zeros(0)]
    )
    diff = float(d[np.isfinite(d)].max(initial=0.0))  # NaN: no waypoint reached in either
    same = all(sa == sb for (_, sa), (_, sb) in pairs)
    return f"max diff {diff:.1e} mm over {len(pairs)} episodes, same end steps: {'yes' if same else 'NO'}"


def evaluation(policy, name):
    episodes = [(sel, s) for s in fg.PAPER_SCALES for sel in ev.PAPER_SELECTORS] + [
        (mix, 1.0) for mix in ev.MIXTURES
    ]
    together_s, together = timed(lambda: ev.rollouts(policy, episodes))
    alone_s, alone = timed(lambda: [ev.rollout(policy, *e) for e in episodes])
    full_s, _ = timed(lambda: ev.evaluate_policy(policy))
    pairs = [
        ((ev.waypoint_errors_mm(a), a["steps"]), (ev.waypoint_errors_mm(b), b["steps"]))
        for a, b in zip(together, alone, strict=True)
    ]
    line(f"evaluate, {name} ({len(episodes)} episodes)", together_s, alone_s, agreement(pairs))
    print(f"{'':<4}(evaluate_policy, metrics included: {full_s:.2f} s)")


def _noise_free(finger) -> bool:
    return not finger.get("angle_noise") and not finger.get("velocity_noise")


def batch_bits(policy, n) -> str:
    """How far the actor's float32 output for one input moves with the batch it is computed in."""
    x = torch.randn(n, policy.actor.n_inputs, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        together = policy.actor(x)
        alone = torch.cat([policy.actor(x[i : i + 1]) for i in range(n)])
    return f"max |diff| {float((together - alone).abs().max()):.1e} (the action in [-1, 1] per joint)"


def robustness(policy, specialist):
    rows = rb.cases()
    together_s, table = timed(lambda: rb.robustness_table(policy))
    alone_s, alone = timed(lambda: [rb.robustness_table(policy, rows=[row])[0] for row in rows])
    pairs = [
        ((t[who]["mean_mm"], t[who]["failure_step"]), (a[who]["mean_mm"], a[who]["failure_step"]))
        for row, t, a in zip(rows, table, alone, strict=True)
        if _noise_free(row["spec"])
        for who in ("policy", "reference")
    ]
    line(f"robustness table ({len(rows)} rows x policy, reference)", together_s, alone_s, agreement(pairs))
    for row, t, a in zip(rows, table, alone, strict=True):
        for who in ("policy", "reference"):
            x, y = t[who], a[who]
            if _noise_free(row["spec"]) and (
                x["failure_step"] != y["failure_step"]
                or not np.isclose(x["mean_mm"], y["mean_mm"], 0, 1e-5, equal_nan=True)
            ):
                print(
                    f"{'':<4}differs: {row['case']} ({who}): end step {x['failure_step']} together, "
                    f"{y['failure_step']} alone; mean {x['mean_mm']:.5f} and {y['mean_mm']:.5f} mm"
                )
    print(
        f"{'':<4}the actor's output, one finger alone against inside a batch of {len(rows)}: "
        f"{batch_bits(policy, len(rows))}"
    )
    paper = [r["spec"] for r in rows if r["group"] == "paper"]
    s_together, got = timed(lambda: fleet.run(paper, rb.batch_controller(specialist)))
    s_alone, one = timed(lambda: [fleet.run([c], rb.batch_controller(specialist))[0] for c in paper])
    pairs = [
        ((g["waypoint_errors_mm"], g["failure_step"]), (o["waypoint_errors_mm"], o["failure_step"]))
        for g, o in zip(got, one, strict=True)
    ]
    line(f"  + the specialist on the {len(paper)} paper rows", s_together, s_alone, agreement(pairs))
    return together_s + s_together, alone_s + s_alone


def clone_checks(policy, specialist):
    cases = im.validation_cases(im.GeneralistConfig().validation)
    student = lambda: BatchedStudent(policy.actor, *policy.reference)  # noqa: E731
    together_s, got = timed(lambda: fleet.run(cases, student(), seed=im.VALIDATION_SEED))
    alone_s, one = timed(lambda: [fleet.run([c], student(), seed=im.VALIDATION_SEED)[0] for c in cases])
    pairs = [
        ((g["waypoint_errors_mm"], g["failure_step"]), (o["waypoint_errors_mm"], o["failure_step"]))
        for c, g, o in zip(cases, got, one, strict=True)
        if _noise_free(c)
    ]
    line(f"generalist clone check ({len(cases)} fingers)", together_s, alone_s, agreement(pairs))
    scales = load_config(ROOT / "configs" / "all_scales.toml").eval_scales
    act = lambda obs, s: specialist(obs, s)  # noqa: E731  (the evaluator's agent.act on network_input)
    together_s2, res = timed(lambda: ev.batched_check(act, scales))
    alone_s2, one = timed(
        lambda: {
            (sel, s): ev.batched_check(act, (s,), selectors=(sel,))[sel]
            for sel in ev.PAPER_SELECTORS
            for s in scales
        }
    )
    pairs = [
        (
            (res[sel]["by_scale"][f"{s:g}"]["waypoint_mm"], res[sel]["by_scale"][f"{s:g}"]["steps"]),
            (r["waypoint_mm"], r["steps"]),
        )
        for (sel, s), r in one.items()
    ]
    line(f"specialist training check ({len(pairs)} episodes)", together_s2, alone_s2, agreement(pairs))
    return together_s + together_s2, alone_s + alone_s2


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--skip-robustness",
        action="store_true",
        help="leave out the robustness table (about a minute one by one)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    generalist, specialist = load_policy("pretrained"), load_policy("specialist")
    # warm-up: the models of each scale are cached
    ev.rollouts(specialist, [("sinusoidal", s) for s in fg.PAPER_SCALES])
    print(
        f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
        f"torch threads {torch.get_num_threads()}"
    )
    print(
        f"{'':<46} {'batched':>8} {'one by one':>9} {'ratio':>8}  agreement (episodes without sensor noise)"
    )
    evaluation(generalist, "generalist (--pretrained)")
    evaluation(specialist, "specialist")
    if not args.skip_robustness:
        robustness(generalist, specialist)
    clone_checks(generalist, specialist)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
