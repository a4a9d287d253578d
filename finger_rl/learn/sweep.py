"""Sweeps: seeds x scales x algorithms, each trial an ordinary `train` run, run as Ray tasks.

    finger-rl sweep --config fast --seeds 0-4 --scales 0.9,1.0,1.1,1.25 --algos ddpg \\
        --max-steps 20000 --out sweeps/scales

    sweeps/scales/
        sweep.json               the spec: config, seeds, scales, algos, budget (a re-run must match it)
        trials/ddpg-scale0.9-s0/  one run directory per trial (config.toml, checkpoint.pt, best.pt,
        ...                       episodes.csv, evaluations.csv; error.txt when its last attempt failed)
        sweep.csv                one row per trial (sweep_report.sweep_fields)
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
cancels the queued trials at once and asks running ones to checkpoint and stop within GRACE_S
seconds (a second signal, or the end of the grace, kills them); the summary of what finished is
written and Ray is shut down (no raylet or gcs_server of the sweep outlives it). A sweep of more
than sweep_spec.MAX_TRIALS trials (1000; --max-trials raises it) is refused before Ray starts
or any folder is made. A sweep killed
outright (SIGKILL) resumes too, from each trial's last checkpoint; Ray's DashboardAgent and
RuntimeEnvAgent of the killed instance may outlive it and are safe to kill by their pids.
The command exits 0 when every trial finished, 1 when one failed, 130 when interrupted, and 2
on bad input (a different spec in --out, Ray missing, a cluster that does not answer).

Failures can be provoked without any test hook: a trial folder holding a damaged checkpoint.pt
fails on resume with a CheckpointError, as a real damaged checkpoint would (tests/learn/test_sweep.py).

This module runs the trials; finger_rl/learn/sweep_report.py reads their run directories into
sweep.csv, summary.md and the plots, and the CLI (arg_types.py) parses --seeds, --scales and
--algos. A trial's "finished" is training/state.finished, the stop rule train itself uses.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import signal
import socket
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from finger_rl.errors import CheckpointError, FingerRLError
from finger_rl.io import atomic_write_text, check_writable_dir
from finger_rl.learn import arg_types as arg
from finger_rl.learn import sweep_report
from finger_rl.learn.state import CHECKPOINT, finished
from finger_rl.learn.sweep_spec import (
    ERROR_FILE,
    MAX_TRIALS,
    SweepError,
    SweepSpec,
    Trial,
    last_line,
    save_or_check_spec,
    trial_status,
)
from finger_rl.learn.trainer import Trainer

LOCK_FILE = ".sweep.lock"
INSTALL_HINT = "pip install '.[sweep]'"
GRACE_S = 10.0  # how long a signalled sweep waits for running trials to checkpoint before killing them
POLL_S = 0.25  # how long one wait for results lasts: a signal is acted on within it


def run_trial(trial: Trial | dict) -> dict:
    """Start or resume one trial in its run directory and train it to its budget.

    Never raises for a failing trial: the traceback goes to RUN_DIR/error.txt and the result
    says 'failed'. (A KeyboardInterrupt, which is how Ray cancels a task, still propagates.)"""

    trial = trial if isinstance(trial, Trial) else Trial(**trial)
    run_dir = Path(trial.dir)
    error_path = run_dir / ERROR_FILE
    result = {
        "trial": trial.name,
        "status": "failed",
        "resumed": False,
        "stop_reason": "",
        "env_steps": 0,
        "elapsed_s": 0.0,
        "error": "",
        "host": os.uname().nodename,
        "pid": os.getpid(),
    }
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        error_path.unlink(missing_ok=True)
        config = trial.train_config()
        if (run_dir / CHECKPOINT).exists():
            trainer = Trainer.resume(run_dir)
            result["resumed"] = True
            if trainer.config.to_dict() != config.to_dict():
                raise CheckpointError(
                    f"{run_dir / CHECKPOINT} was started with another config than this sweep's trial"
                )
        else:
            trainer = Trainer(config, run_dir)
        state = trainer.run(max_steps=trial.max_steps, max_minutes=trial.max_minutes, progress=False)
    except Exception as exc:
        text = traceback.format_exc()
        try:
            atomic_write_text(error_path, text)
        except FingerRLError:
            pass
        result["error"] = f"{type(exc).__name__}: {last_line(str(exc)) or 'no message'}"
        return result
    loop = vars(state)
    result.update(
        status="finished" if finished(loop, trial.max_steps, trial.max_minutes) else "interrupted",
        stop_reason=state.stop_reason,
        env_steps=state.env_steps,
        elapsed_s=state.elapsed_s,
    )
    return result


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
        # an optional extra (pyproject), imported where it is used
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


def run_sweep(
    spec: SweepSpec,
    out,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_trial: float = 1.0,
    log=print,
) -> SweepOutcome:
    """Run (or resume) the sweep into `out` on Ray, then aggregate it. See the module doc."""
    ray = require_ray()
    if not (
        isinstance(cpus_per_trial, (int, float)) and math.isfinite(cpus_per_trial) and cpus_per_trial > 0
    ):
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
                notes.append(
                    f"  {t.name}: resumes from its checkpoint at {loop.get('env_steps', 0)} env steps "
                    f"(stopped by {loop.get('stop_reason') or 'a kill'})"
                )
        log(f"  {len(outcome.skipped)} finished already (skipped), {len(todo)} to run")
        for line in notes:
            log(line)
        if todo:
            _run_on_ray(ray, todo, outcome, address, num_cpus, cpus_per_trial, log)
        outcome.rows, outcome.paths = sweep_report.aggregate(out)
    finally:
        lock.release()
    return outcome


def _run_on_ray(ray, todo, outcome, address, num_cpus, cpus_per_trial, log):
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no phoning home from a research tool
    if address is not None:
        _check_reachable(address)
    signals, handlers = [], {}

    # a signal only asks the loop below to stop (ray.init replaces SIGTERM's handler: set again after it)
    def catch():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous = signal.signal(sig, lambda signum, frame: signals.append(signum))
            handlers.setdefault(sig, previous)

    t0 = time.perf_counter()
    catch()
    try:
        if address is None:
            ray.init(
                address="local",
                num_cpus=num_cpus or len(os.sched_getaffinity(0)),
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
            )
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        _restore(handlers)
        ray.shutdown()
        raise SweepError(
            "cannot "
            f"{'start a local Ray instance' if address is None else f'join the Ray cluster at {address}'}: "
            f"{last_line(str(exc))}"
        ) from None
    except BaseException:
        _restore(handlers)
        ray.shutdown()
        raise
    outcome.ray_init_s = time.perf_counter() - t0
    try:
        catch()
        cpus = ray.cluster_resources().get("CPU", 0)
        where = "local Ray" if address is None else f"Ray cluster {address}"
        log(
            f"  on {where}: {cpus:g} CPUs, {cpus_per_trial:g} "
            f"per trial (started in {outcome.ray_init_s:.1f} s)"
        )
        if cpus < cpus_per_trial:
            raise SweepError(f"a trial needs {cpus_per_trial:g} CPUs but the {where} has {cpus:g}")
        remote = ray.remote(run_trial).options(num_cpus=cpus_per_trial, max_retries=0)
        t_submit = time.perf_counter()
        # a signal while Ray started: nothing is submitted, and the sweep ends as interrupted
        pending = {} if signals else {remote.remote(dataclasses.asdict(t)): t for t in todo}
        outcome.interrupted = bool(signals)
        if signals:
            log(
                f"  {signal.Signals(signals[0]).name} while Ray started: "
                "no trial submitted; re-run the same command to start"
            )
        done_count, stage, deadline, cancelled = 0, "running", 0.0, 0
        while pending:
            if signals and stage == "running":
                # a cancelled running task gets SIGINT, on which Trainer.run checkpoints and
                # returns; a queued one is dropped at once (no folder: it never started)
                log(
                    f"  {signal.Signals(signals[0]).name}: asking {len(pending)} "
                    "trial(s) to checkpoint and stop, for at most "
                    f"{GRACE_S:g} s (signal again to stop them at once); re-run the same command to resume"
                )
                outcome.interrupted, stage, deadline = True, "stopping", time.monotonic() + GRACE_S
                for ref in pending:
                    ray.cancel(ref)
            elif stage == "stopping" and (len(signals) > 1 or time.monotonic() > deadline):
                stage = "killed"
                for ref in pending:
                    ray.cancel(ref, force=True)
            # every result that is ready, in one call: a stopping sweep never waits trial by trial
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=POLL_S)
            for ref in ready:
                t = pending.pop(ref)
                result = _result_of(ray, ref, t)
                outcome.results[t.name] = result
                if result["stop_reason"] == "cancelled":  # never started: one line for all of them, below
                    cancelled += 1
                    continue
                done_count += 1
                log(f"  [{done_count}/{len(todo)}] {_result_line(result, t)}")
        if cancelled:
            log(f"  {cancelled} trial(s) cancelled before they finished")
        outcome.trials_s = time.perf_counter() - t_submit
    finally:
        _restore(handlers)
        ray.shutdown()
        outcome.ray_s = time.perf_counter() - t0


def _restore(handlers):
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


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
        return {
            "trial": trial.name,
            "status": "interrupted",
            "stop_reason": "cancelled",
            "env_steps": None,
            "error": "",
        }
    except ray.exceptions.RayError as exc:  # the worker died (killed, out of memory, segfault)
        text = f"{type(exc).__name__}: {exc}"
        try:
            atomic_write_text(Path(trial.dir) / ERROR_FILE, text + "\n")
        except FingerRLError:
            pass
        return {
            "trial": trial.name,
            "status": "failed",
            "stop_reason": "",
            "env_steps": None,
            "error": last_line(text),
        }


def _result_line(r: dict, t: Trial) -> str:
    if r["status"] == "failed":
        return f"{t.name} FAILED: {r['error']} (see {Path(t.dir) / ERROR_FILE})"
    steps = "" if r.get("env_steps") is None else f", {r['env_steps']} env steps"
    took = f", {r['elapsed_s']:.1f} s of training" if r.get("elapsed_s") else ""
    return (
        f"{t.name} {r['status']}{' (resumed)' if r.get('resumed') else ''}: "
        f"{r['stop_reason'] or '-'}{steps}{took}"
    )


# -- the command line (finger-rl sweep) ------------------------------------------------------------------
def add_arguments(p) -> None:
    """`finger-rl sweep`'s flags (cli.py calls this)."""
    p.add_argument(
        "--config", default="fast", help="fast (default), paper, or a TOML file, shared by every trial"
    )
    p.add_argument(
        "--seeds", type=arg.seeds, required=True, help="seeds: a range 0-4, a list 0,2,5, or both (0-2,7)"
    )
    p.add_argument(
        "--scales",
        type=arg.scales,
        default=None,
        help="finger scales, comma-separated, e.g. 0.9,1.0,1.1,1.25 (default: the config's)",
    )
    p.add_argument(
        "--algos",
        type=arg.algos,
        default=None,
        help="algorithms, comma-separated, e.g. ddpg,td3,sac (default: the config's, ddpg)",
    )
    budget = p.add_mutually_exclusive_group()
    budget.add_argument(
        "--minutes",
        "--max-minutes",
        dest="max_minutes",
        type=arg.minutes,
        default=None,
        help="wall-time budget of each trial in minutes, in total over all resumes",
    )
    budget.add_argument(
        "--max-steps",
        type=arg.count,
        default=None,
        help="env-step budget of each trial, in total over all resumes",
    )
    p.add_argument(
        "--address",
        default=None,
        help="join the Ray cluster at ADDR (HOST:PORT or auto); "
        "default: start a Ray instance of its own on this machine",
    )
    p.add_argument(
        "--num-cpus",
        type=arg.positive_count,
        default=None,
        help="CPUs of the local Ray instance (default: this machine's cores)",
    )
    p.add_argument(
        "--cpus-per-trial", type=arg.positive_number, default=1.0, help="CPUs each trial reserves (default 1)"
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="sweep folder, e.g. sweeps/NAME; re-run the same command to resume",
    )
    p.add_argument(
        "--max-trials",
        type=arg.positive_count,
        default=MAX_TRIALS,
        help="refuse a sweep of more trials (algos x scales x "
        f"seeds) than this before starting (default {MAX_TRIALS})",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    """Seeds x scales x algorithms as train runs on Ray, resumable, then sweep.csv, summary.md and plots."""
    require_ray()  # before anything is written: without Ray, say how to install it
    spec = SweepSpec.build(
        args.config,
        args.seeds,
        args.scales,
        args.algos,
        args.max_steps,
        args.max_minutes,
        max_trials=args.max_trials,
    )
    outcome = run_sweep(
        spec,
        args.out,
        address=args.address,
        num_cpus=args.num_cpus,
        cpus_per_trial=args.cpus_per_trial,
        log=lambda line: print(line, flush=True),
    )
    print(sweep_report.report(outcome), flush=True)
    if outcome.interrupted:
        return 130
    return 1 if outcome.failed else 0
