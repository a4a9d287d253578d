"""The `finger-rl` command line. Each subcommand is a small function; bad input exits 2 with
one line on stderr and no traceback."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from finger_rl.errors import FingerRLError


def _scale(text):
    from finger_rl import finger as fg

    try:
        return fg.validate_scale(float(text))
    except (ValueError, FingerRLError) as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def cmd_urdf(args):
    from finger_rl import finger as fg
    from finger_rl import urdf

    base = fg.load_anthropometry(args.anthropometry) if args.anthropometry else fg.PAPER_FINGER
    finger = base.at_scale(args.scale)
    source = finger.resolve_inertia(args.inertia)
    path = urdf.write_urdf(finger, args.out, source, mesh_dir=args.mesh_dir)
    print(urdf.mass_property_table(finger, source))
    print(f"wrote {path}")
    return 0


def cmd_main(args):
    """The main job: the finger at the paper's four scales, then the model-based reference."""
    from finger_rl import evaluate as ev
    from finger_rl import finger as fg
    from finger_rl import urdf
    from finger_rl.controllers import ComputedTorqueController

    out = Path(args.out)
    for s in fg.PAPER_SCALES:
        finger = fg.paper_finger(s)
        path = urdf.write_urdf(finger, out / f"urdf_scale_{s:g}")
        print(urdf.mass_property_table(finger))
        print(f"wrote {path}\n")
    print("computed-torque reference (RNEA + PD), waypoint error in mm at the 25 waypoint instants:")
    print(f"{'selector':<11} {'scale':>5} {'steps':>5} {'return':>8} {'mean':>7} {'std':>7} {'max':>7}")
    for sel in ("sinusoidal", "linear", "M5050"):
        for s in fg.PAPER_SCALES:
            ro = ev.rollout(ComputedTorqueController(sel, s), sel, s)
            e = ev.waypoint_errors_mm(ro)
            print(f"{sel:<11} {s:5.2f} {ro['steps']:5d} {ro['ret']:8.1f} {e.mean():7.3f} {e.std():7.3f} {e.max():7.3f}")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (and exit 2), like every other error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="finger-rl", description="Deep-RL control of a prosthetic index finger (Rubio et al., Robotics 2025).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("urdf", help="write a finger URDF and its frustum meshes")
    p.add_argument("--scale", type=_scale, default=1.0, help="uniform finger scale, 0.5-2.0 (the paper used 0.9-1.25)")
    p.add_argument("--inertia", default=None, help="inertia source: paper (Table 1, the paper preset's default) or mesh (trimesh)")
    p.add_argument("--anthropometry", type=Path, default=None, help="TOML file describing your own finger (see finger_rl/finger.py)")
    p.add_argument("--out", type=Path, required=True, help="output folder; gets finger.urdf and meshes/")
    p.add_argument("--mesh-dir", type=Path, default=None, help="mesh folder (default OUT/meshes)")
    p.set_defaults(func=cmd_urdf)

    p = sub.add_parser("main", help="the main job of `make run`: URDFs at the paper's scales and the reference controller")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    p.set_defaults(func=cmd_main)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
