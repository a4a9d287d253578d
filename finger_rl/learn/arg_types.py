"""The command line's argument types: each turns one flag's text into a value or raises
argparse.ArgumentTypeError, which the parser prints as one line (exit 2). Numbers are checked
here, once: no negative counts, no NaN or infinite minutes, nothing past what the code takes."""

from __future__ import annotations

import argparse
import math

import numpy as np

from finger_rl.errors import FingerRLError
from finger_rl.learn.config import SEED_MAX
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr

INT_MAX = 2**63 - 1  # env steps, CPUs: what numpy and torch counters hold


def _fail(text):
    raise argparse.ArgumentTypeError(text)


def count(text, high=INT_MAX, what="an integer"):
    """An integer in [0, high]."""
    try:
        value = int(str(text).strip())
    except ValueError:
        _fail(f"expected {what}, got {text!r}")
    if not 0 <= value <= high:
        _fail(f"expected {what} from 0 to {high}, got {text!r}")
    return value


def seed(text):
    return count(text, SEED_MAX, "a seed")


def positive_count(text):
    value = count(text)
    if value < 1:
        _fail(f"expected an integer >= 1, got {text!r}")
    return value


def _number(what, zero_ok):
    """A finite number > 0 (or >= 0 if zero_ok), named `what` in the error."""

    def parse(text):
        try:
            value = float(text)
        except ValueError:
            _fail(f"expected {what} as a number, got {text!r}")
        if not math.isfinite(value):
            _fail(f"{what} must be a finite number, got {text!r}")
        if value < 0 or (value == 0 and not zero_ok):
            _fail(f"{what} must be a number {'>=' if zero_ok else '>'} 0, got {text!r}")
        return value

    return parse


minutes = _number("minutes", zero_ok=False)  # a budget
minutes_or_zero = _number("minutes", zero_ok=True)  # 0: skip that stage
positive_number = _number("a value", zero_ok=False)
noise_level = _number("the noise", zero_ok=True)


def scale(text):
    try:
        return fg.validate_scale(float(text))
    except (ValueError, FingerRLError) as exc:
        _fail(str(exc))


def passive(what, symbol, unit):
    """An argparse type for --damping / --stiffness: a finger.PASSIVE_PRESETS name or three
    comma-separated values."""

    def parse(text):
        value = text.strip()
        if value not in fg.PASSIVE_PRESETS:
            try:
                value = tuple(float(x) for x in value.split(","))
            except ValueError:
                _fail(
                    f"expected {' or '.join(fg.PASSIVE_PRESETS)} or "
                    f"{symbol}1,{symbol}2,{symbol}3 in {unit}, got {text!r}"
                )
        try:
            fg.passive_values(value, what)
        except FingerRLError as exc:
            _fail(str(exc))
        return value

    return parse


damping = passive("damping", "B", "N m s/rad")
stiffness = passive("stiffness", "K", "N m/rad")


def selector(text):
    """A trajectory: weights w_s,w_l as a pair of numbers; a name, stream or CSV path as given
    (checked by trajectory.parse_selector)."""

    try:
        weights = tr.parse_selector(text)
    except FingerRLError as exc:
        _fail(str(exc))
    return tuple(float(w) for w in weights) if np.shape(weights) == (2,) and "," in text else text.strip()


def seeds(text) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5' and '0-2,7' work too."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a = seed(lo)
            b = seed(hi) if sep else a
        except argparse.ArgumentTypeError:
            _fail(f"expected seeds like 0-4 or 0,2,5 (each 0 to 2**32 - 1), got {text!r}")
        if a > b:
            _fail(f"expected seeds like 0-4 or 0,2,5, got the inverted range {part!r}")
        out += range(a, b + 1)
    if len(set(out)) != len(out):
        _fail(f"a seed is given twice in {text!r}")
    return out


def scales(text) -> list[float]:
    """'0.9,1.0,1.1,1.25' -> [0.9, 1.0, 1.1, 1.25], each a valid finger scale."""
    out = [scale(part) for part in str(text).split(",")]
    if len(set(out)) != len(out):
        _fail(f"a scale is given twice in {text!r}")
    return out


def algos(text) -> list[str]:
    """'ddpg,td3' -> ['ddpg', 'td3']; the config's validation judges the names."""
    out = [a.strip() for a in str(text).split(",")]
    if not all(out) or len(set(out)) != len(out):
        _fail(f"expected distinct comma-separated names, got {text!r}")
    return out


def policy_source(parser, verb):
    """A command's policy to VERB: the optional RUN_DIR|CHECKPOINT and --pretrained."""
    parser.add_argument(
        "source",
        nargs="?",
        default=None,
        metavar="RUN_DIR|CHECKPOINT",
        help="a run directory (its best policy) or a .pt file",
    )
    parser.add_argument("--pretrained", action="store_true", help=f"{verb} the policy shipped with finger_rl")
