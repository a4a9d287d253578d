"""Pretraining (not in the paper): computed-torque demonstrations with DART noise, behaviour
cloning of the actor, optional clone selection and DAgger rounds.

    demos = record every (selector, noise level) episode; the controller labels each state
    clone the actor on them                         (bc.updates, checked every bc.select_every)
    for each DAgger round: the clone drives, the controller labels; clone again on all of it

Episodes run through the vector env: one finger at a time (N = 1), or with bc.batched_env all
of a round's episodes as the fingers of one env. The start lies on the lower edge of every
range, where the action must be nearly exact, so the first START_STEPS states are repeated
START_REPEATS times; the last NOISE_FADE_STEPS, where both paths settle onto the upper edges,
count bc.end_repeats times. DART noise is off for the first NOISE_FREE_STEPS and fades out over
the last NOISE_FADE_STEPS.
"""

from __future__ import annotations

import numpy as np

from finger_rl.agents.networks import network_input
from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.eval import evaluate as ev
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

START_STEPS, START_REPEATS = 10, 50
NOISE_FREE_STEPS, NOISE_FADE_STEPS = 20, 100


class Interrupted(Exception):
    """A signal or the time budget arrived during pretraining."""


def repeats(k, end_repeats) -> int:
    return (
        START_REPEATS if k < START_STEPS else end_repeats if k >= tr.EPISODE_STEPS - NOISE_FADE_STEPS else 1
    )


def ramp(k) -> float:
    return min(
        1.0, max(0.0, (k - NOISE_FREE_STEPS) / NOISE_FREE_STEPS), (tr.EPISODE_STEPS - k) / NOISE_FADE_STEPS
    )


