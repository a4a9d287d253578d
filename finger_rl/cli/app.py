"""The `finger-rl` command line. Each subcommand is a small function; bad input exits 2 with
one line on stderr and no traceback."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from finger_rl.errors import FingerRLError
from finger_rl.learn import arg_types as arg

# The commands import what they run inside their functions, so that `finger-rl --help` and a bad
# flag answer without loading torch, Pinocchio or the rest of the package.


def cmd_urdf(args):
    from finger_rl.model import finger as fg
    from finger_rl.model import urdf

    base = fg.load_anthropometry(args.anthropometry) if args.anthropometry else fg.PAPER_FINGER
    finger = base.at_scale(args.scale)
    source = finger.resolve_inertia(args.inertia)
    path = urdf.write_urdf(finger, args.out, source, mesh_dir=args.mesh_dir, damping=args.damping)
    print(urdf.mass_property_table(finger, source))
    damping = fg.passive_values(args.damping, "damping")
    if damping.any():
        print("joint damping in <dynamics> (N m s/rad): " + ", ".join(f"{b:.3g}" for b in damping))
    print(f"wrote {path}")
    return 0


def cmd_main(args):
    """The main job of `make run`: URDFs, the reference, the generalist's training and report
    (finger_rl/cli/mainjob.py)."""
    from finger_rl.cli import mainjob

    return mainjob.run(args)


def cmd_train(args):
    """Train (or --resume) a run; every stop leaves a checkpoint that resumes bit-identically."""
    if (
        args.config == "generalist" and not args.resume
    ):  # imitation learning, not a Trainer run (finger_rl/cli/mainjob.py)
        from finger_rl.cli import mainjob

        return mainjob.train_command(args)
    from finger_rl.learn.loop import stop_signals

    # SIGINT and SIGTERM are caught from here on, not only once the loop runs: the start checkpoint
    # is written before it, and a signal in between must still end the run cleanly (exit 0)
    with stop_signals() as caught:
        return _train(args, caught)


def _train(args, caught):
    from finger_rl.cli.mainjob import note
    from finger_rl.errors import ConfigError
    from finger_rl.learn.config import load_config
    from finger_rl.learn.trainer import Trainer

    if args.resume:
        if args.out is None:
            raise ConfigError("--resume needs --out RUN_DIR, the run to continue")
        trainer = Trainer.resume(args.out, say=note)
        c = trainer.config
        if args.config is not None:
            raise ConfigError(
                f"a resumed run keeps the config it started with ({args.out}/config.toml); drop --config"
            )
        if args.seed is not None and args.seed != c.seed:
            raise ConfigError(f"{args.out} was started with seed {c.seed}; a resumed run keeps its seed")
        if args.algo is not None and args.algo != c.algo:
            raise ConfigError(
                f"{args.out} was started with algo {c.algo!r}; a resumed run keeps its algorithm"
            )
        if args.scale is not None and args.scale != c.scale:
            raise ConfigError(f"{args.out} was started at scale {c.scale:g}; a resumed run keeps its finger")
    else:
        config = load_config(args.config or "fast")
        if args.scale is not None and (config.scale_range or config.eval_scales):
            raise ConfigError(
                "--scale trains and evaluates at one scale; this "
                "config sets scale_range or eval_scales (set them to [])"
            )
        config = config.replace(
            **{
                k: v
                for k, v in (("seed", args.seed), ("algo", args.algo), ("scale", args.scale))
                if v is not None
            }
        )
        out = args.out or Path("runs") / f"{config.name}-{config.algo}-s{config.seed}"
        trainer = Trainer(config, out)
    print(
        f"run {trainer.run_dir} (config {trainer.config.name}, "
        f"algo {trainer.config.algo}, seed {trainer.config.seed})",
        file=sys.stderr,
    )
    trainer.run(
        max_steps=args.max_steps, max_minutes=args.max_minutes, progress=not args.no_progress, caught=caught
    )
    print(trainer.summary())
    return 0


def _one_torch_thread(policy):
    """One call per env step on a small net: extra intra-op threads only contend (0.5 ms a call
    on one thread against 27 ms on two, measured on a busy 2-core machine)."""
    import torch

    torch.set_num_threads(int(policy.config.get("torch_threads", 1)))


def cmd_evaluate(args):
    """Deterministic rollouts of a policy: SPEC §8 metrics, results.json and report.md."""

    from finger_rl.errors import ConfigError
    from finger_rl.eval import evaluate as ev
    from finger_rl.learn import policy as policy_io

    if args.hw_reference and not args.robustness:
        raise ConfigError("--hw-reference applies to --robustness only")
    if (
        args.controller is not None
    ):  # a model-based controller on the finger (finger_rl/cli/hand.py lets it by)
        return _evaluate_controller(args)
    if args.pretrained == (args.source is not None):
        raise ConfigError("give exactly one of RUN_DIR|CHECKPOINT or --pretrained")
    source = "pretrained" if args.pretrained else args.source
    if args.robustness:  # the robustness table (finger_rl/cli/robustness.py)
        from finger_rl.cli import robustness

        print(robustness.run_cli(source, args.json, hw_reference=args.hw_reference))
        return 0
    policy = policy_io.load_policy(source)
    _one_torch_thread(policy)
    if args.out is not None:
        out = args.out
    elif args.pretrained:
        out = Path("results") / "pretrained"
    else:
        out = Path(source) if Path(source).is_dir() else Path(source).parent
    from finger_rl.io import check_writable_dir

    check_writable_dir(out)
    finger = {
        "inertia": policy.config.get("inertia", "paper"),
        "finger": policy.trained_finger(),  # None: the paper's
        "damping": args.damping if args.damping is not None else policy.config.get("damping", "none"),
        "stiffness": args.stiffness if args.stiffness is not None else policy.config.get("stiffness", "none"),
    }
    selectors = (
        args.selector or policy.config.get("selectors") or ev.PAPER_SELECTORS
    )  # the policy's own trajectories by default
    results = ev.evaluate_policy(
        policy,
        scales=args.scale,
        selectors=selectors,
        mixtures=not args.no_mixtures,
        **finger,
        **_hardware_options(args),
    )
    results["policy"] = policy.source
    json_path, report_path = ev.write_results(results, out, "finger_rl evaluation", policy.source)
    if args.json:
        print(json.dumps(results, indent=2, default=float))
    else:
        print(ev.summary_table(results))
        print(f"wrote {json_path} and {report_path}")
    return 0


def _hardware_options(args) -> dict:
    """The env options of evaluate's hardware flags that were given (finger_rl.sim.variations)."""
    names = ("observation_delay", "action_lag", "joint_friction", "mass_factors", "gravity_angle")
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def _evaluate_controller(args):
    """evaluate --controller computed-torque|computed-torque-hw: the finger's model-based
    controllers, in the env of the hardware flags; computed-torque-hw assumes their delay and lag."""
    from finger_rl.errors import ConfigError
    from finger_rl.eval import evaluate as ev
    from finger_rl.io import check_writable_dir

    if args.pretrained or args.source is not None or args.robustness:
        raise ConfigError("--controller takes no RUN_DIR|CHECKPOINT, --pretrained or --robustness")
    hardware = _hardware_options(args)
    passive = {"damping": args.damping or "none", "stiffness": args.stiffness or "none"}
    if args.controller == "computed-torque-hw":
        from finger_rl.control.hardware import HardwareComputedTorqueController

        policy = HardwareComputedTorqueController(
            observation_delay=hardware.get("observation_delay", 0),
            action_lag=hardware.get("action_lag", 0.0),
            **passive,
        )
    else:
        from finger_rl.control.controllers import ComputedTorqueController

        policy = ComputedTorqueController(**passive)
    out = check_writable_dir(args.out if args.out is not None else Path("results") / args.controller)
    results = ev.evaluate_policy(
        policy,
        scales=args.scale,
        selectors=args.selector or ev.PAPER_SELECTORS,
        mixtures=not args.no_mixtures,
        **passive,
        **hardware,
    )
    results["policy"] = f"{args.controller} controller"
    json_path, report_path = ev.write_results(results, out, "finger_rl evaluation", results["policy"])
    if args.json:
        print(json.dumps(results, indent=2, default=float))
    else:
        print(ev.summary_table(results))
        print(f"wrote {json_path} and {report_path}")
    return 0


