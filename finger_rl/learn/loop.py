"""The training loop of Algorithm 1 (run(), top to bottom), with checkpoints that resume
bit-identically.

    for each iteration:                                 # Algorithm 1
        for selector in config.selectors:              #   one noisy episode each
            reset the finger to rest; reset the OU noise
            for each 1 ms step (up to 1000):
                a = mu(s) + OU noise, clipped to [-1, 1]
                step the env; store (s, a, r, s', failure) in the replay buffer
                one critic update and one actor update on a minibatch (6 failures + 26 others)
                soft-update both targets with tau
                end the episode if a joint left its range
            if the noisy return passed -650: evaluate now
        every 50 iterations: evaluate every selector without noise
        stop when every noiseless episode completes 1000 steps above -650

Every run steps a FingerTrajectoryVectorEnv of config.num_envs fingers; N = 1 is Algorithm 1's
one finger at a time. With N > 1 each finger runs its own episodes (own selector sequence,
drawn scale and OU noise) into the one buffer, with updates_per_step updates per transition
(per env_steps_per_update transitions, counted over all fingers: the update-to-data ratio);
an iteration is then any len(selectors) finished episodes, and --max-steps may be overshot by
N - 1. Budgets (--max-steps, --max-minutes) are totals over all resumes, and the minutes count
pretraining too.
"""

from __future__ import annotations

import contextlib
import signal
import time

import numpy as np

from finger_rl.eval.evaluate import selector_label
from finger_rl.learn.pretrain import Interrupted, Pretraining
from finger_rl.learn.rundir import EPISODE_LOG, Progress
from finger_rl.learn.state import CHECKPOINT, LoopState, budget_stop, load_checkpoint
from finger_rl.tasks import trajectory as tr


@contextlib.contextmanager
def stop_signals(caught=None):
    """SIGINT and SIGTERM append their name to `caught` (a new list, or one an outer
    stop_signals already collects into) instead of stopping the process."""
    caught = [] if caught is None else caught
    handlers = {
        sig: signal.signal(sig, lambda signum, frame: caught.append(signal.Signals(signum).name))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield caught
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)


def run(t, max_steps=None, max_minutes=None, progress=True, caught=None) -> LoopState:
    """Train `t` (a Trainer) until the threshold, a budget or a signal stops it; checkpoint and
    return the loop state. `caught`: the signals an outer stop_signals has already caught."""
    c, s = t.config, t.state
    if s.done:
        return s
    t0 = time.perf_counter() - s.elapsed_s
    bar = Progress(progress, max_steps, s.env_steps)
    with stop_signals(caught) as caught:

        def stop_now(steps=True) -> str:  # pretraining counts the minutes, not env steps (it takes none)
            s.elapsed_s = time.perf_counter() - t0
            return (f"signal {caught[0]}" if caught else "") or budget_stop(
                s.env_steps, s.elapsed_s, max_steps if steps else None, max_minutes
            )

        try:
            if c.bc.updates and t.demos is None:
                try:
                    t.pretrain(stop_now, bar)
                except Interrupted:  # the start checkpoint stays; resuming redoes pretraining identically
                    t.stopped_in_pretraining(stop_now(steps=False) + " during pretraining")
                    return s
                stop_now()
                t.save_checkpoint()
            if c.bc.updates and not s.evaluated_at_start:
                s.evaluated_at_start = True
                t.evaluate()
            bar.stage("RL")
            while not s.done:
                s.stop_reason = stop_now()
                if s.stop_reason:
                    break
                if s.eval_pending:
                    s.eval_pending = False
                    t.evaluate()
                    bar.show(s)
                    continue
                t.step()
                bar.advance(c.num_envs, s if s.env_steps % 200 < c.num_envs else None)
            stop_now()
            t.save_checkpoint()
        finally:
            bar.close()
            t.rundir.close()
    return s


def stored_reward(config, reward, failure, step_count):
    """The reward the buffer keeps: the env's, plus with steps_left the cost of a failure."""
    if failure and config.failure_penalty == "steps_left":
        # masked targets drop the future, so charge it here: the worst in-range reward (-5)
        # for every step the failure cut off, discounted. Leaving the range then never pays.
        left = tr.EPISODE_STEPS - step_count
        return reward - 5.0 * (1.0 - config.gamma**left) / (1.0 - config.gamma)
    return reward