def clone_plan(config) -> list[int]:
    """Cloning updates per round: the first clone, then each DAgger round's."""
    return [config.bc.updates] + [config.bc.updates // 2] * config.bc.dagger_rounds


class Pretraining:
    """One pretraining of `agent`; run() returns the demonstrations (obs, labels) it cloned."""

    def __init__(self, config, agent, rng, state, rundir, evaluator, draw_scale, check_stop):
        self.config, self.agent, self.rng, self.state = config, agent, rng, state
        self.rundir, self.evaluator = rundir, evaluator
        self.draw_scale, self.check_stop = draw_scale, check_stop
        self._one = None  # the one-finger env, reset per episode
        self.progress = None  # a rundir.Progress while run() runs

    def _stage(self, text, total, unit):
        if self.progress is not None:
            self.progress.stage(text, total, unit)

    def _advance(self, n):
        if self.progress is not None:
            self.progress.advance(n)

    def run(self, progress=None):
        c, b = self.config, self.config.bc
        obs_rows, act_rows = [], []

        def add(recorded):
            for o, a in recorded:
                obs_rows.extend(o)
                act_rows.extend(a)

        self.progress = progress
        stage = self._stage
        # noise from clean to noisiest over each selector's episodes
        stage("pretraining: demonstrations", len(c.selectors) * b.episodes, "episode")
        add(
            self.record(
                [
                    (sel, b.noise * ep / max(1, b.episodes - 1))
                    for sel in c.selectors
                    for ep in range(b.episodes)
                ],
                lambda x, labels: labels,
            )
        )
        best = {}  # with bc.select_every: the best clone of any round
        if b.select_every:
            self.rundir.start_clone_log()
        self.clone(np.array(obs_rows), np.array(act_rows), 0, best)
        for dagger_round in range(1, b.dagger_rounds + 1):
            stage(
                f"pretraining: DAgger round {dagger_round} demonstrations",
                len(c.selectors) * b.dagger_episodes,
                "episode",
            )
            add(
                self.record(
                    [
                        (sel, b.noise * ep / max(1, b.dagger_episodes))
                        for sel in c.selectors
                        for ep in range(b.dagger_episodes)
                    ],
                    lambda x, labels: self.agent.act(x),
                )
            )  # clean first
            self.clone(np.array(obs_rows), np.array(act_rows), dagger_round, best)
        return np.array(obs_rows), np.array(act_rows)

    # -- demonstrations ------------------------------------------------------------------------------
    def _controller(self, sel, finger_scale):
        c = self.config
        # torque limits inside the actor's reach (tanh never reaches its bounds)
        return ComputedTorqueController(
            sel,
            finger_scale,
            finger=c.finger(),
            inertia=c.inertia,
            margin=c.bc.margin,
            torque_limit=0.9 * TORQUE_SCALE * np.asarray(c.action_scale),
            damping=c.damping,
            stiffness=c.stiffness,
        )

    def record(self, episodes, drive) -> list:
        """Demonstration episodes labelled by the computed-torque controller: an (inputs, labels)
        pair of lists per (selector, noise level) in `episodes`, in order.

        `drive(inputs, labels)` gives the executed actions: the labels (demonstrations, DART noise
        added) or the actor's own (DAgger). The label is always the clean controller action at the
        state actually visited."""
        size = len(episodes) if self.config.bc.batched_env else 1
        out = []
        for start in range(0, len(episodes), size):
            out += self._record_together(episodes[start : start + size], drive)
        return out

    def _env(self, n, selectors, scales):
        c = self.config
        if n > 1:
            return FingerTrajectoryVectorEnv(
                n, selectors=selectors, scales=scales, threads=1, **c.env_kwargs()
            )
        if self._one is None:
            self._one = FingerTrajectoryVectorEnv(
                1, selectors=selectors, scales=scales, threads=1, **c.env_kwargs()
            )
        return self._one

    def _record_together(self, episodes, drive):
        c = self.config
        scale = np.asarray(c.action_scale)
        n = len(episodes)
        finger_scales = np.array([self.draw_scale() for _ in episodes])
        ctrls = [self._controller(sel, s) for (sel, _), s in zip(episodes, finger_scales, strict=True)]
        env = self._env(n, [sel for sel, _ in episodes], finger_scales)
        obs, _ = env.reset(options={"selector": [sel for sel, _ in episodes], "scale": finger_scales})
        noise = np.array([level for _, level in episodes])[:, None]
        rows = [([], []) for _ in episodes]
        alive = np.ones(n, bool)
        for k in range(tr.EPISODE_STEPS):
            self.check_stop()
            live = np.flatnonzero(alive)
            labels = np.zeros((n, 3))
            for i in live:
                labels[i] = np.clip(ctrls[i](obs[i]), -scale, scale)
            x, times = network_input(obs, finger_scales, c.observe_scale), repeats(k, c.bc.end_repeats)
            for i in live:
                rows[i][0].extend([x[i]] * times)
                rows[i][1].extend([labels[i]] * times)
            executed = np.clip(
                drive(x, labels) + ramp(k) * noise * self.rng.standard_normal((n, 3)) * scale, -1, 1
            )
            obs, _, terminated, truncated, _ = env.step(np.where(alive[:, None], executed, 0.0))
            self.state.demo_steps += live.size
            ended = alive & (terminated | truncated)
            alive &= ~ended
            self._advance(int(ended.sum()))
            if not alive.any():
                break
        self._advance(int(alive.sum()))  # episodes that ran to the last step without ending
        return rows

    # -- cloning -------------------------------------------------------------------------------------
    def clone(self, obs, actions, dagger_round, best):
        """Behaviour cloning, round `dagger_round` of clone_plan (0: the first clone). With
        bc.select_every the clone is checked every that many updates (and at the end) by the
        training evaluation, and `best` keeps the best by rank_key over every round with the
        update count it was taken at; the actor is then the best so far, which drives the next
        DAgger round and which the next round's cloning goes on from. Each check is a row of
        clone_checks.csv. The checks draw no random numbers, so the updates are those of an
        unchecked clone."""
        b = self.config.bc
        plan = clone_plan(self.config)
        done, updates = sum(plan[:dagger_round]), plan[dagger_round]

        def select(actor, k):
            key = ev.rank_key(self.evaluator.check(self.agent))
            kept = "key" not in best or key > best["key"]
            if kept:
                best.update(key=key, state={n: v.clone() for n, v in actor.state_dict().items()}, at=done + k)
            self.rundir.clone_row(
                {
                    "round": dagger_round,
                    "updates": done + k,
                    "completed": key[0],
                    "steps": key[1],
                    "worst_waypoint_mm": round(-key[2], 6),
                    "best_so_far": kept,
                }
            )

        self._stage(
            "pretraining: cloning" + (f" (DAgger round {dagger_round})" if dagger_round else ""),
            updates,
            "update",
        )
        calls = []

        def check_stop():  # behaviour_clone calls it before updates 0, 100, 200, ...
            if calls:
                self._advance(100)
            calls.append(1)
            self.check_stop()

        self.agent.behaviour_clone(
            obs,
            actions,
            self.rng,
            updates,
            b.batch_size,
            b.lr,
            check_stop,
            select if b.select_every else None,
            b.select_every,
        )
        self._advance(updates - 100 * max(0, len(calls) - 1))
        if best:
            self.agent.set_actor(best["state"])
            self.state.bc_selected_update = best["at"]
