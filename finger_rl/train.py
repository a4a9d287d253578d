"""The training loop of Algorithm 1, with checkpoints that resume bit-identically.

    for each iteration:                                 # Algorithm 1
        for selector in (sinusoidal, linear):          #   one noisy episode each
            reset the finger to rest; reset the OU noise
            for each 1 ms step (up to 1000):
                a = mu(s) + OU noise, clipped to [-1, 1]
                step the env; store (s, a, r, s', failure) in the replay buffer
                one critic update and one actor update on a minibatch (6 failures + 26 others)
                soft-update both targets with tau
                end the episode if a joint left its range
            if the noisy return passed -650: evaluate now
        every 50 iterations: evaluate both selectors without noise
        stop when both noiseless episodes complete 1000 steps above -650

The loop is a state machine whose whole state (networks, targets, optimisers, buffer, noise,
RNGs, counters, the env mid-episode) goes into the checkpoint, so stopping anywhere and
resuming gives the same numbers as never stopping. Budgets (--max-steps, --max-minutes) are
totals over all resumes.
"""

from __future__ import annotations

import csv
import json
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from finger_rl import evaluate as ev
from finger_rl import trajectory as tr
from finger_rl.agents.ddpg import DDPG, OUNoise, ReplayBuffer
from finger_rl.config import TrainConfig, config_from_dict
from finger_rl.controllers import ComputedTorqueController
from finger_rl.env import TORQUE_SCALE, FingerTrajectoryEnv
from finger_rl.errors import CheckpointError
from finger_rl.io import atomic_torch_save, atomic_write_text, check_writable_dir

START_STEPS, START_REPEATS = 10, 50
CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
EPISODE_LOG = "episodes.csv"
EVAL_LOG = "evaluations.csv"
EPISODE_FIELDS = ["env_steps", "iteration", "selector", "return", "steps", "failure", "wall_s"]
EVAL_FIELDS = ["env_steps", "iteration", "wall_s", "sinusoidal_return", "linear_return", "sinusoidal_steps", "linear_steps",
               "sinusoidal_waypoint_mm", "linear_waypoint_mm", "passed"]


@dataclass
class LoopState:
    """Where the loop is; saved whole in every checkpoint."""

    iteration: int = 0
    selector_index: int = 0
    in_episode: bool = False
    episode_return: float = 0.0
    env_steps: int = 0
    episodes: int = 0
    elapsed_s: float = 0.0
    demo_steps: int = 0
    eval_pending: bool = False
    evaluated_at_start: bool = False
    done: bool = False
    stop_reason: str = ""
    best_error_mm: float = float("inf")
    threshold_wall_s: float | None = None
    threshold_env_steps: int | None = None
    last_eval: dict = field(default_factory=dict)
    log_rows: dict = field(default_factory=lambda: {EPISODE_LOG: 0, EVAL_LOG: 0})


