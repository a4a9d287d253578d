"""How soon standard libraries learn the learnable variant, beside the project's own TD3.

    python scripts/bench/learnable_sb3.py probe                      # random and zero actions
    python scripts/bench/learnable_sb3.py train --algo sac --minutes 30
    python scripts/bench/learnable_sb3.py train --algo td3 --minutes 30
    python scripts/bench/learnable_sb3.py train --algo own-td3 --minutes 30
    python scripts/bench/learnable_sb3.py table                      # the side-by-side table

`train` runs SB3's SAC or TD3 with SB3's defaults (--zoo: with the settings of the shipped
configs/rl_zoo3/<algo>.yml), or the project's own TD3 agent
(finger_rl.agents.td3 on the paper's networks, settings in OWN_TD3), on
finger_rl/FingerTrajectoryLearnable-v1, alternating the paper's two paths by episode as the
paper's Algorithm 1 does. Every --eval-steps env steps (and before the first) it runs the
deterministic policy once on each path, noiseless, and logs the steps completed and the mean
waypoint error (mm, SPEC §8). The clocks (wall and process CPU) count training only, not the
evaluations. It stops at the first evaluation after training started where both paths complete
with a mean error <= --pass-mm, or at --minutes; the untrained policy's check is reported beside
it (the servo's zero action already tracks the path, so an untrained net near 0 may pass).
Each run writes results/learnable/<algo>.txt (the machine, the CPU load and the date are in it)
with the log; `table` prints and writes results/learnable/table.txt.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import signal
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import finger_rl
from finger_rl.eval import evaluate as ev
from finger_rl.tasks import trajectory as tr

HERE = Path(__file__).resolve().parents[2]
RESULTS = HERE / "results" / "learnable"
ALGOS = ("sac", "td3", "own-td3")
RUNS = ("sac", "td3", "sac-zoo", "td3-zoo", "own-td3")  # the results files `table` reads


def machine() -> str:
    cpu = next(
        (
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        ),
        platform.processor(),
    )
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"# machine: {cpu}, {os.cpu_count()} cores; load average (1, 5, 15 min) {load}; {date}"


def episode(policy, selector, seed=0, **env_kwargs):
    """One episode on the variant: (steps, completed, mean waypoint error in mm over those reached,
    return)."""
    env = gym.make(finger_rl.LEARNABLE_ENV_ID, selector=selector, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    tips, steps, ret = [], 0, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        steps, ret = steps + 1, ret + reward
        tips.append(info["fingertip"])
        if terminated or truncated:
            break
    reached = tr.WAYPOINT_STEPS[tr.WAYPOINT_STEPS <= steps]
    desired = tr.desired_fingertip(selector, reached * tr.CONTROL_DT, env.unwrapped.dynamics.lengths)
    err = np.linalg.norm(np.array(tips)[reached - 1] - desired, axis=1) * 1e3
    mean = float(err.mean()) if err.size else float("nan")
    return steps, bool(steps == tr.EPISODE_STEPS and not terminated), mean, ret


def check(policy) -> dict:
    """The noiseless check: {path: (steps, completed, mean waypoint mm)} on the paper's two paths."""
    return {sel: episode(policy, sel) for sel in ev.PAPER_SELECTORS}


def probe(episodes=10):
    lines = [machine(), f"# {episodes} episodes per path from the variant's start, seeds 0-{episodes - 1}"]
    for sel in ev.PAPER_SELECTORS:
        rng = np.random.default_rng(0)
        runs = [episode(lambda obs, rng=rng: rng.uniform(-1, 1, 3), sel, seed=s) for s in range(episodes)]
        lengths = [r[0] for r in runs]
        lines.append(
            f"uniform random actions, {sel}: median {statistics.median(lengths):g} steps "
            f"(min {min(lengths)}), {sum(r[1] for r in runs)}/{episodes} complete, "
            f"mean waypoint error {np.mean([r[2] for r in runs]):.2f} mm"
        )
        for value in (0.0, 0.05, 0.1, -0.05, 1.0):  # an untrained net's bias, and saturation
            steps, done, mm, ret = episode(lambda obs, value=value: np.full(3, value), sel)
            waypoint = episode(lambda obs, value=value: np.full(3, value), sel, tracking="waypoint")[3]
            lines.append(
                f"constant action {value:g}, {sel}: {steps} steps, "
                f"{'complete' if done else 'FAILED'}, mean waypoint error {mm:.3f} mm, "
                f'return {ret:.1f} (tracking="waypoint": {waypoint:.1f})'
            )
    write("probe", lines)


def write(name, lines):
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.txt").write_text("\n".join(lines) + "\n")
    print("\n".join(lines), flush=True)