def cmd_export(args):
    """A standalone TorchScript or ONNX actor whose output is joint torque in N m
    (finger_rl/deploy/export.py)."""
    from finger_rl.deploy import export
    from finger_rl.errors import ConfigError

    if args.pretrained == (args.source is not None):
        raise ConfigError("give exactly one of RUN_DIR|CHECKPOINT or --pretrained")
    if args.format == "c":  # C99 source + header for a microcontroller (finger_rl/deploy/cexport.py)
        from finger_rl.deploy import cexport

        return cexport.run("pretrained" if args.pretrained else args.source, args)
    result = export.export_policy("pretrained" if args.pretrained else args.source, args.format, args.out)
    print(result.summary())
    return 0


def _shown_policy(args):
    """replay/figures: the policy named by RUN_DIR|CHECKPOINT, --pretrained or --controller,
    with a label and the default output folder."""
    from finger_rl.errors import ConfigError

    given = [x for x in (args.source, args.pretrained or None, args.controller) if x is not None]
    if len(given) != 1:
        raise ConfigError(
            "give exactly one of RUN_DIR|CHECKPOINT, --pretrained or --controller computed-torque"
        )
    if args.controller is not None:
        from finger_rl.control.controllers import ComputedTorqueController

        return ComputedTorqueController(), "computed-torque controller", Path("results") / "computed-torque"
    from finger_rl.learn import policy as policy_io

    source = "pretrained" if args.pretrained else args.source
    policy = policy_io.load_policy(source)
    _one_torch_thread(policy)
    if args.pretrained:
        folder = Path("results") / "pretrained"
    else:
        folder = Path(source) if Path(source).is_dir() else Path(source).parent
    return policy, policy.source, folder