def config_toml(config: TrainConfig) -> str:
    """The config as TOML that load_config reads back (flat fields and the deviations table)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(v)

    d = config.to_dict()
    deviations = d.pop("deviations")
    lines = [f"preset = {json.dumps(config.name)}"] + [f"{k} = {value(v)}" for k, v in d.items()]
    lines += ["", "[deviations]"] + [f"{k} = {json.dumps(v)}" for k, v in deviations.items()]
    return "\n".join(lines) + "\n"


class Trainer:
    def __init__(self, config: TrainConfig, run_dir, resume: bool = False):
        self.run_dir = check_writable_dir(run_dir)
        self.config = config.validate()
        c = self.config
        torch.set_num_threads(c.torch_threads)
        torch.manual_seed(c.seed)
        self.rng = np.random.default_rng(c.seed)
        self.agent = DDPG(c)
        self.buffer = ReplayBuffer(c.buffer_size, c.failure_cap)
        self.noise = OUNoise(self.rng, c.ou_theta, c.ou_sigma, c.ou_dt)
        self.env = FingerTrajectoryEnv(selector=c.selectors[0], scale=c.scale, inertia=c.inertia)
        self.state = LoopState()
        self.obs = None
        self.demos = None  # (obs, action) arrays
        self._stop_signal = None
        if resume:
            self._load_checkpoint()
        else:
            if (self.run_dir / CHECKPOINT).exists():
                raise CheckpointError(f"{self.run_dir} already holds a run; use --resume to continue it or choose another --out")
            atomic_write_text(self.run_dir / "config.toml", config_toml(c))
            for name, fields in ((EPISODE_LOG, EPISODE_FIELDS), (EVAL_LOG, EVAL_FIELDS)):
                atomic_write_text(self.run_dir / name, ",".join(fields) + "\n")
        self.tb = _tensorboard(self.run_dir)

    # -- checkpoints ------------------------------------------------------------------------------
    def checkpoint_dict(self):
        q, v = self.env.get_state()
        return {
            "format": "finger_rl/checkpoint-v1",
            "config": self.config.to_dict(),
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "demos": self.demos,
            "noise": self.noise.x.copy(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "loop": vars(self.state).copy(),
            "env": {"q": q, "v": v, "k": self.env.step_count, "selector": self.env.selector, "obs": self.obs},
        }

    def save_checkpoint(self):
        atomic_torch_save(self.run_dir / CHECKPOINT, self.checkpoint_dict())

    def _load_checkpoint(self):
        ckpt = load_checkpoint(self.run_dir / CHECKPOINT)
        saved = config_from_dict({**ckpt["config"], "preset": ckpt["config"]["name"]}, where=str(self.run_dir / CHECKPOINT))
        if saved.to_dict() != self.config.to_dict():
            self.config = saved  # a resumed run keeps the config it started with
            self.__init__(saved, self.run_dir, resume=True)
            return
        self.agent.load_state_dict(ckpt["agent"])
        self.buffer.load_state_dict(ckpt["buffer"])
        self.demos = ckpt["demos"]
        self.noise.x = np.array(ckpt["noise"])
        self.rng.bit_generator.state = ckpt["rng"]
        torch.set_rng_state(ckpt["torch_rng"])
        self.state = LoopState(**ckpt["loop"])
        env = ckpt["env"]
        self.env.reset(options={"selector": env["selector"]})
        self.env.set_state(env["q"], env["v"])
        self.env._k = int(env["k"])
        self.obs = None if env["obs"] is None else np.array(env["obs"])
        for name, rows in self.state.log_rows.items():  # drop log rows written after this checkpoint
            path = self.run_dir / name
            lines = path.read_text().splitlines(keepends=True) if path.exists() else []
            atomic_write_text(path, "".join(lines[: rows + 1]))

    # -- logging -----------------------------------------------------------------------------------
    def _log(self, name, fields, row):
        with open(self.run_dir / name, "a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=fields).writerow(row)
        self.state.log_rows[name] += 1

    # -- demonstrations ----------------------------------------------------------------------------
    def _collect_demos(self):
        """Computed-torque episodes on each training selector; the recorded label is the clean
        controller action, the executed one carries DART noise."""
        c = self.config
        obs_rows, act_rows = [], []
        env = FingerTrajectoryEnv(selector=c.selectors[0], scale=c.scale, inertia=c.inertia)
        for sel in c.selectors:
            for ep in range(c.bc_episodes):
                # torque limits inside the actor's reach (tanh never reaches its bounds)
                ctrl = ComputedTorqueController(sel, c.scale, inertia=c.inertia, torque_limit=0.9 * TORQUE_SCALE * np.asarray(c.action_scale))
                obs, _ = env.reset(options={"selector": sel})
                noise_level = c.bc_noise * ep / max(1, c.bc_episodes - 1)  # from clean to noisiest
                for k in range(tr.EPISODE_STEPS):
                    label = np.clip(ctrl(obs), -np.asarray(c.action_scale), np.asarray(c.action_scale))
                    # The start lies on the lower edge of every range: there the action must be
                    # nearly exact, or a joint dips below its range at step 1. Those few states
                    # are repeated so the clone fits them tightly.
                    repeats = START_REPEATS if k < START_STEPS else 1
                    obs_rows += [obs] * repeats
                    act_rows += [label] * repeats
                    executed = np.clip(label + noise_level * self.rng.standard_normal(3) * np.asarray(c.action_scale), -1, 1)
                    obs, _, terminated, truncated, _ = env.step(executed)
                    self.state.demo_steps += 1
                    if terminated or truncated:
                        break
        self.demos = (np.array(obs_rows), np.array(act_rows))

    # -- evaluation --------------------------------------------------------------------------------
    def evaluate(self):
        c = self.config
        res = {}
        for sel in ("sinusoidal", "linear"):
            ro = ev.rollout(self.agent.act, sel, c.scale, inertia=c.inertia)
            err = ev.waypoint_errors_mm(ro)
            res[sel] = {"return": ro["ret"], "steps": ro["steps"], "completed": ro["steps"] == tr.EPISODE_STEPS and not ro["failure"],
                        "waypoint_mm": float(err.mean()) if err.size else float("nan")}
        passed = all(r["completed"] and r["return"] > c.reward_threshold for r in res.values())
        s = self.state
        s.last_eval = res
        self._log(EVAL_LOG, EVAL_FIELDS, {
            "env_steps": s.env_steps, "iteration": s.iteration, "wall_s": round(s.elapsed_s, 3),
            "sinusoidal_return": res["sinusoidal"]["return"], "linear_return": res["linear"]["return"],
            "sinusoidal_steps": res["sinusoidal"]["steps"], "linear_steps": res["linear"]["steps"],
            "sinusoidal_waypoint_mm": res["sinusoidal"]["waypoint_mm"], "linear_waypoint_mm": res["linear"]["waypoint_mm"],
            "passed": passed})
        if self.tb:
            for sel, r in res.items():
                self.tb.add_scalar(f"eval/{sel}_return", r["return"], s.env_steps)
                self.tb.add_scalar(f"eval/{sel}_waypoint_mm", r["waypoint_mm"], s.env_steps)
        both_complete = all(r["completed"] for r in res.values())
        error = max(r["waypoint_mm"] for r in res.values()) if both_complete else float("inf")
        if error < s.best_error_mm:
            s.best_error_mm = error
            atomic_torch_save(self.run_dir / BEST, {
                "format": "finger_rl/policy-v1", "actor": self.agent.actor.state_dict(), "config": c.to_dict(),
                "evaluation": res, "env_steps": s.env_steps, "wall_s": s.elapsed_s})
        if passed and s.threshold_wall_s is None:
            s.threshold_wall_s, s.threshold_env_steps = s.elapsed_s, s.env_steps
        if passed and c.stop_at_threshold:
            s.done, s.stop_reason = True, "threshold"
        self.save_checkpoint()
        return res, passed

    # -- the loop ----------------------------------------------------------------------------------
    def _handle_signal(self, signum, frame):
        self._stop_signal = signal.Signals(signum).name

    def run(self, max_steps: int | None = None, max_minutes: float | None = None, progress: bool = True):
        c, s = self.config, self.state
        if s.done:
            return s
        handlers = {sig: signal.signal(sig, self._handle_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        bar = _progress(progress, max_steps, s.env_steps)
        t0 = time.perf_counter() - s.elapsed_s
        try:
            if c.bc_updates and self.demos is None:
                self._collect_demos()
                demo_obs, demo_act = self.demos
                self.agent.behaviour_clone(demo_obs, demo_act, self.rng, c.bc_updates, c.bc_batch_size, c.bc_lr)
                s.elapsed_s = time.perf_counter() - t0
                self.save_checkpoint()
            if not s.evaluated_at_start and c.bc_updates:
                s.evaluated_at_start = True
                self.evaluate()
            while not s.done:
                s.elapsed_s = time.perf_counter() - t0
                if self._stop_signal:
                    s.stop_reason = f"signal {self._stop_signal}"
                    break
                if max_steps is not None and s.env_steps >= max_steps:
                    s.stop_reason = "max_steps"
                    break
                if max_minutes is not None and s.elapsed_s >= 60 * max_minutes:
                    s.stop_reason = "max_minutes"
                    break
                if s.eval_pending:
                    s.eval_pending = False
                    self.evaluate()
                    _update_bar(bar, s)
                    continue
                self._env_step()
                if bar is not None:
                    bar.update(1)
                    if s.env_steps % 200 == 0:
                        _update_bar(bar, s)
            s.elapsed_s = time.perf_counter() - t0
            self.save_checkpoint()
        finally:
            for sig, h in handlers.items():
                signal.signal(sig, h)
            if bar is not None:
                bar.close()
            if self.tb:
                self.tb.flush()
        return s

    def _env_step(self):
        c, s, env = self.config, self.state, self.env
        if not s.in_episode:
            sel = c.selectors[s.selector_index]
            self.obs, _ = env.reset(options={"selector": sel})
            self.noise.reset()
            s.in_episode, s.episode_return = True, 0.0
        action = np.clip(self.agent.act(self.obs) + self.noise(), -1.0, 1.0)
        next_obs, reward, terminated, truncated, info = env.step(action)
        self.buffer.add(self.obs, action, reward, next_obs, bool(info["failure"]))
        self.obs = next_obs
        s.env_steps += 1
        s.episode_return += reward
        if len(self.buffer) >= c.batch_size:
            for _ in range(c.updates_per_step):
                batch = self.buffer.sample(self.rng, c.batch_size, c.failure_fraction)
                demo = None
                if c.bc_weight > 0 and self.demos is not None:
                    idx = self.rng.integers(0, len(self.demos[0]), c.batch_size)
                    demo = (self.demos[0][idx], self.demos[1][idx])
                self.agent.update(batch, demo)
        if terminated or truncated:
            self._end_episode(info)

    def _end_episode(self, info):
        c, s = self.config, self.state
        sel = c.selectors[s.selector_index]
        self._log(EPISODE_LOG, EPISODE_FIELDS, {"env_steps": s.env_steps, "iteration": s.iteration, "selector": sel,
                                                "return": round(s.episode_return, 6), "steps": self.env.step_count,
                                                "failure": bool(info["failure"]), "wall_s": round(s.elapsed_s, 3)})
        if self.tb:
            self.tb.add_scalar(f"train/{sel}_return", s.episode_return, s.env_steps)
        s.episodes += 1
        s.in_episode = False
        if s.episode_return > c.reward_threshold and not info["failure"]:
            s.eval_pending = True  # a noisy episode passed the threshold
        s.selector_index += 1
        if s.selector_index == len(c.selectors):
            s.selector_index = 0
            s.iteration += 1
            if s.iteration % c.eval_every_iterations == 0:
                s.eval_pending = True


def load_checkpoint(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many types for a truncated or foreign file
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    if not isinstance(ckpt, dict) or not str(ckpt.get("format", "")).startswith("finger_rl/"):
        raise CheckpointError(f"{path} is not a finger_rl checkpoint")
    return ckpt


def _tensorboard(run_dir):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:
        return None
    try:
        return SummaryWriter(str(Path(run_dir) / "tensorboard"))
    except Exception:
        return None


def _progress(enabled, total, initial):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, mininterval=1.0)


def _update_bar(bar, s: LoopState):
    if bar is None:
        return
    ev_ = s.last_eval or {}
    post = {"it": s.iteration}
    if ev_:
        post["ret"] = "/".join(f"{ev_[k]['return']:.0f}" for k in ("sinusoidal", "linear"))
        post["mm"] = "/".join(f"{ev_[k]['waypoint_mm']:.2f}" for k in ("sinusoidal", "linear"))
    bar.set_postfix(post, refresh=False)

