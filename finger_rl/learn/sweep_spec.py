"""A sweep's spec (sweep.json: config, seeds, scales, algos, budget) and its trials, each an
ordinary `train` run directory under OUT/trials/. finger_rl/learn/sweep.py runs them on Ray."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from finger_rl.errors import CheckpointError, FingerRLError
from finger_rl.io import atomic_write_text
from finger_rl.learn.config import TrainConfig, config_from_dict, load_config
from finger_rl.learn.state import CHECKPOINT, finished, load_checkpoint

SPEC_FILE = "sweep.json"
SPEC_FORMAT = "finger_rl/sweep-v1"
TRIALS = "trials"
ERROR_FILE = "error.txt"
SWEPT = ("seed", "scale", "algo")  # the fields a trial sets on top of the sweep's config
# A sweep larger than this is refused before anything starts (`--max-trials N` raises it): a
# typo such as --seeds 0-100000 would otherwise queue 100001 Ray tasks and folders.
MAX_TRIALS = 1000


class SweepError(FingerRLError, ValueError):
    """A bad sweep spec, a folder holding another sweep, or Ray missing or unreachable."""


@dataclass
class SweepSpec:
    """What a sweep runs: every (algo, scale, seed) of one config, each under one budget."""

    config: TrainConfig  # shared by every trial; its seed, scale and algo are replaced per trial
    seeds: list
    scales: list
    algos: list
    max_steps: int | None = None  # env-step budget of each trial, total over resumes
    max_minutes: float | None = None  # wall-time budget of each trial, total over resumes
    config_source: str = ""  # the preset name or TOML path it came from (for the reader only)

    @classmethod
    def build(
        cls,
        config="fast",
        seeds=(0,),
        scales=None,
        algos=None,
        max_steps=None,
        max_minutes=None,
        max_trials=MAX_TRIALS,
    ) -> SweepSpec:
        """From a config (preset, TOML path or TrainConfig) and lists (the CLI parses its strings:
        arg_types.seeds, scales, algos); scales and algos default to the config's own. More than
        max_trials trials is a SweepError."""
        base = load_config(config) if not isinstance(config, TrainConfig) else config
        seeds, scales = list(seeds), [base.scale] if scales is None else list(scales)
        algos = [base.algo] if algos is None else list(algos)

        if not seeds or not scales or not algos:
            raise SweepError("a sweep needs at least one seed, scale and algo")
        n = len(algos) * len(scales) * len(seeds)
        if n > max_trials:
            raise SweepError(
                f"{n} trials ({len(algos)} algo(s) x {len(scales)} "
                f"scale(s) x {len(seeds)} seed(s)) is more than the "
                f"limit of {max_trials}; give fewer seeds or scales, or raise the limit with --max-trials {n}"
            )
        if max_steps is not None and max_minutes is not None:
            raise SweepError("give at most one budget: --max-steps or --minutes")
        if base.eval_scales and (len(scales) > 1 or float(scales[0]) != base.scale):
            raise SweepError(
                "the config evaluates at its eval_scales, not at each trial's "
                "scale; sweep scales with eval_scales = [] or drop --scales"
            )
        spec = cls(
            base,
            seeds,
            [float(s) for s in scales],
            algos,
            max_steps,
            max_minutes,
            config_source="" if isinstance(config, TrainConfig) else str(config),
        )
        trials = spec.trials(Path("."))
        for t in trials:  # every trial's config must be valid before any runs
            t.train_config()
        if len({t.name for t in trials}) != len(trials):
            raise SweepError(
                "two scales give the same trial name; use scales that differ in their first 6 digits"
            )
        return spec

    def to_dict(self) -> dict:
        shared = {k: v for k, v in self.config.to_dict().items() if k not in SWEPT}
        return {
            "format": SPEC_FORMAT,
            "config": shared,
            "config_source": self.config_source,
            "seeds": list(self.seeds),
            "scales": list(self.scales),
            "algos": list(self.algos),
            "budget": {"max_steps": self.max_steps, "max_minutes": self.max_minutes},
        }

    @classmethod
    def from_dict(cls, d: dict, where="sweep.json") -> SweepSpec:
        if d.get("format") != SPEC_FORMAT:
            raise SweepError(f"{where} is not a finger_rl sweep spec ({SPEC_FORMAT})")
        config = config_from_dict(d["config"], where=where)
        return cls(
            config,
            list(d["seeds"]),
            [float(s) for s in d["scales"]],
            list(d["algos"]),
            d["budget"]["max_steps"],
            d["budget"]["max_minutes"],
            d.get("config_source", ""),
        )

    def trials(self, out) -> list[Trial]:
        root = Path(out) / TRIALS
        return [
            Trial(
                f"{a}-scale{s:g}-s{seed}",
                str(root / f"{a}-scale{s:g}-s{seed}"),
                {**self.config.to_dict(), "seed": seed, "scale": s, "algo": a},
                self.max_steps,
                self.max_minutes,
            )
            for a in self.algos
            for s in self.scales
            for seed in self.seeds
        ]

    def describe(self) -> str:
        n = len(self.seeds) * len(self.scales) * len(self.algos)
        return (
            f"{n} trials: {len(self.seeds)} seed(s) x "
            f"{len(self.scales)} scale(s) x {len(self.algos)} algo(s), "
            "config "
            f"{self.config.name}"
            f"{f' ({self.config_source})' if self.config_source not in ('', self.config.name) else ''}, "
            f"{budget_text(self.max_steps, self.max_minutes)}"
        )


def budget_text(max_steps, max_minutes) -> str:
    if max_steps is not None:
        return f"{max_steps} env steps per trial"
    if max_minutes is not None:
        return f"{max_minutes:g} min per trial"
    return "no budget (each trial runs until the threshold)"


def _spec_differences(stored: dict, given: dict) -> list[str]:
    diffs = []
    for key in ("seeds", "scales", "algos", "budget"):
        if stored.get(key) != given.get(key):
            diffs.append(f"{key} {stored.get(key)} here, {given.get(key)} given")
    a, b = stored.get("config", {}), given.get("config", {})
    changed = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if changed:
        diffs.append("config fields " + ", ".join(changed[:6]) + (" ..." if len(changed) > 6 else ""))
    return diffs


def save_or_check_spec(spec: SweepSpec, out) -> None:
    """Write OUT/sweep.json, or check that the sweep already there is this one."""
    path = Path(out) / SPEC_FILE
    given = json.loads(json.dumps(spec.to_dict()))  # as it reads back
    if path.exists():
        try:
            # read back through TrainConfig, so fields added to it since fill in with their defaults
            stored = json.loads(
                json.dumps(SweepSpec.from_dict(json.loads(path.read_text()), where=str(path)).to_dict())
            )
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, AttributeError) as exc:
            raise SweepError(f"{path} is damaged ({type(exc).__name__}: {exc})") from None
        except FingerRLError as exc:
            raise SweepError(f"{path} is not a sweep this finger_rl can resume: {exc}") from None
        diffs = _spec_differences(stored, given)
        if diffs:
            raise SweepError(
                f"{out} holds a different sweep ({'; '.join(diffs)}); re-run it with the options it "
                f"was started with, or choose another --out"
            )
        return
    atomic_write_text(path, json.dumps(given, indent=2) + "\n")


def load_spec(out) -> SweepSpec:
    path = Path(out) / SPEC_FILE
    if not path.is_file():
        raise SweepError(f"{out} holds no sweep ({SPEC_FILE} is missing)")
    return SweepSpec.from_dict(json.loads(path.read_text()), where=str(path))


@dataclass
class Trial:
    """One train run of the sweep: its name, run directory, full config and budget."""

    name: str
    dir: str
    config: dict
    max_steps: int | None
    max_minutes: float | None

    def train_config(self) -> TrainConfig:
        return config_from_dict(self.config, where=f"trial {self.name}")


def last_line(text: str) -> str:
    """The last non-empty line, cut to 300 characters: a traceback's exception line."""
    lines = [x for x in str(text).strip().splitlines() if x.strip()]
    return lines[-1].strip()[:300] if lines else ""


def trial_status(trial: Trial) -> tuple[str, dict | None, str]:
    """(status, checkpoint loop state or None, error line) of a trial from its run directory.

    failed: its last attempt wrote error.txt. finished / interrupted: its checkpoint is at or
    short of the budget. pending: no checkpoint yet. unreadable: a checkpoint that cannot be
    read (the trial, when run, reports why)."""
    run_dir = Path(trial.dir)
    error = ""
    if (run_dir / ERROR_FILE).is_file():
        error = last_line((run_dir / ERROR_FILE).read_text(errors="replace"))
    if not (run_dir / CHECKPOINT).is_file():
        return ("failed" if error else "pending"), None, error
    try:
        loop = load_checkpoint(run_dir / CHECKPOINT)["loop"]
    except (CheckpointError, KeyError, TypeError) as exc:
        return ("failed" if error else "unreadable"), None, error or str(exc)
    if error:
        return "failed", loop, error
    return ("finished" if finished(loop, trial.max_steps, trial.max_minutes) else "interrupted"), loop, ""
