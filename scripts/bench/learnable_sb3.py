"""How soon standard libraries learn the learnable variant, beside the project's own TD3.

    python scripts/bench/learnable_sb3.py probe                      # random, zero and ideal actions
    python scripts/bench/learnable_sb3.py train --algo sac --minutes 30
    python scripts/bench/learnable_sb3.py train --algo td3 --minutes 30
    python scripts/bench/learnable_sb3.py train --algo own-td3 --minutes 30
    python scripts/bench/learnable_sb3.py zoo --algo td3 --minutes 30   # python -m rl_zoo3.train itself
    python scripts/bench/learnable_sb3.py table                      # the side-by-side table

The variant is finger_rl.LEARNABLE_ENV_ID (finger_rl/FingerTrajectoryLearnable-v2), which takes the
paper's two paths in turn, one per reset, as the paper's Algorithm 1 alternates them.

`train` runs SB3's SAC or TD3 with SB3's defaults (--zoo: with the settings of the shipped
configs/rl_zoo3/<algo>.yml), or the project's own TD3 agent (finger_rl.agents.td3 on the paper's
networks, widened to the variant's 12 inputs, settings in OWN_TD3). Every --eval-steps env steps
(and before the first) it runs the deterministic policy once on each path, noiseless, and logs
the steps completed and the mean waypoint error (mm, SPEC §8). The clocks (wall and process CPU)
count training only, not the evaluations. It stops at the first evaluation after training
started where both paths complete with a mean error <= --pass-mm, or at --minutes.

`zoo` runs `python -m rl_zoo3.train` on the shipped configs/rl_zoo3/<algo>.yml with a checkpoint
every --eval-steps, stops it at --minutes of wall time, and then checks each checkpoint the same
way, its wall time the checkpoint file's age from the start (so it includes rl-zoo3's start-up).

Each run writes results/learnable/<run>.txt (the machine, the load average as `uptime` shows it
and the date are in it) with the log; `table` prints and writes results/learnable/table.txt.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import itertools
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
RUNS = (
    "sac",
    "td3",
    "sac-zoo",
    "td3-zoo",
    "sac-rl-zoo3",
    "td3-rl-zoo3",
    "own-td3",
)  # the results files `table` reads


def machine() -> str:
    cpu = next(
        (
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        ),
        platform.processor(),
    )
    date = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"# machine: {cpu}, {os.cpu_count()} cores; {uptime()}; {date}"


def uptime() -> str:
    """The load average as `uptime` prints it (1, 5 and 15 minutes)."""
    return "load average (uptime, 1/5/15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def episode(policy, selector, seed=0, **env_kwargs):
    """One episode on the variant: (1 ms steps, completed, mean waypoint error in mm over those
    reached, return). The variant holds each action for a few 1 ms steps; the waypoints (every
    40 ms) fall on the ends of holds."""
    env = gym.make(finger_rl.LEARNABLE_ENV_ID, selector=selector, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    tips, ret = {}, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        ret += reward
        tips[env.unwrapped.step_count] = info["fingertip"]
        if terminated or truncated:
            break
    steps = env.unwrapped.step_count
    reached = tr.WAYPOINT_STEPS[tr.WAYPOINT_STEPS <= steps]
    desired = tr.desired_fingertip(selector, reached * tr.CONTROL_DT, env.unwrapped.dynamics.lengths)
    err = np.linalg.norm(np.array([tips[k] for k in reached]).reshape(-1, 2) - desired, axis=1) * 1e3
    mean = float(err.mean()) if err.size else float("nan")
    return steps, bool(steps == tr.EPISODE_STEPS and not terminated), mean, ret


def check(policy) -> dict:
    """The noiseless check: {path: (steps, completed, mean waypoint mm)} on the paper's two paths."""
    return {sel: episode(policy, sel) for sel in ev.PAPER_SELECTORS}


def ideal(env_kwargs=None):
    """The target the variant's observation already names: its desired angles, in the action's
    units (what learning has to find; the servo's own lag and the edges' margin are what it misses
    by)."""
    return lambda obs: np.clip(obs[9:12], -1.0, 1.0)


def probe(episodes=20):
    lines = [machine(), f"# {episodes} episodes per path from the variant's start, seeds 0-{episodes - 1}"]
    for sel in ev.PAPER_SELECTORS:
        rng = np.random.default_rng(0)
        runs = [episode(lambda obs, rng=rng: rng.uniform(-1, 1, 3), sel, seed=s) for s in range(episodes)]
        lengths = [r[0] for r in runs]
        lines.append(
            f"uniform random actions, {sel}: median {statistics.median(lengths):g} of the 1000 1 ms steps "
            f"(min {min(lengths)}), {sum(r[1] for r in runs)}/{episodes} complete, "
            f"mean waypoint error {np.mean([r[2] for r in runs]):.2f} mm"
        )
        policies = {f"constant action {v:g}": (lambda obs, v=v: np.full(3, v)) for v in (0.0, 1.0, -1.0)}
        policies["the observed desired angles as the action"] = ideal()
        for what, policy in policies.items():
            steps, done, mm, ret = episode(policy, sel)
            lines.append(
                f"{what}, {sel}: {steps} 1 ms steps, {'complete' if done else 'FAILED'}, "
                f"mean waypoint error {mm:.3f} mm, return {ret:.1f}"
            )
    for speed in (10.0, 100.0):  # the default rate limit, and the most allowed (a jump in 16 ms)
        left = []
        for corner in itertools.product((-1.0, 0.0, 1.0), repeat=3):
            steps, done, *_ = episode(lambda obs, c=corner: np.array(c), "sinusoidal", speed=speed)
            if not done:
                left.append(steps)
        when = f", after {min(left)}-{max(left)} ms" if left else ""
        lines.append(
            f"constant actions in {{-1, 0, 1}}^3, speed {speed:g} rad/s: "
            f"{len(left)} of 27 leave the range{when}"
        )
    write("probe", lines)