def cmd_replay(args):
    """A self-contained meshcat HTML replay of deterministic rollouts (finger_rl/eval/replay.py)."""

    from finger_rl.eval import replay
    from finger_rl.io import check_writable_dir

    if args.log is not None:  # a `finger-rl serve` log (finger_rl/deploy/servelog.py)
        from finger_rl.deploy import servelog

        return servelog.replay_log(args)
    if args.out.is_dir():
        from finger_rl.errors import OutputError

        raise OutputError(f"--out {args.out} is a folder; give the HTML file to write")
    check_writable_dir(args.out.parent)
    policy, label, _ = _shown_policy(args)
    start = time.perf_counter()
    path = replay.write_replay(
        policy, args.out, selectors=args.selector, scales=args.scale, title=f"finger_rl replay: {label}"
    )
    print(
        f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {time.perf_counter() - start:.1f} s): "
        f"{len(args.selector)} selector(s) x {len(args.scale)} scale(s), side by side"
    )
    return 0


def cmd_figures(args):
    """PNGs of the paper's Figs. 2-10 from deterministic rollouts (finger_rl/eval/figures.py)."""
    from finger_rl.eval import figures
    from finger_rl.io import check_writable_dir

    policy, label, folder = _shown_policy(args)
    out = check_writable_dir(args.out if args.out is not None else folder)
    paths = figures.write_figures(policy, out, scales=args.scale)
    print(f"figures of {label}:")
    for p in paths:
        print(f"wrote {p}")
    return 0


def _shown_policy_arguments(p, verb):
    arg.policy_source(p, verb)
    p.add_argument(
        "--controller",
        choices=("computed-torque",),
        default=None,
        help=f"{verb} the model-based reference instead of a policy",
    )


