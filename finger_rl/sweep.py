"""Sweeps: seeds x scales x algorithms, each trial an ordinary `train` run, run as Ray tasks.

    finger-rl sweep --config fast --seeds 0-4 --scales 0.9,1.0,1.1,1.25 --algos ddpg \\
        --max-steps 20000 --out sweeps/scales

    sweeps/scales/
        sweep.json               the spec: config, seeds, scales, algos, budget (a re-run must match it)
        trials/ddpg-scale0.9-s0/  one run directory per trial (config.toml, checkpoint.pt, best.pt,
        ...                       episodes.csv, evaluations.csv; error.txt when its last attempt failed)
        sweep.csv                one row per trial (SWEEP_FIELDS)
        summary.md               mean ± std over seeds per algorithm and scale, beside the paper
        learning_curves.png      noiseless evaluations against env steps, mean and ± std band over seeds
        error_vs_scale.png       waypoint error against finger scale, with the paper's numbers

Each trial is one Ray task of `--cpus-per-trial` CPUs (1 by default) that calls `run_trial`, a
plain function that also runs without Ray (scripts/bench_sweep.py runs it in sequence). Without
--address the sweep starts a Ray instance of its own on this machine (`address="local"`, so it
never attaches to someone else's cluster by accident) and stops it at the end; with --address it
joins that cluster, whose nodes must have finger_rl installed and see --out at the same path
(a shared filesystem), since each trial writes its run directory itself.

Re-running the same command resumes the sweep. A trial is finished when its checkpoint says the
threshold stopped it or its budget is used up (budgets are totals over resumes, as in `train`);
finished trials are skipped without being touched, interrupted ones resume from their
checkpoints, and the others start. A trial that raises writes the traceback to its error.txt and
is reported as failed; the others go on, and the next re-run tries it again. SIGINT or SIGTERM
asks running trials to checkpoint and stop (a second signal stops them at once). A sweep killed
outright (SIGKILL) resumes too, from each trial's last checkpoint; Ray's DashboardAgent and
RuntimeEnvAgent of the killed instance may outlive it and are safe to kill by their pids.
The command exits 0 when every trial finished, 1 when one failed, 130 when interrupted, and 2
on bad input (a different spec in --out, Ray missing, a cluster that does not answer).

Failures can be provoked without any test hook: a trial folder holding a damaged checkpoint.pt
fails on resume with a CheckpointError, as a real damaged checkpoint would (tests/test_sweep.py).

The per-trial figures are those of the trial's last noiseless evaluation (as in evaluations.csv
and the checkpoint). summary.md averages them over the finished seeds of each algorithm and
scale; its ± is the sample std over seeds, while the paper's ± is the std over the 25 waypoints
of its single policy.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import signal
import socket
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from finger_rl import evaluate as ev
from finger_rl.config import TrainConfig, config_from_dict, load_config
from finger_rl.errors import CheckpointError, FingerRLError
from finger_rl.io import atomic_write_bytes, atomic_write_text, check_writable_dir

SPEC_FILE = "sweep.json"
SPEC_FORMAT = "finger_rl/sweep-v1"
TRIALS = "trials"
ERROR_FILE = "error.txt"
SWEEP_CSV = "sweep.csv"
SUMMARY = "summary.md"
CURVES_PNG = "learning_curves.png"
SCALE_PNG = "error_vs_scale.png"
LOCK_FILE = ".sweep.lock"
INSTALL_HINT = "pip install '.[sweep]'"
SELECTORS = ("sinusoidal", "linear")
SWEPT = ("seed", "scale", "algo")  # the fields a trial sets on top of the sweep's config
GRACE_S = 60.0  # how long a signalled sweep waits for running trials to checkpoint

# sweep.csv: one row per trial. The per-selector figures are those of the last evaluation.
SWEEP_FIELDS = ["trial", "algo", "scale", "seed", "status", "stop_reason", "env_steps", "iterations", "wall_s", "evaluations",
                "threshold_env_steps", "threshold_wall_s", "sinusoidal_return", "linear_return", "sinusoidal_steps", "linear_steps",
                "sinusoidal_waypoint_mm", "linear_waypoint_mm", "completed", "best_error_mm", "error"]


class SweepError(FingerRLError, ValueError):
    """A bad sweep spec, a folder holding another sweep, or Ray missing or unreachable."""


# -- the spec ------------------------------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5' and '0-2,7' work too."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if lo > hi:
                    raise ValueError
                seeds += range(lo, hi + 1)
            else:
                seeds.append(int(part))
        except ValueError:
            raise SweepError(f"--seeds: expected seeds like 0-4 or 0,2,5, got {text!r}") from None
    if any(s < 0 for s in seeds):
        raise SweepError(f"--seeds: seeds must be >= 0, got {text!r}")
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"--seeds: a seed is given twice in {text!r}")
    return seeds


def parse_scales(text: str) -> list[float]:
    """'0.9,1.0,1.1,1.25' -> [0.9, 1.0, 1.1, 1.25], each a valid finger scale."""
    from finger_rl import finger as fg

    scales = []
    for part in str(text).split(","):
        try:
            scales.append(fg.validate_scale(float(part)))
        except ValueError:
            raise SweepError(f"--scales: expected comma-separated numbers, got {text!r}") from None
        except FingerRLError as exc:
            raise SweepError(f"--scales: {exc}") from None
    if len(set(scales)) != len(scales):
        raise SweepError(f"--scales: a scale is given twice in {text!r}")
    return scales


def parse_algos(text: str) -> list[str]:
    """'ddpg,td3' -> ['ddpg', 'td3']; TrainConfig.validate judges the names."""
    algos = [a.strip() for a in str(text).split(",")]
    if not all(algos) or len(set(algos)) != len(algos):
        raise SweepError(f"--algos: expected distinct comma-separated names, got {text!r}")
    return algos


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
    def build(cls, config="fast", seeds="0", scales=None, algos=None, max_steps=None, max_minutes=None) -> "SweepSpec":
        """From the CLI's strings (or lists); scales and algos default to the config's own."""
        base = load_config(config) if not isinstance(config, TrainConfig) else config
        seeds = parse_seeds(seeds) if isinstance(seeds, str) else list(seeds)
        scales = [base.scale] if scales is None else parse_scales(scales) if isinstance(scales, str) else list(scales)
        algos = [base.algo] if algos is None else parse_algos(algos) if isinstance(algos, str) else list(algos)
        if not seeds or not scales or not algos:
            raise SweepError("a sweep needs at least one seed, scale and algo")
        if max_steps is not None and max_minutes is not None:
            raise SweepError("give at most one budget: --max-steps or --minutes")
        if base.eval_scales and (len(scales) > 1 or float(scales[0]) != base.scale):
            raise SweepError("the config evaluates at its eval_scales, not at each trial's scale; sweep scales with eval_scales = [] or drop --scales")
        spec = cls(base, seeds, [float(s) for s in scales], algos, max_steps, max_minutes,
                   config_source="" if isinstance(config, TrainConfig) else str(config))
        trials = spec.trials(Path("."))
        for t in trials:  # every trial's config must be valid before any runs
            t.train_config()
        if len({t.name for t in trials}) != len(trials):
            raise SweepError("two scales give the same trial name; use scales that differ in their first 6 digits")
        return spec

    def to_dict(self) -> dict:
        shared = {k: v for k, v in self.config.to_dict().items() if k not in SWEPT}
        return {"format": SPEC_FORMAT, "config": shared, "config_source": self.config_source, "seeds": list(self.seeds),
                "scales": list(self.scales), "algos": list(self.algos),
                "budget": {"max_steps": self.max_steps, "max_minutes": self.max_minutes}}

    @classmethod
    def from_dict(cls, d: dict, where="sweep.json") -> "SweepSpec":
        if d.get("format") != SPEC_FORMAT:
            raise SweepError(f"{where} is not a finger_rl sweep spec ({SPEC_FORMAT})")
        config = config_from_dict({**d["config"], "preset": d["config"]["name"]}, where=where)
        return cls(config, list(d["seeds"]), [float(s) for s in d["scales"]], list(d["algos"]), d["budget"]["max_steps"],
                   d["budget"]["max_minutes"], d.get("config_source", ""))

    def trials(self, out) -> list["Trial"]:
        root = Path(out) / TRIALS
        return [Trial(f"{a}-scale{s:g}-s{seed}", str(root / f"{a}-scale{s:g}-s{seed}"),
                      {**self.config.to_dict(), "seed": seed, "scale": s, "algo": a}, self.max_steps, self.max_minutes)
                for a in self.algos for s in self.scales for seed in self.seeds]

    def describe(self) -> str:
        n = len(self.seeds) * len(self.scales) * len(self.algos)
        return (f"{n} trials: {len(self.seeds)} seed(s) x {len(self.scales)} scale(s) x {len(self.algos)} algo(s), "
                f"config {self.config.name}{f' ({self.config_source})' if self.config_source not in ('', self.config.name) else ''}, "
                f"{budget_text(self.max_steps, self.max_minutes)}")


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
            stored = json.loads(json.dumps(SweepSpec.from_dict(json.loads(path.read_text()), where=str(path)).to_dict()))
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, AttributeError) as exc:
            raise SweepError(f"{path} is damaged ({type(exc).__name__}: {exc})") from None
        except FingerRLError as exc:
            raise SweepError(f"{path} is not a sweep this finger_rl can resume: {exc}") from None
        diffs = _spec_differences(stored, given)
        if diffs:
            raise SweepError(f"{out} holds a different sweep ({'; '.join(diffs)}); re-run it with the options it "
                             f"was started with, or choose another --out")
        return
    atomic_write_text(path, json.dumps(given, indent=2) + "\n")


def load_spec(out) -> SweepSpec:
    path = Path(out) / SPEC_FILE
    if not path.is_file():
        raise SweepError(f"{out} holds no sweep ({SPEC_FILE} is missing)")
    return SweepSpec.from_dict(json.loads(path.read_text()), where=str(path))


# -- one trial ---------------------------------------------------------------------------------------
@dataclass
class Trial:
    """One train run of the sweep: its name, run directory, full config and budget."""

    name: str
    dir: str
    config: dict
    max_steps: int | None
    max_minutes: float | None

    def train_config(self) -> TrainConfig:
        return config_from_dict({**self.config, "preset": self.config["name"]}, where=f"trial {self.name}")


def budget_used(loop: dict, max_steps, max_minutes) -> bool:
    """Whether a run in this loop state is finished under the budget: the threshold (or another
    final stop) ended it, or its env steps or minutes are used up."""
    if loop.get("done"):
        return True
    if max_steps is not None and loop.get("env_steps", 0) >= max_steps:
        return True
    return max_minutes is not None and loop.get("elapsed_s", 0.0) >= 60 * max_minutes


def _last_line(text: str) -> str:
    """The last non-empty line, cut to 300 characters: a traceback's exception line."""
    lines = [x for x in str(text).strip().splitlines() if x.strip()]
    return lines[-1].strip()[:300] if lines else ""


