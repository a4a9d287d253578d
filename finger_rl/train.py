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

Three variants run through the batched env (FingerTrajectoryVectorEnv, pin.abaInParallel), all
off by default: bc_batched_env records the demonstrations side by side, eval_scales checks both
trajectories at several finger scales at once (the threshold and best.pt then hold for the
worst of them), and num_envs > 1 runs that many fingers' RL episodes side by side
(Trainer._vector_step says where that departs from the loop above).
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
from finger_rl import policy as policy_io
from finger_rl import trajectory as tr
from finger_rl.agents import make_agent
from finger_rl.agents.ddpg import OUNoise, ReplayBuffer
from finger_rl.config import TrainConfig, config_from_dict
from finger_rl.controllers import ComputedTorqueController
from finger_rl.env import TORQUE_SCALE, FingerTrajectoryEnv, FingerTrajectoryVectorEnv
from finger_rl.errors import CheckpointError, FingerRLError
from finger_rl.io import atomic_torch_save, atomic_write_text, check_writable_dir

START_STEPS, START_REPEATS = 10, 50
NOISE_FREE_STEPS, NOISE_FADE_STEPS = 20, 100
CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"
EPISODE_LOG = "episodes.csv"
EVAL_LOG = "evaluations.csv"
EPISODE_FIELDS = ["env_steps", "iteration", "selector", "scale", "return", "steps", "failure", "wall_s"]
CLONE_LOG = "clone_checks.csv"  # bc_select_every: one row per check of the clone
CLONE_FIELDS = ["round", "updates", "completed", "steps", "worst_waypoint_mm", "best_so_far"]
EVAL_FIELDS = ["env_steps", "iteration", "wall_s", "sinusoidal_return", "linear_return", "sinusoidal_steps", "linear_steps",
               "sinusoidal_waypoint_mm", "linear_waypoint_mm", "passed"]


class _Interrupted(Exception):
    """A signal arrived during pretraining."""