def write(name, lines):
    from finger_rl.io import atomic_write_text

    RESULTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RESULTS / f"{name}.txt", "\n".join(lines) + "\n")
    print("\n".join(lines), flush=True)


class Log:
    """The evaluations of one run: the clock of training alone, the rows and the first passes."""

    def __init__(self, algo, pass_mm, how):
        self.algo, self.pass_mm, self.how = algo, pass_mm, how
        columns = " ".join(f"{s}_steps {s}_mm" for s in ev.PAPER_SELECTORS)
        self.lines = [machine(), f"# {how}", f"# wall_s cpu_s env_steps {columns}"]
        self.train_s, self.since = 0.0, time.perf_counter()
        self.cpu_s, self.cpu_since = 0.0, time.process_time()
        self.first_complete = self.first_pass = self.untrained = None

    def evaluate(self, policy, env_steps, clocks=None) -> bool:
        """Evaluate (its time off the clock, or at `clocks`, (wall s, CPU s), measured elsewhere);
        whether the run passed."""
        if clocks is None:
            self.train_s += time.perf_counter() - self.since
            self.cpu_s += time.process_time() - self.cpu_since
        else:
            self.train_s, self.cpu_s = clocks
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
        self.lines.append(f"# at the end: {uptime()}")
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
    from stable_baselines3.common.logger import Logger

    torch.set_num_threads(1)
    kwargs = zoo_hyperparameters(args.algo) if args.zoo else {}
    settings = f"configs/rl_zoo3/{args.algo}.yml {kwargs}" if args.zoo else "SB3's defaults"
    how = f"SB3 {sb3.__version__} {args.algo.upper()}, {settings}, seed {args.seed}"
    log = Log(f"{args.algo}-zoo" if args.zoo else args.algo, args.pass_mm, how)
    env = gym.make(finger_rl.LEARNABLE_ENV_ID)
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

    model.set_logger(Logger(None, []))  # no log folder in the system temp dir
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


def widened(agent, env):
    """The agent's actor and twin critics rebuilt for the variant's inputs after the paper's 8 (the
    phase and the desired angles), normalised like the paper's: the phase to [-1, 1], the desired
    angles as the joint angles are. Fresh networks, targets copied from them, fresh optimisers."""
    import torch

    from finger_rl.agents.networks import Actor, Critic

    c, space = agent.config, env.observation_space
    extra = space.shape[0] - 8
    low, high = space.low[8:], space.high[8:]
    nets = [Actor(c.observation_norm, c.action_scale, extra) for _ in range(2)]
    nets += [Critic(c.observation_norm, extra) for _ in range(4)]
    for net in nets:
        net.norm.center[8:] = torch.as_tensor((low + high) / 2)
        net.norm.spread[8:] = torch.as_tensor((high - low) / 2)
    (
        agent.actor,
        agent.actor_target,
        agent.critic,
        agent.critic_target,
        agent.critic2,
        agent.critic2_target,
    ) = nets
    agent.critics = [agent.critic, agent.critic2]
    agent.critic_pairs = [(agent.critic_target, agent.critic), (agent.critic2_target, agent.critic2)]
    for target, source in [*agent.critic_pairs, (agent.actor_target, agent.actor)]:
        target.load_state_dict(source.state_dict())
    agent.actor_opt = torch.optim.Adam(agent.actor.parameters(), lr=c.actor_lr)
    agent.critic_opt = torch.optim.Adam([p for m in agent.critics for p in m.parameters()], lr=c.critic_lr)
    return agent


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
    env = gym.make(finger_rl.LEARNABLE_ENV_ID)
    agent = widened(make_agent(config), env)
    buffer = ReplayBuffer(config.buffer_size, config.failure_cap, obs_dim=env.observation_space.shape[0])
    noise = OUNoise(rng, config.ou.theta, config.ou.sigma, config.ou.dt)
    settings = ", ".join(f"{k} {v}" for k, v in OWN_TD3.items())
    log = Log(
        args.algo,
        args.pass_mm,
        "finger_rl TD3 (finger_rl.agents.td3, the paper's networks widened to 12 inputs), "
        f"the paper preset with "
        f"{settings}; OU noise sigma {config.ou.sigma}, seed {args.seed}",
    )
    steps, episodes = 0, 0
    log.since, log.cpu_since = time.perf_counter(), time.process_time()
    log.evaluate(agent.act, 0)
    with log.finishing():
        while log.train_s < 60 * args.minutes:
            obs, _ = env.reset(seed=args.seed if episodes == 0 else None)  # the paths in turn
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