def run_trial(trial: Trial | dict) -> dict:
    """Start or resume one trial in its run directory and train it to its budget.

    Never raises for a failing trial: the traceback goes to RUN_DIR/error.txt and the result
    says 'failed'. (A KeyboardInterrupt, which is how Ray cancels a task, still propagates.)"""
    from finger_rl.train import CHECKPOINT, Trainer

    trial = trial if isinstance(trial, Trial) else Trial(**trial)
    run_dir = Path(trial.dir)
    error_path = run_dir / ERROR_FILE
    result = {"trial": trial.name, "status": "failed", "resumed": False, "stop_reason": "", "env_steps": 0, "elapsed_s": 0.0,
              "error": "", "host": os.uname().nodename, "pid": os.getpid()}
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        error_path.unlink(missing_ok=True)
        config = trial.train_config()
        if (run_dir / CHECKPOINT).exists():
            trainer = Trainer.resume(run_dir)
            result["resumed"] = True
            if trainer.config.to_dict() != config.to_dict():
                raise CheckpointError(f"{run_dir / CHECKPOINT} was started with another config than this sweep's trial")
        else:
            trainer = Trainer(config, run_dir)
        state = trainer.run(max_steps=trial.max_steps, max_minutes=trial.max_minutes, progress=False)
    except Exception as exc:
        text = traceback.format_exc()
        try:
            atomic_write_text(error_path, text)
        except FingerRLError:
            pass
        result["error"] = f"{type(exc).__name__}: {_last_line(str(exc)) or 'no message'}"
        return result
    loop = vars(state)
    result.update(status="finished" if budget_used(loop, trial.max_steps, trial.max_minutes) else "interrupted",
                  stop_reason=state.stop_reason, env_steps=state.env_steps, elapsed_s=state.elapsed_s)
    return result