def updates_due(env_steps, n, config) -> int:
    """Updates owed after the n transitions that brought the run to env_steps: updates_per_step
    for every env_steps_per_update-th transition, counted from the run's start, so the count
    needs no state of its own and a resume keeps it (n * updates_per_step when it is 1)."""
    k = config.env_steps_per_update
    return (env_steps // k - (env_steps - n) // k) * config.updates_per_step


class Stepping:
    """The RL step of the N fingers, mixed into Trainer: start episodes, act, step, store, learn."""

    def step(self):
        c, s, env, f = self.config, self.state, self.env, self.state.fingers
        n = c.num_envs
        starting = [i for i in range(n) if not f["in_episode"][i]]
        if starting:
            for i in starting:
                f["episode_scale"][i] = self.draw_scale()
                f["in_episode"][i], f["episode_return"][i] = True, 0.0
                self.noise.reset(i)
            self.obs, _ = env.reset(
                options={
                    "reset_mask": np.isin(np.arange(n), starting),
                    "scale": f["episode_scale"],
                    "selector": [c.selectors[j] for j in f["selector_index"]],
                }
            )
        x = self.network_input(self.obs, np.array(f["episode_scale"]))
        # OU noise in the actor's output units (drawn for every algo)
        noise = self.noise() * np.asarray(c.action_scale)
        actions = self.agent.explore(x, noise if self.agent.ACTION_NOISE else None)
        next_obs, reward, terminated, truncated, info = env.step(actions)
        next_x = self.network_input(next_obs, np.array(f["episode_scale"]))
        steps = env.step_counts
        for i in range(n):
            failure = bool(info["failure"][i])
            self.buffer.add(
                x[i], actions[i], stored_reward(c, float(reward[i]), failure, steps[i]), next_x[i], failure
            )
            f["episode_return"][i] += float(reward[i])
        self.obs = next_obs
        s.env_steps += n
        self.learn(updates_due(s.env_steps, n, c))
        for i in np.flatnonzero(terminated | truncated):
            self.end_episode(i, int(steps[i]), bool(info["failure"][i]))

    def learn(self, updates):
        c, s = self.config, self.state
        if len(self.buffer) < c.batch_size:
            return
        for _ in range(updates):
            batch = self.buffer.sample(self.rng, c.batch_size, c.failure_fraction)
            demo = None
            if c.bc.weight > 0 and self.demos is not None:
                idx = self.rng.integers(0, len(self.demos[0]), c.batch_size)
                demo = (self.demos[0][idx], self.demos[1][idx])
            self.agent.update(batch, demo, update_actor=s.env_steps > c.critic_warmup)

    def end_episode(self, i, steps, failure):
        c, s, f = self.config, self.state, self.state.fingers
        sel, ret = selector_label(c.selectors[f["selector_index"][i]]), f["episode_return"][i]
        self.rundir.log(
            s.log_rows,
            EPISODE_LOG,
            {
                "env_steps": s.env_steps,
                "iteration": s.iteration,
                "selector": sel,
                "scale": round(f["episode_scale"][i], 6),
                "return": round(ret, 6),
                "steps": steps,
                "failure": failure,
                "wall_s": round(s.elapsed_s, 3),
            },
        )
        self.rundir.scalar(f"train/{sel}_return", ret, s.env_steps)
        f["in_episode"][i] = False
        f["selector_index"][i] = (f["selector_index"][i] + 1) % len(c.selectors)
        s.episodes += 1
        if ret > c.reward_threshold and not failure:
            s.eval_pending = True  # a noisy episode passed the threshold
        if s.episodes % len(c.selectors) == 0:  # an iteration: len(selectors) episodes
            s.iteration += 1
            if s.iteration % c.eval_every_iterations == 0:
                s.eval_pending = True

    def pretrain(self, stop_now, bar):
        def check_stop():
            if stop_now(steps=False):
                raise Interrupted

        self.demos = Pretraining(
            self.config,
            self.agent,
            self.rng,
            self.state,
            self.rundir,
            self.evaluator,
            self.draw_scale,
            check_stop,
        ).run(bar)

    def stopped_in_pretraining(self, reason):
        """Record the stop and the time spent in the start checkpoint, which stays otherwise as
        it was (its RNGs and networks are those pretraining starts from)."""
        path = self.rundir.path / CHECKPOINT
        ckpt = load_checkpoint(path)
        ckpt["loop"].update(stop_reason=reason, elapsed_s=self.state.elapsed_s)
        self.state.stop_reason = reason
        self.write_checkpoint(ckpt)
