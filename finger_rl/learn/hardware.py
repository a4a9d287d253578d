"""Training the hardware policy (finger_rl.agents.hardware_policy): imitation of computed-torque-hw,
then TD3 (or DDPG, or more imitation) on the residual with keep-best on a held-out validation set,
in the vector env under hardware randomisation.

    result = train(HardwareTrainConfig(seed=0))      # {"policy", "imitation", "stages"}
    result["policy"].save("runs/hardware.pt")

Every episode batch is N fingers of `gymnasium.make_vec` (finger_rl.tasks.fleet), each drawn by
hardware_case: a blend of the two paths, an observation delay of 0-5 steps, a lag of 0-20 ms,
Coulomb friction of 0-5 mN m per joint, masses x[0.7, 1.3] per phalanx (a quarter at a corner of
that cube), gravity turned in the plane (half the fingers), physiological damping and up to twice
its stiffness (a third each), and a scale in [0.9, 1.25] (a third); with `inertias`, the phalanx
inertias scaled by the masses' factors. The policy is told the delay, the lag and the scale.

Teacher and RL episodes are `horizon` steps (64): the residual is gated to the first 30 ms + lag
(agents.hardware_policy.residual_gate), so the steps after it teach nothing.

(a) Imitation: computed-torque-hw (told the delay, the lag and the passive joints) drives the
fingers; the policy's memory follows the same commands, and the label of each step is the residual
that would make the policy's command the teacher's (its torque after the lag minus the base's,
clipped to the residual's reach). The samples of the episodes the teacher keeps in range, in the
gate's window, are the data; the net's input standardisation is set from them and the net is fitted
to them (squared error in units of the reach).

(b) After imitation, one of LEARNERS for `rl_batches` rounds, each followed by a check on a held-out
validation set (validation_cases: 32 hardware draws of their own random stream, 200 steps each,
scored by the mean waypoint error with a failure counted 10 mm); the kept policy is the best
checked one, the imitation warm start included. "td3": the project's TD3
(finger_rl.agents.td3.TD3, its update, twin critics, target smoothing, delayed actor and the TD3+BC
anchor on the imitation data), its actor the residual net and its critics small MLPs; "ddpg": the
project's DDPG update the same way; "imitation": one more teacher batch per round and a refit on
all the data. The RL reward is shaped: each step 1 - min(e, 2) with e the fingertip error in mm (a
survival term: with the failure mask, a step survived is worth up to 1, so leaving the range early
is never optimal, as it is with the paper's reward: CALIBRATION.md), and -10 at a failure (masked:
no bootstrap). Exploration: Gaussian noise of `exploration` times the residual's reach, gated as
the residual is. The time to goal (goal_met) is the first check with as many validation episodes
kept in range as computed-torque-hw and a score within 10 % or 0.05 mm of its.

The base (`base`, agents.hardware_policy.BASES) is computed-torque-hw without its edge guard by
default; "computed-torque" is the shipped generalist's base, which knows nothing of the delay or the
lag, with a residual that acts all episode (labels: the teacher's command minus the base's). For it,
`dagger_batches` imitation rounds follow the teacher's batches: the student drives, the teacher
(HardwareComputedTorqueController.follow keeping its lag state on the student's commands) labels
every step before a failure, and the net is refit on all the data; the "imitation" learner's rounds
are then DAgger rounds too. start_weight draws an episode's first start_s that many times as often
in each fit (1: uniformly).

Seeded: the same config gives the same weights on one machine (torch on one thread).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass
from types import SimpleNamespace

import numpy as np
import torch
from torch import nn

from finger_rl.agents.base import Agent
from finger_rl.agents.ddpg import DDPG
from finger_rl.agents.hardware_policy import (
    BASES,
    CT_BASE,
    DEFAULT_BASE,
    HIDDEN,
    PREDICTED_BASE,
    HardwarePolicy,
    ResidualNet,
    features_of,
    memory_for,
    memory_of,
    residual_gate,
    residual_of,
)
from finger_rl.agents.td3 import TD3
from finger_rl.control.hardware import HardwareComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr

PHYSIOLOGICAL_STIFFNESS = np.array(fg.PASSIVE_PRESETS["physiological"]["stiffness"])
SURVIVAL, FAILURE_REWARD = 1.0, -10.0


LEARNERS = ("td3", "ddpg", "imitation")
FAILURE_MM = 10.0  # a failed validation episode's error in the score


@dataclass
class HardwareTrainConfig:
    seed: int = 0
    fingers: int = 16  # fingers per episode batch
    horizon: int = 64  # steps of each teacher and RL episode: the residual acts in the first 60 at most
    teacher_batches: int = 8  # imitation episode batches (of `fingers` each)
    bc_updates: int = 6000
    bc_lr: float = 1e-3
    under_weight: float = 1.0  # the fit's weight on falling short of a label (10 was measured worse)
    batch_size: int = 256
    learner: str = "td3"  # after imitation: "td3", "ddpg", or "imitation" (more teacher batches instead)
    rl_batches: int = 12  # rounds after imitation: RL episode batches, or teacher batches for "imitation"
    updates_per_step: int = 4  # RL updates per vector-env step
    round_updates: int = 750  # "imitation": fit updates per round, on all the data so far
    actor_lr: float = 3e-5
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005
    exploration: float = 0.1  # Gaussian noise std, fraction of the residual's reach
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    bc_weight: float = 10.0  # the TD3+BC anchor on the imitation data (0: none)
    critic_warmup: int = 500  # RL updates of the critic alone before the actor moves
    validation_fingers: int = 32  # held-out hardware draws, checked after imitation and each round
    validation_horizon: int = 200
    base: str = DEFAULT_BASE  # the policy's base (agents.hardware_policy.BASES)
    hidden: tuple = HIDDEN  # the residual net's hidden layers
    start_weight: float = 1.0  # the fit draws the rows of an episode's first start_s this many times as often
    start_s: float = 0.02
    dagger_batches: int = 0  # imitation batches after the teacher's in which the student drives
    inertias: bool = False  # each draw's phalanx inertias scaled with its masses (hardware_case)

    def check(self):
        for name in (
            "fingers",
            "horizon",
            "batch_size",
            "updates_per_step",
            "policy_delay",
            "validation_fingers",
            "validation_horizon",
        ):
            if int(getattr(self, name)) < 1:
                raise FingerRLError(f"{name} must be at least 1, got {getattr(self, name)!r}")
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise FingerRLError(f"hidden must be one or more layer sizes of at least 1, got {self.hidden!r}")
        if not (self.start_weight > 0 and self.start_s >= 0):
            raise FingerRLError(
                f"start_weight must be > 0 and start_s >= 0, got {self.start_weight!r}, {self.start_s!r}"
            )
        if self.base not in BASES:
            raise FingerRLError(f"base must be one of {', '.join(BASES)}, got {self.base!r}")
        if self.base == PREDICTED_BASE and (
            self.teacher_batches or self.dagger_batches or self.learner == "imitation"
        ):
            raise FingerRLError(
                f"base {PREDICTED_BASE!r} has no teacher: train it with finger_rl.learn.predictor"
            )
        for name in (
            "teacher_batches",
            "bc_updates",
            "rl_batches",
            "critic_warmup",
            "round_updates",
            "dagger_batches",
        ):
            if int(getattr(self, name)) < 0:
                raise FingerRLError(f"{name} must be at least 0, got {getattr(self, name)!r}")
        for name in ("horizon", "validation_horizon"):
            if not 1 <= getattr(self, name) <= tr.EPISODE_STEPS:
                raise FingerRLError(f"{name} must be in [1, {tr.EPISODE_STEPS}], got {getattr(self, name)!r}")
        if not isinstance(self.inertias, bool):
            raise FingerRLError(f"inertias must be True or False, got {self.inertias!r}")
        if self.learner not in LEARNERS:
            raise FingerRLError(f"learner must be one of {', '.join(LEARNERS)}, got {self.learner!r}")
        return self


def hardware_case(rng, inertias=False) -> dict:
    """One finger of the training randomisation (module docstring): fleet's finger options. With
    `inertias`, the phalanx inertias carry the same factors as the masses (no further draws)."""
    w = float(rng.uniform(0.0, 1.0))
    case = {
        "selector": (w, 1.0 - w),
        "observation_delay": int(rng.integers(0, 6)),
        "action_lag": float(rng.uniform(0.0, 20.0)) if rng.random() < 0.75 else 0.0,
        "joint_friction": tuple(rng.uniform(0.0, 5e-3, 3).tolist()),
        "mass_factors": tuple(rng.uniform(0.7, 1.3, 3).tolist()),  # (a quarter at a corner: below)
        "gravity_angle": float(rng.uniform(-math.pi, math.pi)) if rng.random() < 0.5 else 0.0,
        "scale": float(rng.uniform(0.9, 1.25)) if rng.random() < 1 / 3 else 1.0,
    }
    if rng.random() < 1 / 4:  # a corner of the mass range, where the base fails at step 1
        case["mass_factors"] = tuple(float(m) for m in rng.choice([0.7, 1.3], 3))
    if rng.random() < 1 / 3:
        case["damping"] = "physiological"
    if rng.random() < 1 / 3:
        case["stiffness"] = tuple((rng.uniform(0.0, 2.0) * PHYSIOLOGICAL_STIFFNESS).tolist())
    if inertias:
        case["inertia_factors"] = case["mass_factors"]
    return case


def step_reward(batch, alive_before) -> tuple:
    """(reward (N,), failed (N,) bool) of the step just taken (module docstring)."""
    k = batch.k - 1
    err = np.linalg.norm(batch.tips[:, k] - batch.targets[:, k], axis=1) * 1e3
    failed = alive_before & ~batch.alive
    reward = SURVIVAL - np.minimum(np.nan_to_num(err, nan=2.0), 2.0)
    return np.where(failed, FAILURE_REWARD, reward), failed


# -- (a) imitation ------------------------------------------------------------------------------------
def teachers_for(cases, scales, delays, lags) -> list:
    """computed-torque-hw for each of `cases`, told its scale, delay, lag and passive joints."""
    return [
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


def teacher_data(
    cases, seed, horizon=tr.EPISODE_STEPS, only_kept=False, base=DEFAULT_BASE, student=None, reach=None
) -> tuple:
    """(features (M, F), residual labels (M, 3), metrics per finger) of computed-torque-hw driving
    `cases` (module docstring, (a)); the steps before each finger's failure (only_kept: only the
    fingers the teacher keeps in range for the horizon). With `student` (a ResidualNet of `base`),
    DAgger: the student's policy drives and the teacher, following the student's commands, only
    labels each step. reach: the labels' clip (default the base's residual reach)."""
    batch = fleet.episodes(cases, seed, horizon)
    scales, delays, lags = batch.told()
    teachers = teachers_for(cases, scales, delays, lags)
    memory = memory_of(base)(scales, delays, lags)
    reach = ResidualNet(base=base).action_scale.numpy().astype(float) if reach is None else reach
    xs, ys, ids = [], [], []
    while not batch.done:
        alive = batch.alive.copy()
        ids.append(np.nonzero(alive)[0])
        x = memory.features(batch.obs)
        commands = np.array(
            [t(o) if a else np.zeros(3) for t, o, a in zip(teachers, batch.obs, alive, strict=True)]
        )
        label = memory.label(commands, reach)
        xs.append(x[alive])
        ys.append(label[alive])
        if student is None:
            memory.commit(commands)
        else:
            commands = memory.command(residual_of(student, x))
            for t, c, a in zip(teachers, commands, alive, strict=True):
                if a:
                    t.follow(c)
        batch.step(commands)
    batch.env.close()
    x, y, ids = np.concatenate(xs), np.concatenate(ys), np.concatenate(ids)
    if only_kept:
        keep = batch.alive[ids]
        x, y = x[keep], y[keep]
    return x, y, batch.metrics()


def fit(net, x, y, updates, batch_size, lr, rng, under_weight=1.0, sample_weight=None) -> float:
    """Squared error of the net's residual on labels y, in units of its reach, an error that falls
    short of a label (toward zero or past it) weighted under_weight times; the rows drawn with
    probability proportional to sample_weight (None: uniformly); returns the last loss."""
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    xt, yt = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
    cumulative = None if sample_weight is None else np.cumsum(np.asarray(sample_weight, float))
    loss = torch.zeros(())
    for k in range(updates):
        if k == int(0.75 * updates):
            for group in opt.param_groups:
                group["lr"] = lr * 0.1
        if cumulative is None:
            idx = torch.as_tensor(rng.integers(0, len(xt), batch_size))
        else:
            draw = rng.uniform(0.0, cumulative[-1], batch_size)
            idx = torch.as_tensor(np.minimum(np.searchsorted(cumulative, draw, side="right"), len(xt) - 1))
        err = net(xt[idx]) - yt[idx]
        weight = torch.where(err * yt[idx] < 0, under_weight, 1.0)
        loss = (weight * (err / net.action_scale) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


# -- (b) TD3 ------------------------------------------------------------------------------------------
class ResidualCritic(nn.Module):
    """Q(x, r): the features (standardised as the actor's: x_shift, x_scale, copied by the agents)
    and the residual (in units of its reach) -> 128 -> 128 -> 1."""

    def __init__(self, n_inputs, action_scale):
        super().__init__()
        self.register_buffer("action_scale", torch.as_tensor(action_scale, dtype=torch.float32).clone())
        self.register_buffer("x_shift", torch.zeros(n_inputs))
        self.register_buffer("x_scale", torch.ones(n_inputs))
        self.body = nn.Sequential(
            nn.Linear(n_inputs + 3, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, 1)
        )

    def forward(self, x, action):
        return self.body(torch.cat([(x - self.x_shift) / self.x_scale, action / self.action_scale], dim=1))


def critics_of(actor, n) -> list:
    """n ResidualCritics standardising their inputs as the actor does."""
    out = [ResidualCritic(actor.n_inputs, actor.action_scale) for _ in range(n)]
    for c in out:
        c.x_shift.copy_(actor.x_shift)
        c.x_scale.copy_(actor.x_scale)
    return out


class ResidualTD3(TD3):
    """finger_rl.agents.td3.TD3 (its update, unchanged) on the residual net and ResidualCritic."""

    def __init__(self, config, actor: ResidualNet):
        Agent.__init__(self, config)
        self.actor = actor
        self.actor_target = actor.copy_empty()
        self.critic, self.critic_target, self.critic2, self.critic2_target = critics_of(actor, 4)
        self.critics = [self.critic, self.critic2]
        self.critic_pairs = [(self.critic_target, self.critic), (self.critic2_target, self.critic2)]
        for target, source in [*self.critic_pairs, (self.actor_target, self.actor)]:
            target.load_state_dict(source.state_dict())
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_opt = torch.optim.Adam(
            [p for m in self.critics for p in m.parameters()], lr=config.critic_lr
        )


class ResidualDDPG(DDPG):
    """finger_rl.agents.ddpg.DDPG (its update, unchanged) on the residual net and one ResidualCritic."""

    def __init__(self, config, actor: ResidualNet):
        Agent.__init__(self, config)
        self.actor = actor
        self.actor_target = actor.copy_empty()
        self.critic, self.critic_target = critics_of(actor, 2)
        self.critics, self.critic_pairs = [self.critic], [(self.critic_target, self.critic)]
        self.target_pairs = self.critic_pairs + [(self.actor_target, self.actor)]
        for target, source in self.target_pairs:
            target.load_state_dict(source.state_dict())
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr)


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
    memory = memory_for(agent.actor, *batch.told())
    reach = agent.actor.action_scale.numpy().astype(float)
    pending = None  # (rows, x, a, r) of the last step, waiting for their next features
    returns = np.zeros(len(cases))
    while not batch.done:
        alive = batch.alive.copy()
        x = memory.features(batch.obs)
        if pending is not None:
            rows, px, pa, pr = pending
            replay.add(px[rows], pa[rows], pr[rows], x[rows], 0.0)
        noise = (
            torch.randn((len(cases), 3), generator=torch_gen).numpy()
            * cfg.exploration
            * reach
            * gate_of(x, agent.actor.base)
        )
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


# -- validation, the learners and keep-best ------------------------------------------------------------
def validation_cases(seed, n, inertias=False) -> list:
    """n hardware draws held out from training (their own random stream of the seed)."""
    rng = np.random.default_rng([int(seed), 1])
    return [hardware_case(rng, inertias) for _ in range(n)]


def validate(policy, cases, horizon, seed=0) -> dict:
    """One deterministic episode of `horizon` steps per case for a HardwarePolicy (or, given a
    function of the batch that returns one, anything with its `batched` form): {"survived": the
    episodes kept in range, "score": the mean over the cases of the mean waypoint error, mm, a
    failure counted FAILURE_MM}."""

    class Controller:
        def start(self, batch):
            source = policy if isinstance(policy, HardwarePolicy) else policy(batch)
            self.act_n = source.batched(*batch.told())

        def act(self, batch, obs):
            return self.act_n(obs)

    rows = fleet.run(cases, Controller(), seed=seed, horizon=horizon)
    kept = [m["failure_step"] is None for m in rows]
    errors = [  # (a horizon shorter than the first waypoint: no error to count)
        (m["mean_mm"] if math.isfinite(m["mean_mm"]) else 0.0) if ok else FAILURE_MM
        for m, ok in zip(rows, kept, strict=True)
    ]
    return {"survived": int(sum(kept)), "score": float(np.mean(errors))}


class Teachers:
    """computed-torque-hw for each of `cases` (told its delay, lag, scale and passive joints), in the
    batched form validate() drives: Teachers(cases)(batch).batched(...) -> (N, 8) -> (N, 3)."""

    def __init__(self, cases):
        self.cases = cases

    def __call__(self, batch):
        return self

    def batched(self, scales, delays, lags):
        teachers = teachers_for(self.cases, scales, delays, lags)
        return lambda obs: np.array([t(o) for t, o in zip(teachers, obs, strict=True)])


def goal_met(check, bar) -> bool:
    """The time-to-goal bar: as many validation episodes kept in range as computed-torque-hw, and a
    score worse than its by no more than 10 % or 0.05 mm (whichever is larger)."""
    return check["survived"] >= bar["survived"] and check["score"] <= max(
        1.1 * bar["score"], bar["score"] + 0.05
    )


def gate_of(x, base=DEFAULT_BASE) -> np.ndarray:
    """The residual gate (N, 1) of feature rows x (agents.hardware_policy.residual_gate; 1 for the
    "computed-torque" base, whose residual acts all episode)."""
    if base == CT_BASE:
        return np.ones((len(x), 1))
    names = features_of(base)
    with torch.no_grad():
        t = torch.as_tensor(x[:, names.index("time")], dtype=torch.float32)
        lag = torch.as_tensor(x[:, names.index("lag")] * 20.0, dtype=torch.float32)
        return residual_gate(t, lag).numpy().astype(float)


def collect(cfg, rng, seed, batches, student=None) -> tuple:
    """`batches` teacher episode batches of fresh hardware draws: (features, labels) of the gated
    steps, and the episodes the teacher kept in range. With `student`, DAgger batches (teacher_data):
    the student drives, every step before a failure is labelled, and the count is the student's."""
    xs, ys, done = [np.zeros((0, len(features_of(cfg.base))))], [np.zeros((0, 3))], 0
    for b in range(batches):
        cases = [hardware_case(rng, cfg.inertias) for _ in range(cfg.fingers)]
        x, y, rows = teacher_data(
            cases, seed + b, cfg.horizon, only_kept=student is None, base=cfg.base, student=student
        )
        keep = gate_of(x, cfg.base)[:, 0] > 0  # (only these rows can move the fit)
        xs.append(x[keep])
        ys.append(y[keep])
        done += sum(m["failure_step"] is None for m in rows)
    return np.concatenate(xs), np.concatenate(ys), done


def start_weights(cfg, x):
    """The fit's sample weights of feature rows x: start_weight in an episode's first start_s (where
    an error at the launch from the range edges costs the episode), 1 after (None when all are 1)."""
    if cfg.start_weight == 1.0:
        return None
    return np.where(x[:, features_of(cfg.base).index("time")] < cfg.start_s, cfg.start_weight, 1.0)


def make_agent(name, cfg, net):
    return (ResidualTD3 if name == "td3" else ResidualDDPG)(agent_config(cfg), net)


def learn(name, cfg, net, demos, check, log=print) -> dict:
    """The rounds after imitation of learner `name` (LEARNERS) from the imitation weights in net:
    after each, check(policy) on the validation set; keeps the best checked weights (the warm start
    included, the earliest of equal scores). {"policy", "checks", "updates", "wall_s"}."""
    rng = np.random.default_rng([cfg.seed, 2, LEARNERS.index(name)])
    torch_gen = torch.Generator().manual_seed(cfg.seed * 10 + LEARNERS.index(name))
    start = time.perf_counter()
    net = copy.deepcopy(net)
    best = (math.inf, None)

    def checked(updates, samples):
        row = check(HardwarePolicy(net.eval()))
        row.update(round=len(checks), updates=updates, samples=samples, wall_s=time.perf_counter() - start)
        checks.append(row)
        net.train()
        return row

    checks = []
    checked(0, len(demos[0]))
    best = (checks[0]["score"], copy.deepcopy(net.state_dict()))
    agent, replay, xs, ys, updates = None, None, [demos[0]], [demos[1]], 0
    if name != "imitation":
        agent = make_agent(name, cfg, net)
        replay = Replay(max(cfg.rl_batches * cfg.fingers * cfg.horizon, 1), net.n_inputs)
    for b in range(cfg.rl_batches):
        if agent is None:  # (a DAgger round when the imitation stage has them)
            student = copy.deepcopy(net).eval() if cfg.dagger_batches else None
            x, y, _ = collect(cfg, rng, cfg.seed * 1000 + 700 + 10 * b, 1, student)
            xs.append(x)
            ys.append(y)
            fit(
                net,
                np.concatenate(xs),
                np.concatenate(ys),
                cfg.round_updates,
                cfg.batch_size,
                cfg.bc_lr * 0.3,
                rng,
                cfg.under_weight,
                start_weights(cfg, np.concatenate(xs)),
            )
            updates += cfg.round_updates
            row = checked(updates, sum(len(x) for x in xs))
        else:
            cases = [hardware_case(rng, cfg.inertias) for _ in range(cfg.fingers)]
            rl_batch(agent, replay, demos, cases, cfg.seed * 1000 + 500 + b, cfg, rng, torch_gen)
            updates = agent.updates
            row = checked(updates, replay.size)
        log(
            f"{name} round {b + 1}: validation {row['survived']} kept, score {row['score']:.4f} mm, "
            f"{updates} updates"
        )
        if row["score"] < best[0]:
            best = (row["score"], copy.deepcopy(net.state_dict()))
    net.load_state_dict(best[1])
    return {
        "policy": HardwarePolicy(net.eval()),
        "checks": checks,
        "updates": updates,
        "wall_s": time.perf_counter() - start,
    }


def train(cfg: HardwareTrainConfig, log=print, learners=None) -> dict:
    """Imitation, then each of `learners` (default: cfg.learner) from its weights (module docstring):
    {"imitation": the policy after imitation, "policy": the first learner's kept policy, "stages":
    wall seconds and figures of each, "runs": per learner its kept policy, its validation checks
    (wall_s from the start of training) and the time to the goal (goal_met), or None}."""
    cfg.check()
    learners = [cfg.learner] if learners is None else list(learners)
    for name in learners:
        if name not in LEARNERS:
            raise FingerRLError(f"learner must be one of {', '.join(LEARNERS)}, got {name!r}")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = ResidualNet(hidden=tuple(int(h) for h in cfg.hidden), base=cfg.base)
    stages = {}
    start = time.perf_counter()
    x, y, done = collect(cfg, rng, cfg.seed * 1000, cfg.teacher_batches)
    demos = (x, y)
    teacher_s = time.perf_counter() - start
    loss = float("nan")
    if len(x):
        net.standardise(x)
        loss = fit(
            net,
            *demos,
            cfg.bc_updates,
            cfg.batch_size,
            cfg.bc_lr,
            rng,
            cfg.under_weight,
            start_weights(cfg, x),
        )
    dagger, teacher_samples = [], len(x)
    for b in range(cfg.dagger_batches):  # the student drives, the teacher labels, refit on all
        dx, dy, kept = collect(cfg, rng, cfg.seed * 1000 + 300 + 10 * b, 1, copy.deepcopy(net).eval())
        x, y = np.concatenate([x, dx]), np.concatenate([y, dy])
        loss = fit(
            net,
            x,
            y,
            cfg.round_updates,
            cfg.batch_size,
            cfg.bc_lr * 0.3,
            rng,
            cfg.under_weight,
            start_weights(cfg, x),
        )
        dagger.append({"samples": len(dx), "student_kept": kept})
        log(f"dagger round {b + 1}: student kept {kept}/{cfg.fingers}, {len(x)} samples, loss {loss:.4f}")
    demos = (x, y)
    stages["imitation"] = {
        "teacher_s": teacher_s,
        "wall_s": time.perf_counter() - start,
        "samples": len(x),
        "teacher_samples": teacher_samples,
        "teacher_completed": done,
        "loss": loss,
        "updates": (cfg.bc_updates if len(x) else 0) + cfg.round_updates * cfg.dagger_batches,
        "dagger": dagger,
    }
    log(
        f"imitation: {len(x)} samples, teacher {done}/{cfg.teacher_batches * cfg.fingers} kept in range, "
        f"loss {loss:.4f}, {stages['imitation']['wall_s']:.0f} s"
    )
    imitation = HardwarePolicy(copy.deepcopy(net).eval(), {"stage": "imitation", "config": asdict(cfg)})
    cases = validation_cases(cfg.seed, cfg.validation_fingers, cfg.inertias)
    t0 = time.perf_counter()
    bar = validate(Teachers(cases), cases, cfg.validation_horizon)
    bar["wall_s"] = time.perf_counter() - t0
    base = validate(HardwarePolicy.base_only(cfg.base), cases, cfg.validation_horizon)
    stages["validation"] = {
        "teacher": bar,
        "base": base,
        "fingers": len(cases),
        "horizon": cfg.validation_horizon,
    }
    log(
        f"validation: computed-torque-hw {bar['survived']} kept, {bar['score']:.4f} mm; "
        f"base {base['survived']}, {base['score']:.4f} mm"
    )

    def check(policy):
        return validate(policy, cases, cfg.validation_horizon)

    runs = {}
    for name in learners:
        run = learn(name, cfg, net, demos, check, log)
        imitation_s = stages["imitation"]["wall_s"]
        reached = next((c for c in run["checks"] if goal_met(c, bar)), None)
        run["goal"] = (
            None
            if reached is None
            else {
                "wall_s": imitation_s + reached["wall_s"],
                "round": reached["round"],
                "updates": reached["updates"],
            }
        )
        stage = "imitation+more" if name == "imitation" else f"imitation+{name}"
        run["policy"].info = {"stage": stage, "config": {**asdict(cfg), "learner": name}}
        runs[name] = run
    first = runs[learners[0]]
    stages["rl"] = {
        "learner": learners[0],
        "wall_s": first["wall_s"],
        "updates": first["updates"],
        "checks": first["checks"],
        "kept_round": int(np.argmin([c["score"] for c in first["checks"]])),
    }
    return {"imitation": imitation, "policy": first["policy"], "stages": stages, "runs": runs}


def write_run(out, policies: dict, stages: dict) -> None:
    """A training run's files in folder `out`: each of `policies` (file name -> HardwarePolicy) with
    the stages in its info, and stages.json; then the stages' wall seconds on one line."""
    import json
    from pathlib import Path

    from finger_rl.io import atomic_write_text, strict_json

    for name, policy in policies.items():
        policy.save(Path(out) / name, stages=stages)
    atomic_write_text(Path(out) / "stages.json", strict_json(stages, indent=1) + "\n")
    print(json.dumps({k: round(v["wall_s"], 1) for k, v in stages.items() if "wall_s" in v}))


def main(argv=None) -> int:
    """python -m finger_rl.learn.hardware --out DIR [--seed S] [--learner td3|ddpg|imitation]
    [--base B] [--horizon H] [--teacher-batches B] [--dagger-batches B] [--rl-batches B]: trains both
    stages and writes DIR/imitation.pt and DIR/hardware.pt (the kept policy after the learner's
    rounds)."""
    import argparse

    from finger_rl.io import check_writable_dir

    parser = argparse.ArgumentParser(description="train the hardware policy (imitation, then TD3)")
    parser.add_argument("--out", required=True)
    for field in (
        "seed",
        "fingers",
        "horizon",
        "teacher_batches",
        "dagger_batches",
        "bc_updates",
        "rl_batches",
        "updates_per_step",
    ):
        parser.add_argument(
            f"--{field.replace('_', '-')}", type=int, default=getattr(HardwareTrainConfig, field)
        )
    parser.add_argument("--learner", choices=LEARNERS, default=HardwareTrainConfig.learner)
    parser.add_argument("--base", choices=(DEFAULT_BASE, CT_BASE), default=HardwareTrainConfig.base)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        out = check_writable_dir(args.out)
        options = {k: v for k, v in vars(args).items() if k != "out"}
        result = train(HardwareTrainConfig(**options))
    except FingerRLError as exc:
        print(f"error: {exc}")
        return 2
    write_run(out, {"imitation.pt": result["imitation"], "hardware.pt": result["policy"]}, result["stages"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