def trial_status(trial: Trial) -> tuple[str, dict | None, str]:
    """(status, checkpoint loop state or None, error line) of a trial from its run directory.

    failed: its last attempt wrote error.txt. finished / interrupted: its checkpoint is at or
    short of the budget. pending: no checkpoint yet. unreadable: a checkpoint that cannot be
    read (the trial, when run, reports why)."""
    from finger_rl.train import CHECKPOINT, load_checkpoint

    run_dir = Path(trial.dir)
    error = ""
    if (run_dir / ERROR_FILE).is_file():
        error = _last_line((run_dir / ERROR_FILE).read_text(errors="replace"))
    if not (run_dir / CHECKPOINT).is_file():
        return ("failed" if error else "pending"), None, error
    try:
        loop = load_checkpoint(run_dir / CHECKPOINT)["loop"]
    except (CheckpointError, KeyError, TypeError) as exc:
        return ("failed" if error else "unreadable"), None, error or str(exc)
    if error:
        return "failed", loop, error
    return ("finished" if budget_used(loop, trial.max_steps, trial.max_minutes) else "interrupted"), loop, ""


# -- running on Ray ----------------------------------------------------------------------------------
@dataclass
class SweepOutcome:
    out: Path
    results: dict = field(default_factory=dict)  # trial name -> run_trial's result (this invocation)
    skipped: list = field(default_factory=list)  # finished before this invocation
    interrupted: bool = False
    rows: list = field(default_factory=list)  # sweep.csv rows
    paths: list = field(default_factory=list)  # files aggregate() wrote
    ray_init_s: float = 0.0  # ray.init, seconds
    trials_s: float = 0.0  # first trial submitted to last result, seconds
    ray_s: float = 0.0  # ray.init to ray.shutdown done, seconds

    @property
    def failed(self) -> list:
        return [r for r in self.rows if r["status"] == "failed"]


