"""The noiseless evaluation of Algorithm 1: it owns the threshold, the stop and best.pt.

Every evaluation rolls out each evaluation selector (config.evaluation_selectors) at config.scale,
or at every eval_scales scale, as the fingers of one vector env (evaluate.batched_check); each
selector's entry is its worst over the scales. It passes when every episode completes above
reward_threshold (evaluate.passes); best.pt keeps the policy that ranks best (evaluate.rank_key).
"""

from __future__ import annotations

import math

from finger_rl.agents.networks import network_input
from finger_rl.eval import evaluate as ev
from finger_rl.eval.evaluate import selector_label
from finger_rl.io import atomic_safe_save
from finger_rl.learn.rundir import EVAL_LOG, RunDir
from finger_rl.learn.state import BEST, POLICY_FORMAT, LoopState


class Evaluator:
    def __init__(self, config, rundir: RunDir):
        self.config = config
        self.rundir = rundir
        self.scales = tuple(config.eval_scales) or (config.scale,)
        self.selectors = {selector_label(s): s for s in config.evaluation_selectors}

    def check(self, agent) -> dict:
        """{selector label: {return, steps, completed, waypoint_mm[, by_scale]}} of the actor's
        noiseless episodes. Draws no random numbers."""
        c = self.config
        res = ev.batched_check(
            lambda obs, scales: agent.act(network_input(obs, scales, c.observe_scale)),
            self.scales,
            selectors=tuple(self.selectors.values()),
            **c.env_kwargs(),
        )
        return {label: res[label] for label in self.selectors}

    def evaluate(self, state: LoopState, agent) -> tuple[dict, bool]:
        """Check, log, keep best.pt, and mark the threshold and the stop in `state`."""
        c = self.config
        res = self.check(agent)
        passed = ev.passes(res, c.reward_threshold)
        state.last_eval = res
        self.rundir.log(state.log_rows, EVAL_LOG, self.rundir.eval_row(state, res, passed))
        for sel, r in res.items():
            self.rundir.scalar(f"eval/{sel}_return", r["return"], state.env_steps)
            self.rundir.scalar(f"eval/{sel}_waypoint_mm", r["waypoint_mm"], state.env_steps)
        key = ev.rank_key(res)
        if state.best_key is None or key > state.best_key:
            state.best_key = key
            state.best_error_mm = (
                max(r["waypoint_mm"] for r in res.values())
                if all(r["completed"] for r in res.values())
                else math.inf
            )
            atomic_safe_save(
                self.rundir.path / BEST,
                {
                    "format": POLICY_FORMAT,
                    "actor": agent.actor.state_dict(),
                    "config": c.to_dict(),
                    "evaluation": res,
                    "env_steps": state.env_steps,
                    "wall_s": state.elapsed_s,
                },
            )
        if passed and state.threshold_wall_s is None:
            state.threshold_wall_s, state.threshold_env_steps = state.elapsed_s, state.env_steps
        if passed and c.stop_at_threshold:
            state.done, state.stop_reason = True, "threshold"
        return res, passed