def cmd_convert(args):
    """Rewrite a checkpoint or policy file of an earlier finger_rl in today's layout."""
    from finger_rl.learn.state import convert_file

    print(convert_file(args.source, args.out))
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (and exit 2), like every other error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from finger_rl import __version__  # mainjob is light: the standard library and finger_rl.errors
    from finger_rl.cli import mainjob

    parser = _Parser(
        prog="finger-rl",
        description="Deep-RL control of a prosthetic index finger (Rubio et al., Robotics 2025).",
    )
    parser.add_argument(
        "--version", action="version", version=f"finger-rl {__version__}", help="print the version and exit"
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("urdf", help="write a finger URDF and its frustum meshes")
    p.add_argument(
        "--scale", type=arg.scale, default=1.0, help="uniform finger scale, 0.5-2.0 (the paper used 0.9-1.25)"
    )
    p.add_argument(
        "--inertia",
        default=None,
        help="inertia source: paper (Table 1, the paper preset's default) or mesh (trimesh)",
    )
    p.add_argument(
        "--anthropometry",
        type=Path,
        default=None,
        help="TOML file describing your own finger (see finger_rl/model/finger.py)",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder; gets finger.urdf and meshes/")
    p.add_argument("--mesh-dir", type=Path, default=None, help="mesh folder (default OUT/meshes)")
    p.add_argument(
        "--damping",
        type=arg.damping,
        default="none",
        help="joint damping written to <dynamics>: none (default), physiological, or B1,B2,B3 in N m s/rad",
    )
    p.set_defaults(func=cmd_urdf)

    p = sub.add_parser(
        "train", help="train a policy (DDPG as in the paper, the fast default, or the generalist)"
    )
    p.add_argument(
        "--config",
        default=None,
        help="fast (default; seed 1 is the shipped specialist), "
        "paper, generalist (imitation, finger_rl/cli/mainjob.py; "
        f"seed {mainjob.SHIPPED_SEED} is the shipped generalist), "
        "or a TOML file (see finger_rl/learn/config.py)",
    )
    p.add_argument("--algo", default=None, help="learning algorithm (default: the config's, ddpg)")
    p.add_argument(
        "--seed",
        type=arg.seed,
        default=None,
        help="seed of torch, numpy and the envs, 0 to 2**32 - 1 (default: the config's, 0)",
    )
    p.add_argument(
        "--scale",
        type=arg.scale,
        default=None,
        help="finger scale of the whole run: demonstrations, "
        "training and evaluation (default: the config's, 1)",
    )
    p.add_argument("--out", type=Path, default=None, help="run directory (default runs/CONFIG-ALGO-sSEED)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument(
        "--max-minutes",
        type=arg.minutes,
        default=None,
        help="wall-time budget in minutes, in total over all resumes",
    )
    p.add_argument(
        "--max-steps", type=arg.count, default=None, help="env-step budget, in total over all resumes"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("evaluate", help="evaluate a policy: the paper's metrics, results.json and report.md")
    arg.policy_source(p, "evaluate")
    p.add_argument(
        "--scale",
        type=arg.scale,
        nargs="+",
        default=[0.9, 1.0, 1.1, 1.25],
        help="finger scales (default the paper's four)",
    )
    p.add_argument(
        "--selector",
        type=arg.selector,
        nargs="+",
        default=None,
        help="trajectories: names (sinusoidal, linear, M2575, M5050, M7525) "
        "or weights w_s,w_l (default: those the policy trained on)",
    )
    p.add_argument("--no-mixtures", action="store_true", help="skip the Table 2 mixtures")
    p.add_argument(
        "--damping",
        type=arg.damping,
        default=None,
        help="joint damping of the evaluated finger (default: what the policy trained with)",
    )
    p.add_argument(
        "--stiffness",
        type=arg.stiffness,
        default=None,
        help="joint stiffness of the evaluated finger (default: what the policy trained with)",
    )
    p.add_argument(
        "--observation-delay",
        type=arg.count,
        default=None,
        metavar="STEPS",
        help="env option: the observation shows the state of that many 1 ms steps ago (0-10)",
    )
    p.add_argument(
        "--action-lag",
        type=arg.noise_level,
        default=None,
        metavar="MS",
        help="env option: a first-order actuator lag with this time constant, ms (0-30)",
    )
    p.add_argument(
        "--joint-friction",
        type=arg.noise_level,
        default=None,
        metavar="NM",
        help="env option: Coulomb friction at every joint, N m (0-5e-3)",
    )
    p.add_argument(
        "--mass-factors",
        type=float,
        nargs=3,
        default=None,
        metavar="F",
        help="env option: the phalanges' masses times these factors (proximal, medial, distal)",
    )
    p.add_argument(
        "--gravity-angle",
        type=float,
        default=None,
        metavar="RAD",
        help="env option: gravity turned in the finger's plane, rad (-pi to pi)",
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument(
        "--robustness",
        action="store_true",
        help="print the robustness table instead: scales, blends, "
        "streams, mass mismatch, damping, noise, delay",
    )
    p.add_argument(
        "--hw-reference",
        action="store_true",
        help="with --robustness: also a computed-torque-hw column (told each row's delay and lag; slow)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="where results.json and report.md go (default: the run directory)",
    )
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser(
        "export", help="export a policy as a standalone TorchScript or ONNX actor (torque in N m)"
    )
    arg.policy_source(p, "export")
    p.add_argument(
        "--format",
        choices=("torchscript", "onnx", "c"),
        default="torchscript",
        help="torchscript (default), onnx (needs pip install .[export]) "
        "or c (C99 finger_policy.h/.c into the --out folder)",
    )
    p.add_argument("--out", type=Path, required=True, help="the file to write (the folder, with --format c)")
    from finger_rl.deploy import cexport

    cexport.add_arguments(p)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("replay", help="a self-contained meshcat HTML replay of a policy's rollouts")
    _shown_policy_arguments(p, "replay")
    p.add_argument(
        "--selector",
        type=arg.selector,
        nargs="+",
        default=["sinusoidal"],
        help="trajectories (default sinusoidal): names or "
        "weights w_s,w_l; several become fingers side by side",
    )
    p.add_argument(
        "--scale",
        type=arg.scale,
        nargs="+",
        default=[1.0],
        help="finger scales (default 1); several become rows of fingers",
    )
    p.add_argument("--out", type=Path, required=True, help="the HTML file to write")
    from finger_rl.deploy import servelog

    servelog.add_replay_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser(
        "serve",
        help="the policy or the reference in a real-time 1 kHz "
        "loop on the simulated finger, selector over UDP",
    )
    from finger_rl.deploy import serve

    serve.add_arguments(p)  # finger_rl/deploy/serve.py
    p.set_defaults(func=serve.run)

    p = sub.add_parser(
        "figures",
        help="PNGs of the paper's Figs. 2-10 (fingertip paths, "
        "torques, angles, velocities, mixtures, scales)",
    )
    _shown_policy_arguments(p, "draw")
    p.add_argument(
        "--scale",
        type=arg.scale,
        nargs="+",
        default=[0.9, 1.1, 1.25],
        help="finger scales of Fig. 10 (default 0.9 1.1 1.25)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: the run directory; results/pretrained or results/computed-torque)",
    )
    p.set_defaults(func=cmd_figures)

    p = sub.add_parser(
        "sweep",
        help="seeds x scales x algorithms: many train runs as Ray tasks, then a summary table and plots",
    )
    from finger_rl.learn import sweep

    sweep.add_arguments(p)  # finger_rl/learn/sweep.py

    p = sub.add_parser(
        "convert", help="rewrite a checkpoint or policy file of an earlier finger_rl in today's layout"
    )
    p.add_argument("source", type=Path, help="the .pt file to read (it is read without executing code)")
    p.add_argument("--out", type=Path, required=True, help="the file to write")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser(
        "demos", help="computed-torque demonstrations as a Minari dataset (pip install '.[demos]')"
    )
    from finger_rl.learn import demos

    demos.add_arguments(p)  # finger_rl/learn/demos.py

    p = sub.add_parser(
        "main",
        help="the main job of `make run`: URDFs, the reference "
        "controller, the generalist's training and its report",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out"),
        help="output folder (the generalist and its report in OUT/generalist)",
    )
    p.add_argument(
        "--minutes",
        type=arg.minutes_or_zero,
        default=15.0,
        help="wall-time limit of the generalist's training: past "
        "it, it stops and writes nothing (0: no training)",
    )
    p.add_argument(
        "--seed",
        type=arg.seed,
        default=mainjob.SHIPPED_SEED,
        help=f"training seed ({mainjob.SHIPPED_SEED} gave the shipped generalist)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_main)

    from finger_rl.cli import hand as hand_cli

    hand_cli.extend(sub)  # `--hand` on urdf, evaluate, replay, figures and train (finger_rl/cli/hand.py)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors (2) and --help (0), as a return code for callers
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args) or 0
    except FingerRLError as exc:
        print(f"finger-rl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"finger-rl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
