"""Trainer: one run's parts (agent, buffer, noise, vector env, run directory, evaluator) and its
whole-checkpoint state. Trainer(config, run_dir) starts a run, Trainer.resume(run_dir) continues
one, trainer.run() trains (training/loop.py reads top to bottom)."""

from __future__ import annotations

import numpy as np
import torch

from finger_rl.agents import make_agent
from finger_rl.agents.buffer import ReplayBuffer
from finger_rl.agents.networks import OBS_DIM, network_input
from finger_rl.agents.noise import OUNoise
from finger_rl.errors import CheckpointError, FingerRLError
from finger_rl.io import atomic_safe_save
from finger_rl.learn import loop
from finger_rl.learn.config import TrainConfig, config_from_dict
from finger_rl.learn.evaluator import Evaluator
from finger_rl.learn.pretrain import clone_plan
from finger_rl.learn.rundir import RunDir
from finger_rl.learn.state import (
    BEST,
    CHECKPOINT,
    CHECKPOINT_FORMAT,
    LoopState,
    env_state,
    load_checkpoint,
    run_dir_checkpoint,
)
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv


class Trainer(loop.Stepping):
    def __init__(self, config: TrainConfig, run_dir, _checkpoint: dict | None = None):
        self.config = c = config.validate()
        self.rundir = RunDir(run_dir, c)
        self.run_dir = self.rundir.path
        torch.set_num_threads(c.torch_threads)
        torch.manual_seed(c.seed)
        self.rng = np.random.default_rng(c.seed)
        self.agent = make_agent(c)
        self.buffer = ReplayBuffer(c.buffer_size, c.failure_cap, obs_dim=OBS_DIM + int(c.observe_scale))
        self.noise = OUNoise(self.rng, c.ou.theta, c.ou.sigma, c.ou.dt, size=(c.num_envs, 3))
        self.env = FingerTrajectoryVectorEnv(
            c.num_envs, selectors=c.selectors[0], scales=c.scale, threads=1, **c.env_kwargs()
        )
        self.evaluator = Evaluator(c, self.rundir)
        self.state = LoopState.start(c.num_envs, len(c.selectors), c.scale)
        self.obs = None
        self.demos = None  # (inputs, labels) arrays of the demonstrations
        if _checkpoint is not None:
            try:
                self._restore(_checkpoint)
            except (KeyError, TypeError, ValueError, RuntimeError, FingerRLError) as exc:
                raise CheckpointError(
                    f"{self.run_dir / CHECKPOINT} is damaged or from another version "
                    f"({type(exc).__name__}: {str(exc)[:120]})"
                ) from None
        else:
            if (self.run_dir / CHECKPOINT).exists():
                raise CheckpointError(
                    f"{self.run_dir} already holds a run; use --resume to continue it or choose another --out"
                )
            self.state.log_rows = self.rundir.start()
            self.save_checkpoint()  # the start: a run stopped during pretraining resumes from here
        self.rundir.open_tensorboard()

    # -- helpers the loop and pretraining share ----------------------------------------------------
    def network_input(self, obs, scales):
        return network_input(obs, scales, self.config.observe_scale)

    def draw_scale(self) -> float:
        """The finger scale of the next episode: fixed, or uniform over config.scale_range."""
        c = self.config
        if not c.scale_range:
            return c.scale
        lo, hi = c.scale_range
        return float(self.rng.uniform(lo, hi))

    def evaluate(self):
        res = self.evaluator.evaluate(self.state, self.agent)
        self.save_checkpoint()
        return res

    def run(
        self,
        max_steps: int | None = None,
        max_minutes: float | None = None,
        progress: bool = True,
        caught: list | None = None,
    ) -> LoopState:
        return loop.run(self, max_steps, max_minutes, progress, caught)

    # -- checkpoints -------------------------------------------------------------------------------
    def checkpoint_dict(self) -> dict:
        q, v = self.env.get_state()
        return {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_dict(),
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "demos": self.demos,
            "noise": self.noise.x.copy(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "loop": vars(self.state).copy(),
            "env": {
                "q": q,
                "v": v,
                "obs": self.obs,
                "k": self.env.step_counts,
                "selector": self.env.selectors,
                "scale": self.env.scales,
            },
        }

    def save_checkpoint(self):
        self.write_checkpoint(self.checkpoint_dict())

    def write_checkpoint(self, ckpt: dict):
        atomic_safe_save(self.run_dir / CHECKPOINT, ckpt)

    @classmethod
    def resume(cls, run_dir, say=None) -> Trainer:
        """Continue the run in run_dir from its checkpoint, with the config it started with.
        config.toml must still say the same (RunDir.check_config)."""
        path = run_dir_checkpoint(run_dir)
        ckpt = load_checkpoint(path)
        if "config" not in ckpt:
            raise CheckpointError(f"{path} holds no config")
        config = config_from_dict(ckpt["config"], where=str(path))
        RunDir(run_dir, config).check_config(say)
        return cls(config, run_dir, _checkpoint=ckpt)

    def _restore(self, ckpt):
        c = self.config
        self.agent.load_state_dict(ckpt["agent"])
        self.buffer.load_state_dict(ckpt["buffer"])
        self.demos = None if ckpt["demos"] is None else tuple(np.asarray(x) for x in ckpt["demos"])
        self.noise.x = np.array(ckpt["noise"], float).reshape(c.num_envs, 3)
        self.rng.bit_generator.state = ckpt["rng"]
        torch.set_rng_state(ckpt["torch_rng"])
        self.state = LoopState.from_dict(ckpt["loop"])
        env = env_state(ckpt, c.num_envs)
        self.env.reset(options={"selector": env["selectors"], "scale": list(env["scales"])})
        self.env.set_state(env["q"], env["v"], step_count=env["k"])
        self.obs = env["obs"]
        self.rundir.truncate_logs(self.state.log_rows)  # drop log rows written after this checkpoint

    def summary(self) -> str:
        s, c = self.state, self.config
        lines = [
            f"stopped: {s.stop_reason or 'not started'} after {s.env_steps} "
            f"env steps, {s.iteration} iterations, {s.elapsed_s:.1f} s"
        ]
        if s.bc_selected_update is not None:
            plan = clone_plan(c)
            lines.append(
                "clone kept (bc.select_every): the one after "
                f"{s.bc_selected_update} of {sum(plan)} cloning updates"
                + (f" (the first {plan[0]} before DAgger)" if len(plan) > 1 else "")
            )
        if s.threshold_wall_s is not None:
            lines.append(
                f"threshold ({c.reward_threshold:g}, every noiseless "
                f"episode) reached at {s.threshold_wall_s:.1f} s, "
                f"{s.threshold_env_steps} env steps"
            )
        else:
            lines.append(f"threshold ({c.reward_threshold:g}) not reached")
        for sel, r in (s.last_eval or {}).items():
            lines.append(
                f"last evaluation {sel}: return {r['return']:.1f}, "
                f"{r['steps']} steps, waypoint error {r['waypoint_mm']:.3f} mm"
            )
        if np.isfinite(s.best_error_mm):
            lines.append(f"best policy ({BEST}): worst-trajectory waypoint error {s.best_error_mm:.3f} mm")
        lines.append(f"run directory: {self.run_dir}")
        return "\n".join(lines)