def require_ray():
    try:
        import ray
    except ImportError:
        raise SweepError(f"sweep runs its trials on Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


class _Lock:
    """An exclusive lock on OUT/.sweep.lock, so two sweeps never drive the same trials."""

    def __init__(self, out):
        import fcntl

        self.path = Path(out) / LOCK_FILE
        self.fh = open(self.path, "a")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            raise SweepError(f"another finger-rl sweep is running into {out}") from None

    def release(self):
        self.fh.close()


def run_sweep(spec: SweepSpec, out, address: str | None = None, num_cpus: int | None = None, cpus_per_trial: float = 1.0,
              log=print) -> SweepOutcome:
    """Run (or resume) the sweep into `out` on Ray, then aggregate it. See the module doc."""
    ray = require_ray()
    if not (isinstance(cpus_per_trial, (int, float)) and math.isfinite(cpus_per_trial) and cpus_per_trial > 0):
        raise SweepError(f"--cpus-per-trial must be a number > 0, got {cpus_per_trial!r}")
    if address is not None and num_cpus is not None:
        raise SweepError("--num-cpus sizes the local Ray instance; a cluster (--address) has its own CPUs")
    if num_cpus is not None and num_cpus < 1:
        raise SweepError(f"--num-cpus must be >= 1, got {num_cpus}")
    out = check_writable_dir(Path(out).resolve())
    lock = _Lock(out)
    outcome = SweepOutcome(out)
    try:
        save_or_check_spec(spec, out)
        log(f"sweep {out}: {spec.describe()}")
        todo, notes = [], []
        for t in spec.trials(out):
            status, loop, _ = trial_status(t)
            if status == "finished":
                outcome.skipped.append(t.name)
                continue
            todo.append(t)
            if loop is not None:
                notes.append(f"  {t.name}: resumes from its checkpoint at {loop.get('env_steps', 0)} env steps "
                             f"(stopped by {loop.get('stop_reason') or 'a kill'})")
        log(f"  {len(outcome.skipped)} finished already (skipped), {len(todo)} to run")
        for line in notes:
            log(line)
        if todo:
            _run_on_ray(ray, todo, outcome, address, num_cpus, cpus_per_trial, log)
        outcome.rows, outcome.paths = aggregate(out)
    finally:
        lock.release()
    return outcome


def _run_on_ray(ray, todo, outcome, address, num_cpus, cpus_per_trial, log):
    import logging

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no phoning home from a research tool
    if address is not None:
        _check_reachable(address)
    t0 = time.perf_counter()
    try:
        if address is None:
            ray.init(address="local", num_cpus=num_cpus or len(os.sched_getaffinity(0)), include_dashboard=False, log_to_driver=False,
                     logging_level=logging.WARNING)
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise SweepError(f"cannot {'start a local Ray instance' if address is None else f'join the Ray cluster at {address}'}: "
                         f"{_last_line(str(exc))}") from None
    outcome.ray_init_s = time.perf_counter() - t0
    signals = []
    handlers = {}
    try:
        cpus = ray.cluster_resources().get("CPU", 0)
        where = "local Ray" if address is None else f"Ray cluster {address}"
        log(f"  on {where}: {cpus:g} CPUs, {cpus_per_trial:g} per trial (started in {outcome.ray_init_s:.1f} s)")
        if cpus < cpus_per_trial:
            raise SweepError(f"a trial needs {cpus_per_trial:g} CPUs but the {where} has {cpus:g}")
        remote = ray.remote(run_trial).options(num_cpus=cpus_per_trial, max_retries=0)
        # ray.init replaces the driver's SIGTERM handler; ours asks the trials to checkpoint and stop
        for sig in (signal.SIGINT, signal.SIGTERM):
            handlers[sig] = signal.signal(sig, lambda signum, frame: signals.append(signum))
        t_submit = time.perf_counter()
        pending = {remote.remote(dataclasses.asdict(t)): t for t in todo}
        done_count, stage, deadline = 0, "running", 0.0
        while pending:
            if signals and stage == "running":
                # a cancelled task gets SIGINT, on which Trainer.run checkpoints and returns
                log(f"  {signal.Signals(signals[0]).name}: asking {len(pending)} trial(s) to checkpoint and stop "
                    f"(signal again to stop them at once); re-run the same command to resume")
                outcome.interrupted, stage, deadline = True, "stopping", time.monotonic() + GRACE_S
                for ref in pending:
                    ray.cancel(ref)
            elif stage == "stopping" and (len(signals) > 1 or time.monotonic() > deadline):
                stage = "killed"
                for ref in pending:
                    ray.cancel(ref, force=True)
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                t = pending.pop(ref)
                done_count += 1
                result = _result_of(ray, ref, t)
                outcome.results[t.name] = result
                log(f"  [{done_count}/{len(todo)}] {_result_line(result, t)}")
        outcome.trials_s = time.perf_counter() - t_submit
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)
        ray.shutdown()
        outcome.ray_s = time.perf_counter() - t0


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A HOST:PORT that nothing answers on is an error now: ray.init would retry it for minutes."""
    if address == "auto" or "://" in address or ":" not in address:
        return
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except ValueError:
        raise SweepError(f"--address: expected HOST:PORT or auto, got {address!r}") from None
    except OSError as exc:
        raise SweepError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}") from None


def _result_of(ray, ref, trial: Trial) -> dict:
    """run_trial's result, or a failed / interrupted one when the task itself did not return."""
    try:
        return ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        return {"trial": trial.name, "status": "interrupted", "stop_reason": "cancelled", "env_steps": None, "error": ""}
    except ray.exceptions.RayError as exc:  # the worker died (killed, out of memory, segfault)
        text = f"{type(exc).__name__}: {exc}"
        try:
            atomic_write_text(Path(trial.dir) / ERROR_FILE, text + "\n")
        except FingerRLError:
            pass
        return {"trial": trial.name, "status": "failed", "stop_reason": "", "env_steps": None, "error": _last_line(text)}


