"""The robustness table from the command line: `python -m finger_rl.cli.robustness [POLICY] [--json]
[--no-reference] [--hw-reference] [--figure PNG] [--specialist SOURCE]`, and what `finger-rl
evaluate --robustness` prints. The table itself is finger_rl/eval/robustness.py. A policy with a
learned residual (the generalist) gets its base alone (load_policy(source, residual=False)) as a
column beside it."""

from __future__ import annotations

import argparse
import sys

import torch

from finger_rl.errors import FingerRLError
from finger_rl.eval import robustness as rb
from finger_rl.learn.policy import load_policy


def main(argv=None):
    """CLI entry: `python -m finger_rl.cli.robustness [POLICY] [--json] [--figure PNG]` (the
    integrator hooks it as `finger-rl evaluate --robustness [--json]`)."""
    torch.set_num_threads(1)

    args = parser().parse_args(argv)
    try:
        print(
            run_cli(
                args.policy, args.json, not args.no_reference, args.figure, args.specialist, args.hw_reference
            )
        )
    except FingerRLError as exc:
        print(f"finger-rl-robustness: error: {exc}", file=sys.stderr)
        return 2
    return 0


def run_cli(
    source=None, as_json=False, reference=True, figure=None, specialist=None, hw_reference=False
) -> str:
    """What `finger-rl evaluate --robustness [--json]` prints; specialist: a policy source
    (e.g. the scale-1 policy.pt) to run on the paper's rows beside the generalist; hw_reference:
    computed-torque-hw as a column too. A policy with a learned residual gets its base alone beside it."""
    policy = load_policy(source or "generalist")  # any policy: the generalist's batch form, others per scale
    base = base_of(source or "generalist", policy)
    table = rb.robustness_table(policy, reference, base=base, hw_reference=hw_reference)
    if specialist:
        rb.beside_specialist(table, load_policy(specialist))
    if figure:
        rb.stream_figure(policy, figure)
    if as_json:
        return rb.to_json(table)
    return rb.format_table(table) + ("\n\n" + rb.format_paper_rows(table) if specialist else "")


def parser() -> argparse.ArgumentParser:
    """The command's argument parser (its flags are listed in docs/api.md)."""
    p = argparse.ArgumentParser(prog="finger-rl-robustness")
    p.add_argument("policy", nargs="?", default=None, help="a policy source (default the shipped generalist)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-reference", action="store_true")
    p.add_argument(
        "--hw-reference", action="store_true", help="also run computed-torque-hw on every row (slow)"
    )
    p.add_argument("--figure", default=None, help="also write the stream figure to this PNG")
    p.add_argument(
        "--specialist", default=None, help="a policy source run on the paper's rows beside the generalist"
    )
    return p


def base_of(source, policy):
    """The base alone of a policy with a learned residual (load_policy(source, residual=False)),
    or None for one without."""
    if getattr(policy, "base", "none") == "none":
        return None
    return load_policy(source, residual=False)


if __name__ == "__main__":
    raise SystemExit(main())
