"""Training the hardware policy (finger_rl.agents.hardware_policy): imitation of computed-torque-hw,
then TD3 fine-tuning of the residual, both in the vector env under hardware randomisation.

    result = train(HardwareTrainConfig(seed=0))      # {"policy", "imitation", "stages"}
    result["policy"].save("runs/hardware.pt")

Every episode batch is N fingers of `gymnasium.make_vec` (finger_rl.tasks.fleet), each drawn by
hardware_case: a blend of the two paths, an observation delay of 0-5 steps, a lag of 0-20 ms,
Coulomb friction of 0-5 mN m per joint, masses x[0.7, 1.3] per phalanx, gravity turned in the
plane (half the fingers), physiological damping and up to twice its stiffness (a third each),
and a scale in [0.9, 1.25] (a third). The policy is told the delay, the lag and the scale.

(a) Imitation: computed-torque-hw (told the delay, the lag and the passive joints) drives the
fingers; the policy's memory follows the same commands, and the label of each step is the residual
that would make the policy's command the teacher's (its torque after the lag minus the base's,
clipped to the residual's reach). The residual net is fitted to them (MSE in units of its reach).
The teacher's edge guard makes it slow, so few episodes.

(b) RL: the project's TD3 (finger_rl.agents.td3.TD3, its update, twin critics, target smoothing,
delayed actor and the TD3+BC anchor on the imitation data), its actor the residual net and its
critic a small MLP, on a shaped reward: each step 1 - min(e, 2) with e the fingertip error in mm
(a survival term: with the failure mask, a step survived is worth up to 1, so leaving the range
early is never optimal, as it is with the paper's reward: CALIBRATION.md), and -10 at a failure
(masked: no bootstrap). Exploration: Gaussian noise of `exploration` times the residual's reach.

Seeded: the same config gives the same weights on one machine (torch on one thread).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from types import SimpleNamespace

import numpy as np
import torch
from torch import nn

from finger_rl.agents.base import Agent
from finger_rl.agents.hardware_policy import (
    FEATURES,
    N_FEATURES,
    HardwareMemory,
    HardwarePolicy,
    ResidualNet,
    residual_of,
)
from finger_rl.agents.td3 import TD3
from finger_rl.control.hardware import HardwareComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim.actuator import lag_gain
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE

PHYSIOLOGICAL_STIFFNESS = np.array(fg.PASSIVE_PRESETS["physiological"]["stiffness"])
SURVIVAL, FAILURE_REWARD = 1.0, -10.0


@dataclass
class HardwareTrainConfig:
    seed: int = 0
    fingers: int = 16  # fingers per episode batch
    horizon: int = tr.EPISODE_STEPS
    teacher_batches: int = 2  # imitation episode batches (of `fingers` each)
    bc_updates: int = 3000
    bc_lr: float = 1e-3
    batch_size: int = 256
    rl_batches: int = 4  # TD3 episode batches
    updates_per_step: int = 1  # TD3 updates per vector-env step
    actor_lr: float = 3e-5
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    exploration: float = 0.1  # Gaussian noise std, fraction of the residual's reach
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    bc_weight: float = 10.0  # the TD3+BC anchor on the imitation data (0: none)
    critic_warmup: int = 2000  # TD3 updates of the critic alone before the actor moves

    def check(self):
        for name in ("fingers", "horizon", "batch_size", "updates_per_step", "policy_delay"):
            if int(getattr(self, name)) < 1:
                raise FingerRLError(f"{name} must be at least 1, got {getattr(self, name)!r}")
        for name in ("teacher_batches", "bc_updates", "rl_batches", "critic_warmup"):
            if int(getattr(self, name)) < 0:
                raise FingerRLError(f"{name} must be at least 0, got {getattr(self, name)!r}")
        if not 1 <= self.horizon <= tr.EPISODE_STEPS:
            raise FingerRLError(f"horizon must be in [1, {tr.EPISODE_STEPS}], got {self.horizon!r}")
        return self


def hardware_case(rng) -> dict:
    """One finger of the training randomisation (module docstring): fleet's finger options."""
    w = float(rng.uniform(0.0, 1.0))
    case = {
        "selector": (w, 1.0 - w),
        "observation_delay": int(rng.integers(0, 6)),
        "action_lag": float(rng.uniform(0.0, 20.0)) if rng.random() < 0.75 else 0.0,
        "joint_friction": tuple(rng.uniform(0.0, 5e-3, 3).tolist()),
        "mass_factors": tuple(rng.uniform(0.7, 1.3, 3).tolist()),
        "gravity_angle": float(rng.uniform(-math.pi, math.pi)) if rng.random() < 0.5 else 0.0,
        "scale": float(rng.uniform(0.9, 1.25)) if rng.random() < 1 / 3 else 1.0,
    }
    if rng.random() < 1 / 3:
        case["damping"] = "physiological"
    if rng.random() < 1 / 3:
        case["stiffness"] = tuple((rng.uniform(0.0, 2.0) * PHYSIOLOGICAL_STIFFNESS).tolist())
    return case