def _result_line(r: dict, t: Trial) -> str:
    if r["status"] == "failed":
        return f"{t.name} FAILED: {r['error']} (see {Path(t.dir) / ERROR_FILE})"
    steps = "" if r.get("env_steps") is None else f", {r['env_steps']} env steps"
    took = f", {r['elapsed_s']:.1f} s of training" if r.get("elapsed_s") else ""
    return f"{t.name} {r['status']}{' (resumed)' if r.get('resumed') else ''}: {r['stop_reason'] or '-'}{steps}{took}"


# -- aggregation (no Ray needed) ------------------------------------------------------------------------
def _csv_rows(path, limit=None) -> list[dict]:
    if not Path(path).is_file():
        return []
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return rows if limit is None else rows[:limit]


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def trial_record(trial: Trial) -> dict:
    """A trial's sweep.csv row, plus its evaluation rows under '_evaluations' (for the plots)."""
    from finger_rl.train import EVAL_LOG

    status, loop, error = trial_status(trial)
    c = trial.config
    row = {k: "" for k in SWEEP_FIELDS}
    row.update(trial=trial.name, algo=c["algo"], scale=c["scale"], seed=c["seed"], status=status, error=error)
    evals = []
    if loop is not None:
        evals = _csv_rows(Path(trial.dir) / EVAL_LOG, loop.get("log_rows", {}).get(EVAL_LOG))  # rows the checkpoint knows
        last = loop.get("last_eval") or {}
        row.update(stop_reason=loop.get("stop_reason", ""), env_steps=loop.get("env_steps", 0), iterations=loop.get("iteration", 0),
                   wall_s=round(loop.get("elapsed_s", 0.0), 3), evaluations=len(evals),
                   threshold_env_steps=_blank(loop.get("threshold_env_steps")), threshold_wall_s=_blank(loop.get("threshold_wall_s")),
                   best_error_mm=_blank(loop.get("best_error_mm")))
        if all(s in last for s in SELECTORS):
            for s in SELECTORS:
                row[f"{s}_return"] = last[s]["return"]
                row[f"{s}_steps"] = last[s]["steps"]
                row[f"{s}_waypoint_mm"] = last[s]["waypoint_mm"]
            row["completed"] = all(bool(last[s]["completed"]) for s in SELECTORS)
    row["_evaluations"] = evals
    return row