class Alternate(gym.Wrapper):
    """Each reset takes the next of the paper's paths, as the paper's Algorithm 1 alternates them."""

    def __init__(self, env):
        super().__init__(env)
        self.episodes = 0

    def reset(self, *, seed=None, options=None):
        options = {"selector": ev.PAPER_SELECTORS[self.episodes % 2], **(options or {})}
        self.episodes += 1
        return self.env.reset(seed=seed, options=options)


class Log:
    """The evaluations of one run: the clock of training alone, the rows and the first passes."""

    def __init__(self, algo, pass_mm, how):
        self.algo, self.pass_mm, self.how = algo, pass_mm, how
        columns = " ".join(f"{s}_steps {s}_mm" for s in ev.PAPER_SELECTORS)
        self.lines = [machine(), f"# {how}", f"# wall_s cpu_s env_steps {columns}"]
        self.train_s, self.since = 0.0, time.perf_counter()
        self.cpu_s, self.cpu_since = 0.0, time.process_time()
        self.first_complete = self.first_pass = self.untrained = None

    def evaluate(self, policy, env_steps) -> bool:
        """Evaluate (its time off the clock); whether the run passed."""
        self.train_s += time.perf_counter() - self.since
        self.cpu_s += time.process_time() - self.cpu_since
        result = check(policy)
        row = f"{self.train_s:8.1f} {self.cpu_s:8.1f} {env_steps:9d} "
        row += " ".join(f"{r[0]:5d} {r[2]:7.3f}" for r in result.values())
        self.lines.append(row)
        print(row, flush=True)
        self.since, self.cpu_since = time.perf_counter(), time.process_time()
        if env_steps == 0:  # the untrained policy: reported, but nothing learnt yet
            self.untrained = result
            return False
        complete = all(r[1] for r in result.values())
        worst = max(r[2] for r in result.values())
        if complete and self.first_complete is None:
            self.first_complete = (self.train_s, self.cpu_s, env_steps, result)
        passed = complete and worst <= self.pass_mm
        if passed and self.first_pass is None:
            self.first_pass = (self.train_s, self.cpu_s, env_steps, result)
        return passed

    @contextlib.contextmanager
    def finishing(self):
        """finish() however the run ends: its budget, a pass, an error, Ctrl-C or a kill (SIGTERM)."""
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
        try:
            yield
        finally:
            self.finish()

    def finish(self):
        if self.untrained is not None:
            entries = (f"{sel} {r[0]} steps {r[2]:.3f} mm" for sel, r in self.untrained.items())
            self.lines.append("# untrained: " + ", ".join(entries))
        passing = f"first pass (<= {self.pass_mm:g} mm)"
        for what, hit in (("first complete", self.first_complete), (passing, self.first_pass)):
            if hit is None:
                self.lines.append(f"# {what}: none within {self.train_s / 60:.1f} min")
            else:
                s, cpu, n, r = hit
                mm = ", ".join(f"{sel} {v[2]:.3f} mm" for sel, v in r.items())
                self.lines.append(
                    f"# {what}: {s / 60:.2f} min wall, {cpu / 60:.2f} min CPU, {n} env steps: {mm}"
                )
        self.lines.append(f"# load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        write(self.algo, self.lines)


def zoo_hyperparameters(algo: str) -> dict:
    """The shipped rl-zoo3 file's entry for the variant, as SB3 keyword arguments (noise_std kept)."""
    import yaml

    files = yaml.safe_load((HERE / "configs" / "rl_zoo3" / f"{algo}.yml").read_text())
    spec = files[finger_rl.LEARNABLE_ENV_ID]
    spec = {k: v for k, v in spec.items() if k not in ("n_timesteps", "policy")}
    if spec.pop("noise_type", "normal") != "normal":
        raise SystemExit(f"configs/rl_zoo3/{algo}.yml: only normal action noise is read here")
    return spec


def train_sb3(args):
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    kwargs = zoo_hyperparameters(args.algo) if args.zoo else {}
    settings = f"configs/rl_zoo3/{args.algo}.yml {kwargs}" if args.zoo else "SB3's defaults"
    how = f"SB3 {sb3.__version__} {args.algo.upper()}, {settings}, seed {args.seed}"
    log = Log(f"{args.algo}-zoo" if args.zoo else args.algo, args.pass_mm, how)
    env = Alternate(gym.make(finger_rl.LEARNABLE_ENV_ID))
    if "noise_std" in kwargs:  # rl-zoo3's way of naming TD3's Gaussian action noise
        from stable_baselines3.common.noise import NormalActionNoise

        kwargs["action_noise"] = NormalActionNoise(np.zeros(3), np.full(3, kwargs.pop("noise_std")))
    model = getattr(sb3, args.algo.upper())(
        "MlpPolicy", env, seed=args.seed, verbose=0, device="cpu", **kwargs
    )

    class Evaluate(BaseCallback):
        """Evaluates every eval_steps; stops at a pass or the budget."""

        def _on_training_start(self):
            # the clocks start with training, after the model is built
            log.since, log.cpu_since = time.perf_counter(), time.process_time()
            log.evaluate(self.policy_fn, 0)

        def policy_fn(self, obs):
            return self.model.predict(obs, deterministic=True)[0]

        def _on_step(self) -> bool:
            if self.num_timesteps % args.eval_steps == 0:
                passed = log.evaluate(self.policy_fn, self.num_timesteps)
                return not passed and log.train_s < 60 * args.minutes
            return True

    with log.finishing():
        model.learn(total_timesteps=10**9, callback=Evaluate())


# The project's TD3 agent on the paper's networks: the `paper` preset (finger_rl.learn.config)
# but for what its printed tau (1e-5, targets that move over ~1e5 steps) and minibatch of 32 would
# not learn in a 30-minute budget; the `fast` preset's other changes clone torque demonstrations,
# which the variant's joint-target actions are not. TD3's own defaults otherwise.
OWN_TD3 = {
    "algo": "td3",
    "tau": 5e-3,
    "batch_size": 256,
    "observation_norm": True,
    "mask_failures": True,
    "failure_fraction": 0.0,
}


def train_own_td3(args):
    import torch

    from finger_rl.agents import make_agent
    from finger_rl.agents.buffer import ReplayBuffer
    from finger_rl.agents.noise import OUNoise
    from finger_rl.learn.config import load_config

    config = load_config("paper").replace(**OWN_TD3, seed=args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    agent, buffer = make_agent(config), ReplayBuffer(config.buffer_size, config.failure_cap)
    noise = OUNoise(rng, config.ou.theta, config.ou.sigma, config.ou.dt)
    settings = ", ".join(f"{k} {v}" for k, v in OWN_TD3.items())
    log = Log(
        args.algo,
        args.pass_mm,
        f"finger_rl TD3 (finger_rl.agents.td3), the paper preset with "
        f"{settings}; OU noise sigma {config.ou.sigma}, seed {args.seed}",
    )
    env, steps, episodes = Alternate(gym.make(finger_rl.LEARNABLE_ENV_ID)), 0, 0
    log.since, log.cpu_since = time.perf_counter(), time.process_time()
    log.evaluate(agent.act, 0)
    with log.finishing():
        while log.train_s < 60 * args.minutes:
            obs, _ = env.reset(seed=args.seed + episodes)
            noise.reset()
            episodes += 1
            done = False
            while not done:
                action = agent.explore(obs, noise())
                next_obs, reward, terminated, truncated, _ = env.step(action)
                buffer.add(obs, action, reward, next_obs, terminated)
                obs, done, steps = next_obs, terminated or truncated, steps + 1
                if len(buffer) >= config.batch_size:
                    agent.update(buffer.sample(rng, config.batch_size, config.failure_fraction))
                if steps % args.eval_steps == 0:
                    if log.evaluate(agent.act, steps) or log.train_s >= 60 * args.minutes:
                        return


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("probe", help="uniform random and zero actions from the variant's start")
    t = sub.add_parser("train", help="train and evaluate until the first pass or the budget")
    t.add_argument("--algo", choices=ALGOS, default="sac")
    t.add_argument("--minutes", type=float, default=30.0, help="training budget (evaluations not counted)")
    t.add_argument("--eval-steps", type=int, default=5000)
    t.add_argument("--pass-mm", type=float, default=2.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument(
        "--zoo", action="store_true", help="SB3 with the settings of the shipped configs/rl_zoo3/<algo>.yml"
    )
    sub.add_parser("table", help="the side-by-side table of the runs' results files")
    args = p.parse_args()
    if args.command == "probe":
        probe()
    elif args.command == "train":
        (train_own_td3 if args.algo == "own-td3" else train_sb3)(args)
    else:
        table()


def table():
    """The runs' first complete episode and first pass side by side, from their results files."""
    lines = [
        machine(),
        "",
        "| algorithm | untrained | first complete episodes: wall, CPU, env steps, "
        "errors | first pass (<= 2 mm): wall, CPU, env steps, errors |",
        "|---|---|---|---|",
    ]
    for algo in RUNS:
        path = RESULTS / f"{algo}.txt"
        if not path.is_file():
            continue
        text = path.read_text().splitlines()
        found = {
            key: next((line.split(": ", 1)[1] for line in text if line.startswith(f"# {key}")), "-")
            for key in ("untrained", "first complete", "first pass")
        }
        how = text[1].lstrip("# ")
        lines.append(f"| {how} | {found['untrained']} | {found['first complete']} | {found['first pass']} |")
    probe_file = RESULTS / "probe.txt"
    if probe_file.is_file():
        lines += ["", *probe_file.read_text().splitlines()[1:]]
    write("table", lines)


if __name__ == "__main__":
    main()