def told(batch):
    """The scales, delays and lags (N,) the policy is told, from the batch's episode values."""
    v = batch.variations
    return (
        batch.scales,
        [int(x.observation_delay) for x in v],
        [float(x.action_lag) for x in v],
    )


def step_reward(batch, alive_before) -> tuple:
    """(reward (N,), failed (N,) bool) of the step just taken (module docstring)."""
    k = batch.k - 1
    err = np.linalg.norm(batch.tips[:, k] - batch.targets[:, k], axis=1) * 1e3
    failed = alive_before & ~batch.alive
    reward = SURVIVAL - np.minimum(np.nan_to_num(err, nan=2.0), 2.0)
    return np.where(failed, FAILURE_REWARD, reward), failed


# -- (a) imitation ------------------------------------------------------------------------------------
def teacher_data(cases, seed, horizon=tr.EPISODE_STEPS) -> tuple:
    """(features (M, F), residual labels (M, 3), metrics per finger) of computed-torque-hw driving
    `cases` (module docstring, (a)); the steps before each finger's failure."""
    batch = fleet.episodes(cases, seed, horizon)
    scales, delays, lags = told(batch)
    teachers = [
        HardwareComputedTorqueController(
            selector=case["selector"],
            scale=s,
            observation_delay=d,
            action_lag=lag,
            damping=case.get("damping", "none"),
            stiffness=case.get("stiffness", "none"),
        )
        for case, s, d, lag in zip(cases, scales, delays, lags, strict=True)
    ]
    memory = HardwareMemory(scales, delays, lags)
    reach = ResidualNet().action_scale.numpy().astype(float)
    alpha = np.array([lag_gain(x) for x in lags])[:, None]
    xs, ys = [], []
    while not batch.done:
        alive = batch.alive.copy()
        x = memory.features(batch.obs)
        commands = np.array(
            [t(o) if a else np.zeros(3) for t, o, a in zip(teachers, batch.obs, alive, strict=True)]
        )
        applied = np.where(
            alpha < 1.0,
            memory.applied + alpha * (commands * TORQUE_SCALE - memory.applied),
            commands * TORQUE_SCALE,
        )
        label = np.clip((applied - memory.base) / TORQUE_SCALE, -reach, reach)
        xs.append(x[alive])
        ys.append(label[alive])
        memory.commit(commands)
        batch.step(commands)
    batch.env.close()
    return np.concatenate(xs), np.concatenate(ys), batch.metrics()