def _blank(x):
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def mean_std(values) -> tuple[float, float, int]:
    """(mean, sample std, n) over the finite values; std is nan for fewer than two."""
    v = np.array([_float(x) for x in values], float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan, int(v.size)


def _pm(stats, digits=3) -> str:
    m, s, n = stats
    if n == 0:
        return "—"
    if n == 1:
        return f"{m:.{digits}f} (1 seed)"
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def group_stats(rows: list[dict], spec: SweepSpec) -> list[dict]:
    """Per (algo, scale): counts and mean ± std over the finished seeds of the last evaluation."""
    groups = []
    for a in spec.algos:
        for s in spec.scales:
            members = [r for r in rows if r["algo"] == a and float(r["scale"]) == s]
            fin = [r for r in members if r["status"] == "finished"]
            g = {"algo": a, "scale": s, "trials": len(members), "finished": len(fin),
                 "failed": sum(r["status"] == "failed" for r in members),
                 "completed": sum(r["completed"] is True for r in fin),
                 "threshold": sum(r["threshold_env_steps"] != "" for r in fin),
                 "threshold_env_steps": mean_std(r["threshold_env_steps"] for r in fin),
                 "threshold_wall_s": mean_std(r["threshold_wall_s"] for r in fin)}
            for sel in SELECTORS:
                g[f"{sel}_waypoint_mm"] = mean_std(r[f"{sel}_waypoint_mm"] for r in fin)
                g[f"{sel}_return"] = mean_std(r[f"{sel}_return"] for r in fin)
            groups.append(g)
    return groups


def summary_markdown(spec: SweepSpec, out, rows: list[dict]) -> str:
    groups = group_stats(rows, spec)
    counts = {k: sum(r["status"] == k for r in rows) for k in ("finished", "interrupted", "failed", "pending", "unreadable")}
    lines = [f"# Sweep {Path(out).name}", "",
             f"{spec.describe()}.", f"Seeds {', '.join(map(str, spec.seeds))}; scales {', '.join(f'{s:g}' for s in spec.scales)}; "
             f"algorithms {', '.join(spec.algos)}.", "",
             "Trials: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n) + ".", "",
             "## Waypoint error at the last noiseless evaluation (mm)", "",
             "Mean ± sample std over the finished seeds of each trial's mean error at the waypoints it reached "
             "(a seed that reached none is left out). *Complete* counts seeds whose last evaluation ran both "
             "trajectories for all 1000 steps; a mean over incomplete episodes covers only their first waypoints. "
             "The paper's ± is the std over the 25 waypoints of its one policy.", "",
             "| algo | scale | finished | complete | sinusoidal | paper sinusoidal | linear | paper linear |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for g in groups:
        paper = ev.PAPER_ERRORS_MM.get(g["scale"], {})
        cells = [g["algo"], f"{g['scale']:g}", f"{g['finished']}/{g['trials']}", f"{g['completed']}/{g['finished']}"]
        for sel in SELECTORS:
            cells.append(_pm(g[f"{sel}_waypoint_mm"]))
            cells.append(f"{paper[sel][0]:.3f} ± {paper[sel][1]:.3f}" if sel in paper else "—")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Learning", "",
              "Returns of the last noiseless evaluation, and when both noiseless episodes first passed the threshold "
              "(mean ± std over the seeds that reached it).", "",
              "| algo | scale | sinusoidal return | linear return | threshold reached | env steps to threshold | training s to threshold |",
              "|---|---:|---:|---:|---:|---:|---:|"]
    for g in groups:
        lines.append(f"| {g['algo']} | {g['scale']:g} | {_pm(g['sinusoidal_return'], 1)} | {_pm(g['linear_return'], 1)} | "
                     f"{g['threshold']}/{g['finished']} | {_pm(g['threshold_env_steps'], 0)} | {_pm(g['threshold_wall_s'], 1)} |")
    bad = [r for r in rows if r["status"] in ("failed", "unreadable")]
    if bad:
        lines += ["", "## Failed trials", ""]
        lines += [f"- `{r['trial']}`: {r['error'] or r['status']} (`{TRIALS}/{r['trial']}/{ERROR_FILE}`)" for r in bad]
    others = [r for r in rows if r["status"] in ("interrupted", "pending")]
    if others:
        lines += ["", f"{len(others)} trial(s) not finished: {', '.join(r['trial'] for r in others)}; re-run the sweep to finish them."]
    lines += ["", f"Per trial: `{SWEEP_CSV}`. Plots: `{CURVES_PNG}`, `{SCALE_PNG}`.", ""]
    return "\n".join(lines)


def _curve(evals, key, grid):
    """A trial's evaluation series held from each evaluation to the next, on `grid` (nan before its first)."""
    x = np.array([_float(e["env_steps"]) for e in evals])
    y = np.array([_float(e[key]) for e in evals])
    idx = np.searchsorted(x, grid, side="right") - 1
    return np.where(idx >= 0, y[np.clip(idx, 0, None)], np.nan)


def curve_bands(rows, spec, key):
    """Per (algo, scale): (label, grid, mean, std) over the non-failed seeds' evaluations."""
    bands = []
    for a in spec.algos:
        for s in spec.scales:
            members = [r for r in rows if r["algo"] == a and float(r["scale"]) == s and r["status"] != "failed" and r["_evaluations"]]
            if not members:
                continue
            grid = np.unique(np.concatenate([[_float(e["env_steps"]) for e in r["_evaluations"]] for r in members]))
            ys = np.array([_curve(r["_evaluations"], key, grid) for r in members])
            with warnings.catch_warnings():  # grid points where fewer than two seeds have a value
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(ys, axis=0)
                std = np.nanstd(ys, axis=0, ddof=1) if len(members) > 1 else np.zeros_like(mean)
            bands.append((f"{a}, scale {s:g} ({len(members)} seeds)", grid, mean, np.nan_to_num(std)))
    return bands


def _png(fig, path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())


def plot_learning_curves(rows, spec, path) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 7), dpi=110, layout="constrained")
    fig.suptitle("Noiseless evaluations during training: mean over seeds, band ± 1 std")
    axes = fig.subplots(2, 2, squeeze=False)
    for j, sel in enumerate(SELECTORS):
        for i, (key, ylabel) in enumerate(((f"{sel}_return", "return"), (f"{sel}_waypoint_mm", "waypoint error (mm)"))):
            ax = axes[i, j]
            for k, (label, x, m, s) in enumerate(curve_bands(rows, spec, key)):
                ax.step(x, m, where="post", color=f"C{k}", label=label)
                ax.fill_between(x, m - s, m + s, step="post", color=f"C{k}", alpha=0.2, linewidth=0)
            ax.set_title(f"{sel}: {ylabel}", fontsize=10)
            ax.set_xlabel("env steps")
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
    return _png(fig, path)


