"""The whole-checkpoint state of a run and the stop rule (which finger_rl.learn.sweep reuses).

A checkpoint holds everything the loop needs to continue as if it had never stopped: config,
agent (networks, targets, optimisers), buffer, demonstrations, OU noise, every RNG, the loop
counters (LoopState) and the vector env mid-episode. It is written by io.atomic_safe_save and
read back without executing code (io.load_safe).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from finger_rl.errors import CheckpointError
from finger_rl.io import atomic_safe_save, load_safe
from finger_rl.learn.config import config_from_dict

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
CHECKPOINT_FORMAT = "finger_rl/checkpoint-v2"  # v2: nested config, every run on the vector env
POLICY_FORMAT = "finger_rl/policy-v2"
OLD_CHECKPOINT_FORMATS = ("finger_rl/checkpoint-v1",)
OLD_POLICY_FORMATS = ("finger_rl/policy-v1",)
FINGER_FIELDS = ("in_episode", "selector_index", "episode_return", "episode_scale")


@dataclass
class LoopState:
    """Where the loop is; saved whole in every checkpoint. `fingers` holds, per finger of the
    vector env, whether it is in an episode, its selector index, return and scale so far."""

    iteration: int = 0
    env_steps: int = 0
    episodes: int = 0
    elapsed_s: float = 0.0
    demo_steps: int = 0
    eval_pending: bool = False
    evaluated_at_start: bool = False
    done: bool = False
    stop_reason: str = ""
    best_error_mm: float = float("inf")  # of the best policy, when it completes every episode
    best_key: list | None = None
    threshold_wall_s: float | None = None
    threshold_env_steps: int | None = None
    last_eval: dict = field(default_factory=dict)
    log_rows: dict = field(default_factory=dict)
    bc_selected_update: int | None = None  # bc.select_every: after how many updates the kept clone was taken
    fingers: dict = field(default_factory=dict)

    @classmethod
    def start(cls, num_envs: int, n_selectors: int, scale: float) -> LoopState:
        """Finger i starts on selector i mod len(selectors), so every trajectory runs at once."""
        return cls(
            fingers={
                "in_episode": [False] * num_envs,
                "selector_index": [i % n_selectors for i in range(num_envs)],
                "episode_return": [0.0] * num_envs,
                "episode_scale": [float(scale)] * num_envs,
            }
        )

    @classmethod
    def from_dict(cls, loop: dict) -> LoopState:
        """A saved loop state; one from a single-env checkpoint (checkpoint-v1 with num_envs 1)
        has its finger's fields at the top level and becomes a one-finger state."""
        loop = dict(loop)
        single = {k: loop.pop(k) for k in FINGER_FIELDS if k in loop}
        loop.pop("selector_index", None)
        if not loop.get("fingers"):
            loop["fingers"] = {k: [single[k]] for k in FINGER_FIELDS}
        return cls(**loop)


def budget_stop(env_steps: int, elapsed_s: float, max_steps=None, max_minutes=None) -> str:
    """'max_steps' or 'max_minutes' once that budget (a total over all resumes) is used up, else ''."""
    if max_steps is not None and env_steps >= max_steps:
        return "max_steps"
    if max_minutes is not None and elapsed_s >= 60 * max_minutes:
        return "max_minutes"
    return ""


def finished(loop: dict, max_steps=None, max_minutes=None) -> bool:
    """Whether a run in this (saved) loop state is over: the threshold or another final stop
    ended it, or a budget is used up. Trainer.run and the sweep's resume both decide by it."""
    return bool(loop.get("done")) or bool(
        budget_stop(loop.get("env_steps", 0), loop.get("elapsed_s", 0.0), max_steps, max_minutes)
    )


def read_file(path) -> dict:
    """A finger_rl checkpoint or policy file as a dict, or a one-line CheckpointError."""
    return checked_format(load_safe(path), path)


def checked_format(data, path) -> dict:
    """The contents of a loaded file if they are a finger_rl checkpoint or policy, else a one-line
    CheckpointError."""
    formats = (CHECKPOINT_FORMAT, POLICY_FORMAT) + OLD_CHECKPOINT_FORMATS + OLD_POLICY_FORMATS
    if not isinstance(data, dict) or data.get("format") not in formats:
        raise CheckpointError(f"{path} is not a finger_rl checkpoint or policy file")
    return data


def is_policy_file(data: dict) -> bool:
    return data["format"] in (POLICY_FORMAT,) + OLD_POLICY_FORMATS


def load_checkpoint(path) -> dict:
    """A training checkpoint as a dict, or a one-line CheckpointError."""
    data = read_file(path)
    if is_policy_file(data):
        raise CheckpointError(f"{path} is a policy file, not a training checkpoint")
    return data


def env_state(ckpt: dict, num_envs: int) -> dict:
    """The saved env of a checkpoint as vector-env arrays (q, v (N, 3), step counts, a list of N
    selectors, scales, obs (N, obs_dim) or None); a v1 single-env one becomes a one-finger state."""
    env = ckpt["env"]
    q, v = np.asarray(env["q"], float).reshape(num_envs, 3), np.asarray(env["v"], float).reshape(num_envs, 3)
    k = np.asarray(env["k"], np.int64).reshape(num_envs)
    # (N, 2) weights, a list of (2,) weights and (1000, 2) streams, or v1's one (2,)
    selectors = env["selector"]
    if not isinstance(selectors, list):
        selectors = np.asarray(selectors, float).reshape(num_envs, 2)
    selectors = [np.asarray(w, float) for w in selectors]
    scales = env.get("scale")
    if scales is None:  # v1's single env kept no scale: its episode's
        scales = ckpt["loop"].get("episode_scale", 1.0)
    scales = np.asarray(scales, float).reshape(num_envs)
    obs = None if env["obs"] is None else np.asarray(env["obs"], float).reshape(num_envs, -1)
    return {"q": q, "v": v, "k": k, "selectors": selectors, "scales": scales, "obs": obs}


def run_dir_checkpoint(run_dir) -> Path:
    path = Path(run_dir) / CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"nothing to resume: no {CHECKPOINT} in {run_dir}")
    return path


def convert_file(source, out) -> str:
    """Rewrite a checkpoint or policy file of an earlier finger_rl in today's layout: the config
    as nested tables, numpy arrays as tensors (so plain torch.load(weights_only=True) reads it),
    policy-v1 as policy-v2. Checkpoints keep their format name: resume reads both."""

    data = read_file(source)
    before = data["format"]
    data["config"] = config_from_dict(data["config"], where=str(source)).to_dict()
    if is_policy_file(data):
        data["format"] = POLICY_FORMAT
    atomic_safe_save(out, data)
    return f"wrote {out} ({data['format']}, from {before} {source})"
