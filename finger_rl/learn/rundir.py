"""A run directory: config.toml, the CSV logs, TensorBoard and the progress bar.

    RUN_DIR/config.toml        the config in force (training/config.py: config_toml)
    RUN_DIR/checkpoint.pt      the whole state (training/state.py)
    RUN_DIR/best.pt            the best policy so far (training/evaluator.py)
    RUN_DIR/episodes.csv       one row per training episode
    RUN_DIR/evaluations.csv    one row per noiseless evaluation, columns per evaluation selector
    RUN_DIR/clone_checks.csv   bc.select_every: one row per check of the clone
    RUN_DIR/tensorboard/       if tensorboard is installed

The checkpoint counts the rows of each log it knows; a resume drops rows written after it, so
the logs of a resumed run are those of an uninterrupted one.
"""

from __future__ import annotations

import csv
from pathlib import Path

from finger_rl.errors import CheckpointError, ConfigError, FingerRLError
from finger_rl.eval.evaluate import selector_label
from finger_rl.io import atomic_write_text, check_writable_dir
from finger_rl.learn.config import TrainConfig, config_toml, differences, load_config

CONFIG = "config.toml"
EPISODE_LOG = "episodes.csv"
EVAL_LOG = "evaluations.csv"
CLONE_LOG = "clone_checks.csv"
EPISODE_FIELDS = ["env_steps", "iteration", "selector", "scale", "return", "steps", "failure", "wall_s"]
CLONE_FIELDS = ["round", "updates", "completed", "steps", "worst_waypoint_mm", "best_so_far"]
EVAL_FIGURES = ("return", "steps", "waypoint_mm")
# fields a resumed run may find changed in config.toml: they change no number of the run
SAFE_TO_CHANGE = ()


def eval_fields(config: TrainConfig) -> list[str]:
    labels = [selector_label(s) for s in config.evaluation_selectors]
    return (
        ["env_steps", "iteration", "wall_s"]
        + [f"{s}_{fig}" for fig in EVAL_FIGURES for s in labels]
        + ["passed"]
    )


def append_row(path, fields, row):
    with open(path, "a", newline="") as fh:
        csv.DictWriter(fh, fieldnames=fields).writerow(row)


class RunDir:
    """The files of one run; log() appends a row and counts it for the checkpoint."""

    def __init__(self, path, config: TrainConfig):
        self.path = check_writable_dir(path)
        self.config = config
        self.fields = {EPISODE_LOG: EPISODE_FIELDS, EVAL_LOG: eval_fields(config), CLONE_LOG: CLONE_FIELDS}
        self.tb = None

    def start(self) -> dict:
        """A new run: config.toml and empty logs. Returns the log-row counts."""
        atomic_write_text(self.path / CONFIG, config_toml(self.config))
        for name in (EPISODE_LOG, EVAL_LOG):
            atomic_write_text(self.path / name, ",".join(self.fields[name]) + "\n")
        return {EPISODE_LOG: 0, EVAL_LOG: 0}

    def check_config(self, say=None):
        """On resume: config.toml must still describe the run. A deleted one is written again;
        a broken or edited one is refused, naming the differences."""
        path = self.path / CONFIG
        if not path.exists():
            atomic_write_text(path, config_toml(self.config))
            if say:
                say(f"note: {path} was missing; written again from the checkpoint")
            return
        try:
            on_disk = load_config(path)
        except FingerRLError as exc:
            raise CheckpointError(
                f"{path} no longer reads as a config ({exc}); restore it or delete it to have it rewritten"
            ) from None
        diffs = [d for d in differences(self.config, on_disk) if d.split(":")[0] not in SAFE_TO_CHANGE]
        if diffs:
            raise ConfigError(
                f"{path} was edited since the run started "
                f"({'; '.join(diffs)}); a resumed run keeps its config: "
                f"undo the edit, or start a new run with --config {path} --out ANOTHER_DIR"
            )

    def truncate_logs(self, rows: dict):
        """Drop log rows written after the checkpoint that knew `rows` of each."""
        for name, n in rows.items():
            path = self.path / name
            lines = path.read_text().splitlines(keepends=True) if path.exists() else []
            atomic_write_text(path, "".join(lines[: n + 1]))

    def log(self, rows: dict, name: str, row: dict):
        append_row(self.path / name, self.fields[name], row)
        rows[name] = rows.get(name, 0) + 1

    def start_clone_log(self):
        """clone_checks.csv is written whole by each pretraining (a resume redoes it)."""
        atomic_write_text(self.path / CLONE_LOG, ",".join(CLONE_FIELDS) + "\n")

    def clone_row(self, row: dict):
        append_row(self.path / CLONE_LOG, CLONE_FIELDS, row)

    def eval_row(self, state, check: dict, passed: bool) -> dict:
        row = {
            "env_steps": state.env_steps,
            "iteration": state.iteration,
            "wall_s": round(state.elapsed_s, 3),
            "passed": passed,
        }
        for sel, r in check.items():
            row.update({f"{sel}_{fig}": r[fig] for fig in EVAL_FIGURES})
        return row

    # -- TensorBoard -------------------------------------------------------------------------------
    def open_tensorboard(self):
        try:
            # an optional extra (pyproject), imported where it is used
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(Path(self.path) / "tensorboard"))
        except Exception:  # not installed, or its folder cannot be written: logs go on without it
            self.tb = None

    def scalar(self, tag, value, step):
        if self.tb:
            self.tb.add_scalar(tag, value, step)

    def close(self):
        if self.tb:
            self.tb.flush()


class Progress:
    """tqdm bars, one per stage, each in its own unit, or nothing: the demonstrations (episodes
    recorded), the cloning (updates) and RL (env steps, out of max_steps). A stage's rate and
    time left are its own, so pretraining never shows 0 env steps with hours to go."""

    def __init__(self, enabled: bool, total, initial):
        self.enabled, self.rl = enabled, (total, initial)  # the RL stage's total and start, in env steps
        self.bar = None

    def stage(self, text, total=None, unit=None):
        """Start the stage `text`: `total` `unit`s (a pretraining stage), or RL when no unit."""
        if not self.enabled:
            return
        # a heavy dependency, imported only where it is used
        from tqdm import tqdm

        self.close()
        total, initial = (total, 0) if unit is not None else self.rl
        self.bar = tqdm(
            total=total, initial=initial, unit=unit or "step", desc=text, dynamic_ncols=True, mininterval=1.0
        )

    def advance(self, n, state=None):
        if self.bar is None:
            return
        self.bar.update(n)
        if state is not None:
            self.show(state)

    def show(self, state):
        if self.bar is None:
            return
        post = {"it": state.iteration}
        if state.last_eval:
            post["ret"] = "/".join(f"{r['return']:.0f}" for r in state.last_eval.values())
            post["mm"] = "/".join(f"{r['waypoint_mm']:.2f}" for r in state.last_eval.values())
        self.bar.set_postfix(post, refresh=False)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None