def child_cpu_s(pid) -> float:
    """A running process's CPU seconds (user + system) from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def train_zoo(args):
    """python -m rl_zoo3.train on the shipped file, checkpoints checked as they appear."""
    import subprocess
    import tempfile
    import zipfile

    import stable_baselines3 as sb3
    import torch

    torch.set_num_threads(1)
    conf = HERE / "configs" / "rl_zoo3" / f"{args.algo}.yml"
    folder = Path(tempfile.mkdtemp(prefix="zoo-"))
    command = [
        *(sys.executable, "-m", "rl_zoo3.train", "--algo", args.algo, "--env", finger_rl.LEARNABLE_ENV_ID),
        *("--gym-packages", "finger_rl", "--conf-file", str(conf), "-n", str(10**8), "--eval-freq", "-1"),
        *("--save-freq", str(args.eval_steps), "-f", str(folder), "--device", "cpu"),
        *("--seed", str(args.seed), "--num-threads", "1", "--verbose", "0"),
    ]
    how = f"rl-zoo3 (python -m rl_zoo3.train), configs/rl_zoo3/{args.algo}.yml, seed {args.seed}"
    log = Log(f"{args.algo}-rl-zoo3", args.pass_mm, how)
    load = getattr(sb3, args.algo.upper()).load
    start = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL)
    seen = set()
    with log.finishing():
        try:
            while child.poll() is None and time.perf_counter() - start < 60 * args.minutes:
                time.sleep(5)
                # rl-zoo3's CheckpointCallback: <folder>/<algo>/<env>_1/rl_model_<steps>_steps.zip
                found = sorted(
                    (int(path.stem.split("_")[2]), path)
                    for path in folder.glob(f"{args.algo}/*/rl_model_*_steps.zip")
                    if path not in seen
                )
                for steps, path in found:
                    clocks = (path.stat().st_mtime - time.time() + time.perf_counter() - start,)
                    clocks += (child_cpu_s(child.pid),)  # when the check starts: an upper bound
                    try:
                        model = load(path, device="cpu")
                    except (AssertionError, EOFError, OSError, ValueError, zipfile.BadZipFile):
                        break  # still being written: the next round
                    seen.add(path)
                    if log.evaluate(
                        lambda obs, m=model: m.predict(obs, deterministic=True)[0], steps, clocks
                    ):
                        return
            if child.poll() is not None:
                raise SystemExit(f"rl_zoo3.train exited with {child.returncode}")
        finally:
            child.terminate()
            child.wait()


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
    z = sub.add_parser("zoo", help="python -m rl_zoo3.train on the shipped file, its checkpoints checked")
    z.add_argument("--algo", choices=("sac", "td3"), default="td3")
    z.add_argument("--minutes", type=float, default=30.0, help="wall-time budget of the rl-zoo3 run")
    z.add_argument("--eval-steps", type=int, default=2000, help="env steps between checkpoints")
    z.add_argument("--pass-mm", type=float, default=2.0)
    z.add_argument("--seed", type=int, default=0)
    sub.add_parser("table", help="the side-by-side table of the runs' results files")
    args = p.parse_args()
    if args.command == "probe":
        probe()
    elif args.command == "train":
        (train_own_td3 if args.algo == "own-td3" else train_sb3)(args)
    elif args.command == "zoo":
        train_zoo(args)
    else:
        table()


def closest(rows) -> str:
    """The check whose worse path came closest, and the mean of the last five checks."""
    rows = [r for r in rows if r[2] > 0 and r[3] == r[5] == tr.EPISODE_STEPS]
    if not rows:
        return "-"
    best = min(rows, key=lambda r: max(r[4], r[6]))
    tail = rows[-5:]
    return (
        f"{best[4]:.2f} / {best[6]:.2f} mm at {best[2]:.0f} env steps, {best[0] / 60:.1f} min; "
        f"last {len(tail)} checks (to {tail[-1][2]:.0f} steps) {np.mean([r[4] for r in tail]):.2f} / "
        f"{np.mean([r[6] for r in tail]):.2f} mm"
    )


def table():
    """The runs' first complete episode, first pass and closest check side by side, from their
    results files."""
    lines = [
        machine(),
        "",
        "| algorithm | untrained | first complete episodes: wall, CPU, env steps, errors "
        "| first pass (<= 2 mm): wall, CPU, env steps, errors | closest check (sinusoidal / linear) |",
        "|---|---|---|---|---|",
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
        rows = [[float(x) for x in line.split()] for line in text if line and not line.startswith("#")]
        how = text[1].lstrip("# ")
        lines.append(
            f"| {how} | {found['untrained']} | {found['first complete']} | {found['first pass']} "
            f"| {closest(rows)} |"
        )
    probe_file = RESULTS / "probe.txt"
    if probe_file.is_file():
        lines += ["", *probe_file.read_text().splitlines()[1:]]
    write("table", lines)


if __name__ == "__main__":
    main()