def plot_error_vs_scale(rows, spec, path) -> Path:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), dpi=110, layout="constrained")
    fig.suptitle("Waypoint error at the last evaluation against finger scale (mean ± std over seeds)")
    axes = fig.subplots(1, 2, squeeze=False)[0]
    groups = group_stats(rows, spec)
    for ax, sel in zip(axes, SELECTORS):
        for k, a in enumerate(spec.algos):
            gs = [g for g in groups if g["algo"] == a and g[f"{sel}_waypoint_mm"][2] > 0]
            fin = [r for r in rows if r["algo"] == a and r["status"] == "finished"]
            ax.plot([float(r["scale"]) for r in fin], [_float(r[f"{sel}_waypoint_mm"]) for r in fin], "o", color=f"C{k}",
                    alpha=0.35, markersize=4)
            if gs:
                ax.errorbar([g["scale"] for g in gs], [g[f"{sel}_waypoint_mm"][0] for g in gs],
                            yerr=[np.nan_to_num(g[f"{sel}_waypoint_mm"][1]) for g in gs], color=f"C{k}", marker="s", capsize=3, label=a)
        paper = sorted(ev.PAPER_ERRORS_MM.items())
        ax.errorbar([s for s, _ in paper], [p[sel][0] for _, p in paper], yerr=[p[sel][1] for _, p in paper], color="k",
                    marker="D", linestyle="--", capsize=3, alpha=0.6, label="paper (± over waypoints)")
        ax.set_title(sel, fontsize=10)
        ax.set_xlabel("finger scale")
        ax.set_ylabel("waypoint error (mm)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return _png(fig, path)


def aggregate(out) -> tuple[list[dict], list[Path]]:
    """Read every trial directory of the sweep in `out` and write sweep.csv, summary.md and the
    plots. Returns the sweep.csv rows (each with its '_evaluations') and the paths written."""
    out = Path(out)
    spec = load_spec(out)
    rows = [trial_record(t) for t in spec.trials(out)]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=SWEEP_FIELDS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    paths = [atomic_write_text(out / SWEEP_CSV, buf.getvalue()), atomic_write_text(out / SUMMARY, summary_markdown(spec, out, rows)),
             plot_learning_curves(rows, spec, out / CURVES_PNG), plot_error_vs_scale(rows, spec, out / SCALE_PNG)]
    return rows, paths


def report(outcome: SweepOutcome) -> str:
    counts = {}
    for r in outcome.rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    lines = [f"{len(outcome.rows)} trials: " + ", ".join(f"{n} {k}" for k, n in counts.items())]
    for r in outcome.failed:
        lines.append(f"  failed {r['trial']}: {r['error']}")
    if outcome.interrupted:
        lines.append("interrupted: re-run the same command to resume")
    lines += [f"wrote {p}" for p in outcome.paths]
    return "\n".join(lines)