def fit(net, x, y, updates, batch_size, lr, rng) -> float:
    """MSE of the net's residual on labels y, in units of its reach; returns the last loss."""
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    xt, yt = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    loss = torch.zeros(())
    for k in range(updates):
        if k == int(0.75 * updates):
            for group in opt.param_groups:
                group["lr"] = lr * 0.1
        idx = torch.as_tensor(rng.integers(0, len(xt), batch_size))
        loss = (((net(xt[idx]) - yt[idx]) / net.action_scale) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


# -- (b) TD3 ------------------------------------------------------------------------------------------
class ResidualCritic(nn.Module):
    """Q(x, r): the features and the residual (in units of its reach) -> 128 -> 128 -> 1."""

    def __init__(self, n_inputs=N_FEATURES, action_scale=None):
        super().__init__()
        scale = ResidualNet().action_scale if action_scale is None else action_scale
        self.register_buffer("action_scale", scale.clone())
        self.body = nn.Sequential(
            nn.Linear(n_inputs + 3, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 1)
        )

    def forward(self, x, action):
        return self.body(torch.cat([x, action / self.action_scale], dim=1))


class ResidualTD3(TD3):
    """finger_rl.agents.td3.TD3 (its update, unchanged) on the residual net and ResidualCritic."""

    def __init__(self, config, actor: ResidualNet):
        Agent.__init__(self, config)
        self.actor = actor
        self.actor_target = ResidualNet(actor.n_inputs, actor.hidden, tuple(actor.action_scale.tolist()))
        self.critic, self.critic_target = ResidualCritic(actor.n_inputs), ResidualCritic(actor.n_inputs)
        self.critic2, self.critic2_target = ResidualCritic(actor.n_inputs), ResidualCritic(actor.n_inputs)
        self.critics = [self.critic, self.critic2]
        self.critic_pairs = [(self.critic_target, self.critic), (self.critic2_target, self.critic2)]
        for target, source in [*self.critic_pairs, (self.actor_target, self.actor)]:
            target.load_state_dict(source.state_dict())
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_opt = torch.optim.Adam(
            [p for m in self.critics for p in m.parameters()], lr=config.critic_lr
        )


def agent_config(cfg: HardwareTrainConfig):
    """The fields of a TrainConfig that TD3's update reads, from cfg."""
    return SimpleNamespace(
        td3=SimpleNamespace(
            policy_noise=cfg.policy_noise, noise_clip=cfg.noise_clip, policy_delay=cfg.policy_delay
        ),
        tau=cfg.tau,
        gamma=cfg.gamma,
        mask_failures=True,
        bc=SimpleNamespace(weight=cfg.bc_weight),
        q_weight=1.0,
        actor_lr=cfg.actor_lr,
        critic_lr=cfg.critic_lr,
    )


class Replay:
    """The transitions (x, r, reward, x', failure) in preallocated arrays."""

    def __init__(self, capacity, n_inputs):
        self.x = np.zeros((capacity, n_inputs), np.float32)
        self.next_x = np.zeros((capacity, n_inputs), np.float32)
        self.a = np.zeros((capacity, 3), np.float32)
        self.r = np.zeros((capacity, 1), np.float32)
        self.f = np.zeros((capacity, 1), np.float32)
        self.size = 0

    def add(self, x, a, r, next_x, failed):
        n = len(x)
        if n == 0:
            return
        i = slice(self.size, self.size + n)
        self.x[i], self.a[i], self.r[i, 0], self.next_x[i], self.f[i, 0] = x, a, r, next_x, failed
        self.size += n

    def sample(self, rng, batch_size):
        idx = rng.integers(0, self.size, batch_size)
        return self.x[idx], self.a[idx], self.r[idx], self.next_x[idx], self.f[idx]


def rl_batch(agent, replay, demos, cases, seed, cfg, rng, torch_gen) -> dict:
    """One episode batch of TD3: act with exploration, store, update (module docstring, (b))."""
    batch = fleet.episodes(cases, seed, cfg.horizon)
    memory = HardwareMemory(*told(batch))
    reach = agent.actor.action_scale.numpy().astype(float)
    pending = None  # (rows, x, a, r) of the last step, waiting for their next features
    returns = np.zeros(len(cases))
    while not batch.done:
        alive = batch.alive.copy()
        x = memory.features(batch.obs)
        if pending is not None:
            rows, px, pa, pr = pending
            replay.add(px[rows], pa[rows], pr[rows], x[rows], 0.0)
        noise = torch.randn((len(cases), 3), generator=torch_gen).numpy() * cfg.exploration * reach
        a = np.clip(residual_of(agent.actor, x) + noise, -reach, reach)
        batch.step(memory.command(a))
        reward, failed = step_reward(batch, alive)
        returns += np.where(alive, reward, 0.0)
        replay.add(x[failed], a[failed], reward[failed], x[failed], 1.0)
        pending = (alive & ~failed, x, a, reward)
        for _ in range(cfg.updates_per_step):
            if replay.size >= cfg.batch_size:
                demo = None
                if cfg.bc_weight > 0:
                    idx = rng.integers(0, len(demos[0]), cfg.batch_size)
                    demo = (demos[0][idx], demos[1][idx])
                agent.update(
                    replay.sample(rng, cfg.batch_size), demo, update_actor=agent.updates >= cfg.critic_warmup
                )
    batch.env.close()
    rows = batch.metrics()
    return {
        "completed": sum(m["completed"] for m in rows),
        "fingers": len(rows),
        "return": float(returns.mean()),
    }


def train(cfg: HardwareTrainConfig, log=print) -> dict:
    """Both stages (module docstring): {"imitation": the policy after (a), "policy": after (b),
    "stages": wall seconds and figures of each}."""
    cfg.check()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    torch_gen = torch.Generator().manual_seed(cfg.seed)
    net = ResidualNet()
    stages = {}
    start = time.perf_counter()
    xs, ys, done = [], [], 0
    for b in range(cfg.teacher_batches):
        cases = [hardware_case(rng) for _ in range(cfg.fingers)]
        x, y, rows = teacher_data(cases, cfg.seed * 1000 + b, cfg.horizon)
        xs.append(x)
        ys.append(y)
        done += sum(m["completed"] for m in rows)
    demos = (
        (np.concatenate(xs), np.concatenate(ys)) if xs else (np.zeros((0, len(FEATURES))), np.zeros((0, 3)))
    )
    teacher_s = time.perf_counter() - start
    loss = fit(net, *demos, cfg.bc_updates, cfg.batch_size, cfg.bc_lr, rng) if len(demos[0]) else float("nan")
    stages["imitation"] = {
        "teacher_s": teacher_s,
        "wall_s": time.perf_counter() - start,
        "samples": len(demos[0]),
        "teacher_completed": done,
        "loss": loss,
    }
    log(
        f"imitation: {len(demos[0])} samples, teacher {done}/{cfg.teacher_batches * cfg.fingers} "
        f"completed, loss {loss:.4f}, {stages['imitation']['wall_s']:.0f} s"
    )
    imitation = HardwarePolicy(ResidualNet(), {"stage": "imitation", "config": asdict(cfg)})
    imitation.net.load_state_dict(net.state_dict())
    start = time.perf_counter()
    agent = ResidualTD3(agent_config(cfg), net.train())
    replay = Replay(max(cfg.rl_batches * cfg.fingers * cfg.horizon, 1), len(FEATURES))
    history = []
    for b in range(cfg.rl_batches):
        cases = [hardware_case(rng) for _ in range(cfg.fingers)]
        row = rl_batch(agent, replay, demos, cases, cfg.seed * 1000 + 500 + b, cfg, rng, torch_gen)
        history.append(row)
        log(
            f"rl batch {b}: {row['completed']}/{row['fingers']} completed, "
            f"return {row['return']:.1f}, updates {agent.updates}"
        )
    stages["rl"] = {"wall_s": time.perf_counter() - start, "updates": agent.updates, "batches": history}
    policy = HardwarePolicy(agent.actor.eval(), {"stage": "imitation+rl", "config": asdict(cfg)})
    return {"imitation": imitation, "policy": policy, "stages": stages}


def main(argv=None) -> int:
    """python -m finger_rl.learn.hardware --out DIR [--seed S] [--teacher-batches B] [--rl-batches B]:
    trains both stages and writes DIR/imitation.pt, DIR/hardware.pt (the imitation then RL policy)."""
    import argparse
    import json
    from pathlib import Path

    from finger_rl.io import atomic_write_text, check_writable_dir, strict_json

    parser = argparse.ArgumentParser(description="train the hardware policy (imitation, then TD3)")
    parser.add_argument("--out", required=True)
    for field in ("seed", "fingers", "teacher_batches", "bc_updates", "rl_batches", "updates_per_step"):
        parser.add_argument(
            f"--{field.replace('_', '-')}", type=int, default=getattr(HardwareTrainConfig, field)
        )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        out = check_writable_dir(args.out)
        options = {k: v for k, v in vars(args).items() if k != "out"}
        result = train(HardwareTrainConfig(**options))
    except FingerRLError as exc:
        print(f"error: {exc}")
        return 2
    result["imitation"].save(Path(out) / "imitation.pt", stages=result["stages"])
    result["policy"].save(Path(out) / "hardware.pt", stages=result["stages"])
    atomic_write_text(Path(out) / "stages.json", strict_json(result["stages"], indent=1) + "\n")
    print(json.dumps({k: round(v["wall_s"], 1) for k, v in result["stages"].items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