@dataclass
class LoopState:
    """Where the loop is; saved whole in every checkpoint."""

    iteration: int = 0
    selector_index: int = 0
    in_episode: bool = False
    episode_return: float = 0.0
    episode_scale: float = 1.0
    env_steps: int = 0
    episodes: int = 0
    elapsed_s: float = 0.0
    demo_steps: int = 0
    eval_pending: bool = False
    evaluated_at_start: bool = False
    done: bool = False
    stop_reason: str = ""
    best_error_mm: float = float("inf")  # of the best policy, when it completes both episodes
    best_key: list | None = None
    threshold_wall_s: float | None = None
    threshold_env_steps: int | None = None
    last_eval: dict = field(default_factory=dict)
    log_rows: dict = field(default_factory=lambda: {EPISODE_LOG: 0, EVAL_LOG: 0})
    bc_selected_update: int | None = None  # bc_select_every: after how many updates the kept clone was taken
    fingers: dict = field(default_factory=dict)  # num_envs > 1: per-finger in_episode, selector_index, episode_return, episode_scale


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
    """Trainer(config, run_dir) starts a run; Trainer.resume(run_dir) continues one."""

    def __init__(self, config: TrainConfig, run_dir, _checkpoint: dict | None = None):
        self.run_dir = check_writable_dir(run_dir)
        self.config = config.validate()
        c = self.config
        torch.set_num_threads(c.torch_threads)
        torch.manual_seed(c.seed)
        self.rng = np.random.default_rng(c.seed)
        self.agent = make_agent(c)
        self.buffer = ReplayBuffer(c.buffer_size, c.failure_cap, obs_dim=8 + int(c.observe_scale))
        self.vector = c.num_envs > 1  # RL episodes through the batched env, several fingers at once
        self.noise = OUNoise(self.rng, c.ou_theta, c.ou_sigma, c.ou_dt, size=(c.num_envs, 3) if self.vector else 3)
        if self.vector:
            self.env = FingerTrajectoryVectorEnv(c.num_envs, selectors=c.selectors[0], scales=c.scale, threads=1, **c.env_kwargs())
        else:
            self.env = FingerTrajectoryEnv(selector=c.selectors[0], scale=c.scale, **c.env_kwargs())
        self.state = LoopState()
        if self.vector:  # finger i starts on selector i mod len(selectors), so every trajectory runs at once
            n = c.num_envs
            self.state.fingers = {"in_episode": [False] * n, "selector_index": [i % len(c.selectors) for i in range(n)],
                                  "episode_return": [0.0] * n, "episode_scale": [c.scale] * n}
        self.obs = None
        self.demos = None  # (obs, action) arrays
        self._stop_signal = None
        if _checkpoint is not None:
            try:
                self._restore(_checkpoint)
            except (KeyError, TypeError, ValueError, RuntimeError, FingerRLError) as exc:
                raise CheckpointError(f"{self.run_dir / CHECKPOINT} is damaged or from another version ({type(exc).__name__}: {str(exc)[:120]})") from None
        else:
            if (self.run_dir / CHECKPOINT).exists():
                raise CheckpointError(f"{self.run_dir} already holds a run; use --resume to continue it or choose another --out")
            atomic_write_text(self.run_dir / "config.toml", config_toml(c))
            for name, fields in ((EPISODE_LOG, EPISODE_FIELDS), (EVAL_LOG, EVAL_FIELDS)):
                atomic_write_text(self.run_dir / name, ",".join(fields) + "\n")
            self.save_checkpoint()  # the start: a run stopped during pretraining resumes from here
        self.tb = _tensorboard(self.run_dir)

    # -- checkpoints ------------------------------------------------------------------------------
    def checkpoint_dict(self):
        q, v = self.env.get_state()
        return {
            "format": policy_io.CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "demos": self.demos,
            "noise": self.noise.x.copy(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "loop": vars(self.state).copy(),
            "env": {"q": q, "v": v, "obs": self.obs, **({"k": self.env.step_counts, "selector": self.env.selectors, "scale": self.env.scales}
                                                          if self.vector else {"k": self.env.step_count, "selector": self.env.selector})},
        }

    def save_checkpoint(self):
        atomic_torch_save(self.run_dir / CHECKPOINT, self.checkpoint_dict())

    @classmethod
    def resume(cls, run_dir) -> "Trainer":
        """Continue the run in run_dir from its checkpoint, with the config it started with."""
        path = Path(run_dir) / CHECKPOINT
        if not path.is_file():
            raise CheckpointError(f"nothing to resume: no {CHECKPOINT} in {run_dir}")
        ckpt = load_checkpoint(path)
        try:
            config = config_from_dict({**ckpt["config"], "preset": ckpt["config"]["name"]}, where=str(path))
        except KeyError:
            raise CheckpointError(f"{path} holds no config") from None
        return cls(config, run_dir, _checkpoint=ckpt)

    def _restore(self, ckpt):
        self.agent.load_state_dict(ckpt["agent"])
        self.buffer.load_state_dict(ckpt["buffer"])
        self.demos = ckpt["demos"]
        self.noise.x = np.array(ckpt["noise"])
        self.rng.bit_generator.state = ckpt["rng"]
        torch.set_rng_state(ckpt["torch_rng"])
        self.state = LoopState(**ckpt["loop"])
        env = ckpt["env"]
        if self.vector:
            self.env.reset(options={"selector": list(env["selector"]), "scale": list(env["scale"])})
            self.env._k = np.array(env["k"], dtype=np.int64)
        else:  # the episode's own scale (with scale_range it is not config.scale)
            self.env.reset(options={"selector": env["selector"], "scale": self.state.episode_scale})
            self.env._k = int(env["k"])
        self.env.set_state(env["q"], env["v"])
        self.obs = None if env["obs"] is None else np.array(env["obs"])
        for name, rows in self.state.log_rows.items():  # drop log rows written after this checkpoint
            path = self.run_dir / name
            lines = path.read_text().splitlines(keepends=True) if path.exists() else []
            atomic_write_text(path, "".join(lines[: rows + 1]))

    def summary(self) -> str:
        s = self.state
        lines = [f"stopped: {s.stop_reason or 'not started'} after {s.env_steps} env steps, {s.iteration} iterations, {s.elapsed_s:.1f} s"]
        if s.bc_selected_update is not None:
            plan = self._clone_plan()
            lines.append(f"clone kept (bc_select_every): the one after {s.bc_selected_update} of {sum(plan)} cloning updates"
                         + (f" (the first {plan[0]} before DAgger)" if len(plan) > 1 else ""))
        if s.threshold_wall_s is not None:
            lines.append(f"threshold ({self.config.reward_threshold:g}, both noiseless episodes) reached at {s.threshold_wall_s:.1f} s, {s.threshold_env_steps} env steps")
        else:
            lines.append(f"threshold ({self.config.reward_threshold:g}) not reached")
        for sel, r in (s.last_eval or {}).items():
            lines.append(f"last evaluation {sel}: return {r['return']:.1f}, {r['steps']} steps, waypoint error {r['waypoint_mm']:.3f} mm")
        if np.isfinite(s.best_error_mm):
            lines.append(f"best policy ({BEST}): worst-trajectory waypoint error {s.best_error_mm:.3f} mm")
        lines.append(f"run directory: {self.run_dir}")
        return "\n".join(lines)

    # -- logging -----------------------------------------------------------------------------------
    def _log(self, name, fields, row):
        _append_row(self.run_dir / name, fields, row)
        self.state.log_rows[name] += 1

    # -- demonstrations ----------------------------------------------------------------------------
    # The start lies on the lower edge of every range: there the action must be nearly exact, or a
    # joint dips below its range at step 1. Those few states are repeated so the clone fits them
    # tightly. The last 100 steps, where both paths settle onto the upper edges and a clone's
    # overshoot ends the episode, count bc_end_repeats times. DART noise is off while every joint
    # still sits by its lower edge (the first 20 ms) and fades out over the last 100 ms.
    def _repeats(self, k) -> int:
        return START_REPEATS if k < START_STEPS else self.config.bc_end_repeats if k >= tr.EPISODE_STEPS - NOISE_FADE_STEPS else 1

    @staticmethod
    def _ramp(k) -> float:
        return min(1.0, max(0.0, (k - NOISE_FREE_STEPS) / NOISE_FREE_STEPS), (tr.EPISODE_STEPS - k) / NOISE_FADE_STEPS)

    def _controller(self, sel, finger_scale):
        c = self.config
        # torque limits inside the actor's reach (tanh never reaches its bounds)
        return ComputedTorqueController(sel, finger_scale, inertia=c.inertia, margin=c.bc_margin,
                                        torque_limit=0.9 * TORQUE_SCALE * np.asarray(c.action_scale), damping=c.damping, stiffness=c.stiffness)

    def _record(self, env, episodes, drive):
        """Demonstration episodes labelled by the computed-torque controller: an (obs, labels)
        pair of lists per (selector, noise level) in `episodes`, in order.

        `drive` picks the executed actions from (network inputs, labels): the labels themselves
        (demonstrations, DART noise added) or the actor's own actions (DAgger). The label is always
        the clean controller action at the state actually visited. With bc_batched_env the
        episodes run together as the fingers of one batched env, otherwise one after another."""
        if self.config.bc_batched_env:
            return self._record_batched(episodes, drive)
        out = []
        for sel, noise_level in episodes:
            self._check_stop()
            out.append(self._demo_episode(env, sel, drive, noise_level))
        return out

    def _demo_episode(self, env, sel, drive, noise_level):
        scale = np.asarray(self.config.action_scale)
        finger_scale = self._draw_scale()
        ctrl = self._controller(sel, finger_scale)
        obs, _ = env.reset(options={"selector": sel, "scale": finger_scale})
        obs_rows, act_rows = [], []
        for k in range(tr.EPISODE_STEPS):
            label = np.clip(ctrl(obs), -scale, scale)
            x, repeats = self._input(obs, finger_scale), self._repeats(k)
            obs_rows += [x] * repeats
            act_rows += [label] * repeats
            executed = np.clip(drive(x, label) + self._ramp(k) * noise_level * self.rng.standard_normal(3) * scale, -1, 1)
            obs, _, terminated, truncated, _ = env.step(executed)
            self.state.demo_steps += 1
            if terminated or truncated:
                break
        return obs_rows, act_rows

    def _record_batched(self, episodes, drive):
        c = self.config
        scale = np.asarray(c.action_scale)
        n = len(episodes)
        finger_scales = np.array([self._draw_scale() for _ in episodes])
        ctrls = [self._controller(sel, s) for (sel, _), s in zip(episodes, finger_scales)]
        env = FingerTrajectoryVectorEnv(n, selectors=[sel for sel, _ in episodes], scales=finger_scales, threads=1, **c.env_kwargs())
        obs, _ = env.reset()
        noise = np.array([level for _, level in episodes])[:, None]
        rows = [([], []) for _ in episodes]
        alive = np.ones(n, bool)
        for k in range(tr.EPISODE_STEPS):
            self._check_stop()
            live = np.flatnonzero(alive)
            labels = np.zeros((n, 3))
            for i in live:
                labels[i] = np.clip(ctrls[i](obs[i]), -scale, scale)
            x, repeats = self._input(obs, finger_scales), self._repeats(k)
            for i in live:
                rows[i][0].extend([x[i]] * repeats)
                rows[i][1].extend([labels[i]] * repeats)
            executed = np.clip(drive(x, labels) + self._ramp(k) * noise * self.rng.standard_normal((n, 3)) * scale, -1, 1)
            obs, _, terminated, truncated, _ = env.step(np.where(alive[:, None], executed, 0.0))
            self.state.demo_steps += live.size
            alive &= ~(terminated | truncated)
            if not alive.any():
                break
        return rows

    def _input(self, obs, scale):
        """What the networks see: the paper's 8 numbers, plus the finger scale if observe_scale.
        One observation (8,) with its scale, or a batch (N, 8) with N scales."""
        if not self.config.observe_scale:
            return obs
        return np.append(obs, scale) if np.ndim(obs) == 1 else np.column_stack([obs, scale])

    def _draw_scale(self) -> float:
        """The finger scale of the next episode: fixed, or uniform over config.scale_range."""
        c = self.config
        if not c.scale_range:
            return c.scale
        lo, hi = c.scale_range
        return float(self.rng.uniform(lo, hi))

    def _check_stop(self):
        if self._stop_signal:
            raise _Interrupted

    def _pretrain(self):
        """Demonstrations (DART), behaviour cloning, then DAgger rounds: the clone drives, the
        controller labels the states the clone reaches, and the clone trains on all of it."""
        c = self.config
        # one env, reset per episode; with bc_batched_env _record builds a batched env per round
        env = None if c.bc_batched_env else FingerTrajectoryEnv(selector=c.selectors[0], scale=c.scale, **c.env_kwargs())
        obs_rows, act_rows = [], []

        def add(recorded):
            for o, a in recorded:
                obs_rows.extend(o)
                act_rows.extend(a)

        # noise from clean to noisiest over each selector's episodes
        add(self._record(env, [(sel, c.bc_noise * ep / max(1, c.bc_episodes - 1)) for sel in c.selectors for ep in range(c.bc_episodes)],
                         lambda x, label: label))
        best = {}  # with bc_select_every: the best clone of any round
        if c.bc_select_every:  # written whole by each pretraining (a resume redoes it from the start)
            atomic_write_text(self.run_dir / CLONE_LOG, ",".join(CLONE_FIELDS) + "\n")
        self._clone(np.array(obs_rows), np.array(act_rows), 0, best)
        for dagger_round in range(1, c.bc_dagger_rounds + 1):
            add(self._record(env, [(sel, c.bc_noise * ep / max(1, c.bc_dagger_episodes)) for sel in c.selectors for ep in range(c.bc_dagger_episodes)],
                             lambda x, label: self.agent.act(x)))  # clean first
            self._clone(np.array(obs_rows), np.array(act_rows), dagger_round, best)
        self.demos = (np.array(obs_rows), np.array(act_rows))

    def _clone_plan(self) -> list[int]:
        """Cloning updates per round: the first clone, then each DAgger round's."""
        c = self.config
        return [c.bc_updates] + [c.bc_updates // 2] * c.bc_dagger_rounds

    def _clone(self, obs, actions, dagger_round, best):
        """Behaviour cloning, round `dagger_round` of _clone_plan (0: the first clone). With
        bc_select_every the clone is checked every that many updates (and at the end) by the
        noiseless evaluation training uses, and `best` keeps the best by rank_key over every
        round, with the update count (over all rounds) it was taken at; the actor is then the best
        so far, which drives the next DAgger round and which the next round's cloning goes on from.
        Each check is a row of clone_checks.csv. The checks draw no random numbers, so the updates
        are those of an unchecked clone."""
        c = self.config
        plan = self._clone_plan()
        done, updates = sum(plan[:dagger_round]), plan[dagger_round]

        def select(actor, k):
            key = ev.rank_key(self._noiseless_check())
            kept = "key" not in best or key > best["key"]
            if kept:
                best.update(key=key, state={n: v.clone() for n, v in actor.state_dict().items()}, at=done + k)
            _append_row(self.run_dir / CLONE_LOG, CLONE_FIELDS, {
                "round": dagger_round, "updates": done + k, "completed": key[0], "steps": key[1],
                "worst_waypoint_mm": round(-key[2], 6), "best_so_far": kept})

        self.agent.behaviour_clone(obs, actions, self.rng, updates, c.bc_batch_size, c.bc_lr, self._check_stop,
                                   select if c.bc_select_every else None, c.bc_select_every)
        if best:
            self.agent.actor.load_state_dict(best["state"])
            self.agent.actor_target.load_state_dict(best["state"])
            self.state.bc_selected_update = best["at"]

    # -- evaluation --------------------------------------------------------------------------------
    def _noiseless_check(self):
        """The actor's noiseless episodes: at config.scale, or at every eval_scales scale at once
        through the batched env."""
        c = self.config
        if c.eval_scales:
            return ev.batched_check(lambda obs, scales: self.agent.act(self._input(obs, scales)), c.eval_scales, **c.env_kwargs())
        return ev.noiseless_check(lambda obs: self.agent.act(self._input(obs, c.scale)), c.scale, **c.env_kwargs())

    def evaluate(self):
        c = self.config
        res = self._noiseless_check()
        passed = ev.passes(res, c.reward_threshold)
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
        key = ev.rank_key(res)
        if s.best_key is None or key > s.best_key:
            s.best_key = key
            s.best_error_mm = max(r["waypoint_mm"] for r in res.values()) if all(r["completed"] for r in res.values()) else float("inf")
            atomic_torch_save(self.run_dir / BEST, {
                "format": policy_io.POLICY_FORMAT, "actor": self.agent.actor.state_dict(), "config": c.to_dict(),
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
                if bar is not None:
                    bar.set_description("pretraining (demos + cloning)", refresh=True)
                try:
                    self._pretrain()
                except _Interrupted:  # nothing saved: resuming starts pretraining afresh, identically
                    s.stop_reason = f"signal {self._stop_signal} during pretraining"
                    return s
                s.elapsed_s = time.perf_counter() - t0
                self.save_checkpoint()
            if not s.evaluated_at_start and c.bc_updates:
                s.evaluated_at_start = True
                self.evaluate()
            if bar is not None:
                bar.set_description("training", refresh=False)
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
                self._vector_step() if self.vector else self._env_step()
                if bar is not None:
                    bar.update(c.num_envs)
                    if s.env_steps % 200 < c.num_envs:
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
            s.episode_scale = self._draw_scale()
            self.obs, _ = env.reset(options={"selector": sel, "scale": s.episode_scale})
            self.noise.reset()
            s.in_episode, s.episode_return = True, 0.0
        # OU noise in the actor's output units: per joint, times action_scale (1 in the paper)
        x = self._input(self.obs, s.episode_scale)
        action = self.agent.explore(x, self.noise() * np.asarray(c.action_scale))
        next_obs, reward, terminated, truncated, info = env.step(action)
        stored = self._stored_reward(reward, info["failure"], env.step_count)
        self.buffer.add(x, action, stored, self._input(next_obs, s.episode_scale), bool(info["failure"]))
        self.obs = next_obs
        s.env_steps += 1
        s.episode_return += reward
        self._learn(c.updates_per_step)
        if terminated or truncated:
            self._end_episode(c.selectors[s.selector_index], s.episode_scale, s.episode_return, env.step_count, bool(info["failure"]))
            s.in_episode = False
            s.selector_index = (s.selector_index + 1) % len(c.selectors)

    def _vector_step(self):
        """One step of num_envs fingers through the batched env. Each finger runs its own episodes
        (its own selector sequence, drawn scale and OU noise), as _env_step runs one; its
        transitions enter the one buffer, with updates_per_step updates for each.

        Two things read differently from Algorithm 1 here: an iteration is any len(selectors)
        finished episodes (fingers end at different times, so not always one per selector), and
        env_steps grows by num_envs per call, so --max-steps may be overshot by num_envs - 1."""
        c, s, env, f = self.config, self.state, self.env, self.state.fingers
        n = c.num_envs
        starting = [i for i in range(n) if not f["in_episode"][i]]
        if starting:
            for i in starting:
                f["episode_scale"][i] = self._draw_scale()
                f["in_episode"][i], f["episode_return"][i] = True, 0.0
                self.noise.x[i] = 0.0
            self.obs, _ = env.reset(options={"reset_mask": np.isin(np.arange(n), starting), "scale": f["episode_scale"],
                                             "selector": [c.selectors[j] for j in f["selector_index"]]})
        scales = np.array(f["episode_scale"])
        x = self._input(self.obs, scales)
        actions = self.agent.explore(x, self.noise() * np.asarray(c.action_scale))
        next_obs, reward, terminated, truncated, info = env.step(actions)
        next_x = self._input(next_obs, scales)
        steps = env.step_counts
        for i in range(n):
            failure = bool(info["failure"][i])
            self.buffer.add(x[i], actions[i], self._stored_reward(reward[i], failure, steps[i]), next_x[i], failure)
            f["episode_return"][i] += float(reward[i])
        self.obs = next_obs
        s.env_steps += n
        self._learn(n * c.updates_per_step)
        for i in np.flatnonzero(terminated | truncated):
            self._end_episode(c.selectors[f["selector_index"][i]], f["episode_scale"][i], f["episode_return"][i], int(steps[i]),
                              bool(info["failure"][i]))
            f["in_episode"][i] = False
            f["selector_index"][i] = (f["selector_index"][i] + 1) % len(c.selectors)

    def _stored_reward(self, reward, failure, step_count):
        """The reward the buffer keeps: the env's, plus with steps_left the cost of a failure."""
        c = self.config
        if failure and c.failure_penalty == "steps_left":
            # masked targets drop the future, so charge it here: the worst in-range reward (-5)
            # for every step the failure cut off, discounted. Leaving the range then never pays.
            left = tr.EPISODE_STEPS - step_count
            return reward - 5.0 * (1.0 - c.gamma**left) / (1.0 - c.gamma)
        return reward

    def _learn(self, updates):
        c, s = self.config, self.state
        if len(self.buffer) >= c.batch_size:
            for _ in range(updates):
                batch = self.buffer.sample(self.rng, c.batch_size, c.failure_fraction)
                demo = None
                if c.bc_weight > 0 and self.demos is not None:
                    idx = self.rng.integers(0, len(self.demos[0]), c.batch_size)
                    demo = (self.demos[0][idx], self.demos[1][idx])
                self.agent.update(batch, demo, update_actor=s.env_steps > c.critic_warmup)

    def _end_episode(self, sel, scale, ret, steps, failure):
        c, s = self.config, self.state
        self._log(EPISODE_LOG, EPISODE_FIELDS, {"env_steps": s.env_steps, "iteration": s.iteration, "selector": sel, "scale": round(scale, 6),
                                                "return": round(ret, 6), "steps": steps, "failure": failure, "wall_s": round(s.elapsed_s, 3)})
        if self.tb:
            self.tb.add_scalar(f"train/{sel}_return", ret, s.env_steps)
        s.episodes += 1
        if ret > c.reward_threshold and not failure:
            s.eval_pending = True  # a noisy episode passed the threshold
        if s.episodes % len(c.selectors) == 0:  # an iteration: one episode per selector (with num_envs > 1, any len(selectors) episodes)
            s.iteration += 1
            if s.iteration % c.eval_every_iterations == 0:
                s.eval_pending = True


def _append_row(path, fields, row):
    with open(path, "a", newline="") as fh:
        csv.DictWriter(fh, fieldnames=fields).writerow(row)


def load_checkpoint(path) -> dict:
    """A training checkpoint as a dict, or a one-line CheckpointError."""
    ckpt = policy_io.read(path)
    if ckpt["format"] != policy_io.CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is a policy file, not a training checkpoint")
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

