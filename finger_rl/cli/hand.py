"""The hand's command-line hooks: `--hand` on urdf, evaluate, replay, figures and train.

finger_rl/cli/app.py calls extend(subparsers) once; each hooked subcommand gets a `--hand` flag
(and the hand's own options) and runs the hand's command when it is given, its own otherwise.

    finger-rl urdf --hand [--scale S] [--finger-scale DIGIT=S ...] --out DIR
    finger-rl evaluate --hand --controller computed-torque|learned|PATH [--scale ...] [--selector ...]
                       [--finger-selector DIGIT=SELECTOR ...]
    finger-rl replay --hand --controller computed-torque | --pretrained | PATH  [--finger-selector ...]
                     --out hand.html

A selector is anything the finger takes (a name, w_s,w_l, a stream such as ramp or
swing:linear->M5050@0.25, a CSV path); --selector applies to every digit not given its own by
--finger-selector.
    finger-rl figures --hand --controller computed-torque | --pretrained | PATH  [--out DIR]
    finger-rl train --hand [--seed N] --out hand_policy.pt
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from finger_rl.errors import ConfigError, FingerRLError

# imported by the parser: the hand's modules are imported inside the hooks that use them, so that
# `finger-rl --help` stays quick

CONTROLLER_HELP = (
    "with --hand: computed-torque, learned (the shipped hand policy) or a hand policy file; "
    "without: computed-torque or computed-torque-hw (the finger's model-based controllers)"
)
FINGER_CONTROLLERS = ("computed-torque", "computed-torque-hw")  # finger-rl evaluate --controller


def _finger_scale(text):
    from finger_rl.model import finger as fg
    from finger_rl.model import hand as an

    digit, sep, value = text.partition("=")
    if not sep or digit not in an.DIGITS:
        raise argparse.ArgumentTypeError(
            f"expected DIGIT=SCALE with DIGIT one of {', '.join(an.DIGITS)}, got {text!r}"
        )
    try:
        return digit, fg.validate_scale(float(value))
    except (ValueError, FingerRLError) as exc:
        raise argparse.ArgumentTypeError(f"{digit}: {exc}") from None


def _finger_scales(args) -> dict:
    return dict(getattr(args, "finger_scale", None) or [])


def _finger_selector(text):
    from finger_rl.learn import arg_types as arg
    from finger_rl.model import hand as an

    digit, sep, value = text.partition("=")
    if not sep or digit not in an.DIGITS:
        raise argparse.ArgumentTypeError(
            f"expected DIGIT=SELECTOR with DIGIT one of {', '.join(an.DIGITS)}, got {text!r}"
        )
    try:
        return digit, arg.selector(value)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{digit}: {exc}") from None


def _hand_selectors(args) -> list:
    """One hand selector per --selector (default: evaluate.EVAL_SELECTORS), each digit named by
    --finger-selector taking its own instead."""
    from finger_rl.eval import hand_evaluate as he
    from finger_rl.model import hand as an

    own = dict(getattr(args, "finger_selector", None) or [])
    base = args.selector or list(he.EVAL_SELECTORS)
    return [(sel, {**{d: sel for d in an.DIGITS}, **own} if own else sel) for sel in base]


def extend(subparsers):
    """Add `--hand` (and the hand's options) to the subcommands that exist."""
    hooks = {
        "urdf": cmd_urdf,
        "evaluate": cmd_evaluate,
        "replay": cmd_replay,
        "figures": cmd_figures,
        "train": cmd_train,
    }
    for name, hand_cmd in hooks.items():
        p = subparsers.choices.get(name)
        if p is None:
            continue
        p.add_argument(
            "--hand",
            action="store_true",
            help="the whole hand (five digits) instead of the finger; see README 'The whole hand'",
        )
        if name in ("evaluate", "replay"):
            p.add_argument(
                "--finger-selector",
                type=_finger_selector,
                action="append",
                default=None,
                metavar="DIGIT=SEL",
                help="with --hand: one digit's selector (a name, "
                "w_s,w_l, a stream or a CSV path), repeatable",
            )
        if name != "train":
            p.add_argument(
                "--finger-scale",
                type=_finger_scale,
                action="append",
                default=None,
                metavar="DIGIT=S",
                help="with --hand: one digit's scale (thumb, index, middle, ring, little), repeatable",
            )
        if name == "evaluate":
            p.add_argument("--controller", default=None, help=CONTROLLER_HELP)
        p.set_defaults(func=_dispatch(p.get_default("func"), hand_cmd, name))


def _dispatch(finger_cmd, hand_cmd, name):
    def run(args):
        if getattr(args, "hand", False):
            return hand_cmd(args)
        for option in ("finger_scale", "finger_selector"):
            if getattr(args, option, None):
                raise ConfigError(f"--{option.replace('_', '-')} needs --hand (finger-rl {name} --hand ...)")
        if name == "evaluate" and args.controller not in (None, *FINGER_CONTROLLERS):
            raise ConfigError(
                f"--controller {args.controller} needs --hand; the finger's evaluate takes "
                f"RUN_DIR|CHECKPOINT, --pretrained or --controller {' or '.join(FINGER_CONTROLLERS)}"
            )
        return finger_cmd(args)

    return run


def _refuse(args, **defaults):
    """One-line errors for finger options the hand does not take."""
    for key, default in defaults.items():
        if getattr(args, key, default) != default:
            raise ConfigError(f"--{key.replace('_', '-')} is a finger option; the hand does not take it")


def cmd_urdf(args):
    from finger_rl.model import hand as an
    from finger_rl.model import hand_urdf

    _refuse(args, anthropometry=None, damping="none")
    hand = an.Hand(args.scale, _finger_scales(args))
    path = hand_urdf.write_urdf(hand, args.out, args.inertia, mesh_dir=args.mesh_dir)
    print(hand_urdf.mass_property_table(hand, args.inertia))
    print(f"wrote {path}")
    return 0


def _controller(args):
    """(policy, label, name) from --controller, a positional source or --pretrained."""
    given = [
        x
        for x in (
            getattr(args, "controller", None),
            getattr(args, "source", None),
            "learned" if getattr(args, "pretrained", False) else None,
        )
        if x is not None
    ]
    if len(given) != 1:
        raise ConfigError(
            "with --hand give exactly one of --controller "
            "computed-torque|learned|PATH, a hand policy PATH or --pretrained"
        )
    choice = str(given[0])
    if choice == "computed-torque":
        from finger_rl.control.hand_controllers import HandComputedTorqueController

        return HandComputedTorqueController(), "hand computed-torque controller", "computed-torque"
    from finger_rl.agents import hand_learned as learned

    policy = learned.load("shipped" if choice == "learned" else choice)
    import torch

    torch.set_num_threads(1)  # one small forward per step: extra threads only contend
    return policy, f"hand policy {policy.source}", "learned"


def _rows(policy, args):
    from finger_rl.eval import hand_evaluate as he
    from finger_rl.model import hand as an

    cases = [(name, sel, s) for s in args.scale for name, sel in _hand_selectors(args)]
    fingers = _finger_scales(args)
    if hasattr(
        policy, "act"
    ):  # the learned policy: every episode one hand of a vector env, one call per step for all
        ros = he.batched_rollouts(
            policy.act, [an.Hand(s, fingers) for _, _, s in cases], [sel for _, sel, _ in cases]
        )
    else:  # the computed-torque controller keeps each episode's state: one episode at a time
        ros = [he.rollout(policy, sel, s, fingers) for _, sel, s in cases]
    return [(_name(name), s, he.metrics(ro)) for (name, _, s), ro in zip(cases, ros, strict=True)]


def _name(selector):
    from finger_rl.tasks import trajectory as tr

    return selector if isinstance(selector, str) else tr.selector_name(selector)


def cmd_evaluate(args):
    """Deterministic hand rollouts: each digit's waypoint error per selector and scale."""
    from finger_rl.eval import hand_evaluate as he
    from finger_rl.io import atomic_write_text, check_writable_dir
    from finger_rl.model import hand as an

    _refuse(args, no_mixtures=False, damping=None, stiffness=None)
    policy, label, name = _controller(args)
    out = check_writable_dir(args.out if args.out is not None else Path("results") / f"hand-{name}")
    rows = _rows(policy, args)
    completed = [m for _, _, m in rows if m["completed"]]
    worst_long = max(
        (m["digits"][d]["mean_mm"] for m in completed for d in an.LONG_FINGERS), default=math.nan
    )
    worst_thumb = max((m["digits"]["thumb"]["mean_mm"] for m in completed), default=math.nan)
    results = {
        "controller": label,
        "finger_scales": _finger_scales(args),
        "finger_selectors": {d: _name(sel) for d, sel in getattr(args, "finger_selector", None) or []},
        "completed": len(completed),
        "episodes": len(rows),
        "worst_long_finger_mm": worst_long,
        "worst_thumb_mm": worst_thumb,
        "rollouts": [{"selector": sel, "scale": s, **m} for sel, s, m in rows],
    }
    path = atomic_write_text(out / "hand_results.json", json.dumps(results, indent=2) + "\n")
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(f"{label}: mean waypoint error (mm) per digit")
        print(he.table(rows))
        print(
            f"completed {len(completed)}/{len(rows)}; worst long "
            f"finger {worst_long:.3f} mm, thumb {worst_thumb:.3f} mm"
        )
        print(f"wrote {path}")
    return 0


def cmd_replay(args):
    from finger_rl.eval import hand_replay

    policy, label, _ = _controller(args)
    selectors = (
        [sel for _, sel in _hand_selectors(args)] if getattr(args, "finger_selector", None) else args.selector
    )
    path = hand_replay.write_replay(
        policy,
        args.out,
        selectors=selectors,
        scales=args.scale,
        finger_scales=_finger_scales(args),
        title=f"finger_rl hand replay: {label}",
    )
    print(
        f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB): "
        f"{len(selectors)} selector(s) x {len(args.scale)} scale(s)"
    )
    return 0


def cmd_figures(args):
    from finger_rl.eval import hand_replay
    from finger_rl.io import check_writable_dir

    policy, label, name = _controller(args)
    out = check_writable_dir(args.out if args.out is not None else Path("results") / f"hand-{name}")
    for p in hand_replay.write_figures(policy, out, scales=args.scale, finger_scales=_finger_scales(args)):
        print(f"wrote {p}")
    return 0


def cmd_train(args):
    from finger_rl.learn import hand_training as training

    _refuse(args, config=None, algo=None, resume=False, max_steps=None, max_minutes=None, scale=None)
    if args.out is None:
        raise ConfigError("train --hand needs --out FILE, the hand policy to write (e.g. hand_policy.pt)")
    seed = 0 if args.seed is None else args.seed
    training.train(training.HandBCConfig(seed=seed), args.out)
    return 0
