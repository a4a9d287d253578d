"""Training the predictor policy: the hardware policy on base "computed-torque-predicted"
(finger_rl.agents.hardware_policy.PredictedMemory), whose learned parts are a state predictor
(finger_rl.agents.state_predictor) and a small torque residual.

    result = train(PredictorTrainConfig(seed=0))   # {"predictor", "policy", "runs", "stages"}
    result["policy"].save("runs/predictor/predictor.pt")

(a) The state predictor, by regression on the env's true state (the vector env's get_state(),
which a simulator has and a device has not): its target is the true state's difference from the
nominal Smith prior (hardware_policy.PredictedMemory). Its first data are `smith_batches` batches of
`fingers` hardware draws (finger_rl.learn.hardware.hardware_case), `horizon` steps (1000), driven
by the same base on the prior alone (engineered, no learning); the predictor is fitted to them
(`first_updates` Adam steps of `batch_size`, lr `lr`). Then `rounds` rounds: the predictor policy
drives `fingers` new draws, their steps join the data (the targets are the true states, whoever
drives), and it is refitted (`round_updates`, lr 0.3 `lr`). A fit skips the rows whipping toward a
failure (an observed speed over 20 rad/s, or a velocity difference over 20 rad/s).

(b) After it, each of `learners` ("td3", "ddpg"): the residual, its last layer zero (so the warm
start is the predictor policy), gated to the start window (30 ms + the lag, then a 10 ms fade:
agents.hardware_policy.residual_gate), trained by finger_rl.learn.hardware.learn (the project's
TD3 or DDPG update, the TD3+BC anchor toward zero on the warm start's own steps, keep-best on the
held-out validation set) in episodes of `rl.horizon` steps (rl_config); the predictor is frozen.

Seeded: the same config gives the same weights on one machine (torch on one thread).
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from finger_rl.agents import state_predictor as sp
from finger_rl.agents.hardware_policy import (
    CT_BASE,
    PREDICTED_BASE,
    HardwarePolicy,
    PredictedMemory,
    ResidualNet,
    memory_for,
)
from finger_rl.errors import FingerRLError
from finger_rl.learn import hardware as hw
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr

LEARNERS = ("td3", "ddpg")


def rl_config(seed=0, inertias=False) -> hw.HardwareTrainConfig:
    """The residual's RL settings: 64-step episodes of 16 draws (the residual acts in the first 60
    steps at most), 4 updates per vector-env step, Gaussian exploration of 0.2 of the reach, actor
    learning rate 1e-5, 12 rounds, each checked on 64 held-out draws of 200 steps. With `inertias`,
    every draw of the predictor's data, its RL and its validation has its phalanx inertias scaled
    with its masses (as the robustness table's mass rows have)."""
    return hw.HardwareTrainConfig(
        seed=seed,
        base=PREDICTED_BASE,
        horizon=64,
        rl_batches=12,
        updates_per_step=4,
        teacher_batches=0,
        exploration=0.2,
        actor_lr=1e-5,
        validation_fingers=64,
        inertias=bool(inertias),
    )


@dataclass
class PredictorTrainConfig:
    seed: int = 0
    fingers: int = 32  # hardware draws per predictor data batch
    horizon: int = tr.EPISODE_STEPS  # steps of each predictor data episode
    smith_batches: int = 4  # data batches driven on the Smith prior alone
    rounds: int = 6  # rounds in which the predictor policy drives
    first_updates: int = 8000
    round_updates: int = 2000
    batch_size: int = 512
    lr: float = 1e-3
    hidden: tuple = sp.HIDDEN
    rl: hw.HardwareTrainConfig = field(default_factory=rl_config)

    def check(self):
        for name in ("fingers", "smith_batches", "first_updates", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise FingerRLError(f"{name} must be at least 1, got {getattr(self, name)!r}")
        for name in ("rounds", "round_updates"):
            if int(getattr(self, name)) < 0:
                raise FingerRLError(f"{name} must be at least 0, got {getattr(self, name)!r}")
        if not 1 <= self.horizon <= tr.EPISODE_STEPS:
            raise FingerRLError(f"horizon must be in [1, {tr.EPISODE_STEPS}], got {self.horizon!r}")
        if not self.lr > 0:
            raise FingerRLError(f"lr must be > 0, got {self.lr!r}")
        hidden = self.hidden if isinstance(self.hidden, (tuple, list)) else ()
        if not hidden or any(not isinstance(h, int) or h < 1 for h in hidden):
            raise FingerRLError(f"hidden must be one or more layer sizes of at least 1, got {self.hidden!r}")
        if self.rl.base != PREDICTED_BASE:
            raise FingerRLError(f"rl.base must be {PREDICTED_BASE!r}, got {self.rl.base!r}")
        self.rl.check()
        return self


def driven(cases, seed, predictor=None, horizon=tr.EPISODE_STEPS) -> tuple:
    """(predictor inputs, targets, episodes kept in range) of `cases` driven by the base on the Smith
    prior alone, or with `predictor` by the predictor policy; the steps before each failure. The
    targets are the true states' difference from the prior (state_predictor.target_of)."""
    batch = fleet.episodes(cases, seed, horizon)
    memory = PredictedMemory(*batch.told(), predictor, prior=True)
    xs, ys = [], []
    zero = np.zeros((len(cases), 3))
    while not batch.done:
        alive, obs = batch.alive.copy(), batch.obs
        memory.features(obs)
        xs.append(memory.predictor_x[alive])
        ys.append(sp.target_of(memory.prior_state, *batch.state())[alive])
        batch.step(memory.command(zero))
    batch.env.close()
    kept = sum(m["failure_step"] is None for m in batch.metrics())
    return np.concatenate(xs), np.concatenate(ys), kept


def calm(x, y) -> np.ndarray:
    """The rows not whipping toward a failure (module docstring, (a))."""
    return (np.abs(x[:, 3:6]).max(1) < 2.0) & (np.abs(y[:, 3:]).max(1) < 10.0)


def standardise(net, x, y):
    """The predictor's input standardisation and output scale from its first data."""
    spread = x.std(0)
    net.x_shift.copy_(torch.as_tensor(x.mean(0)))
    net.x_scale.copy_(torch.as_tensor(np.where(spread > 1e-6, spread, 1.0)))
    moving = (np.abs(y).sum(1) > 0) & calm(x, y)
    spread = y[moving].std(0) if moving.sum() > 1 else np.ones(6)
    net.y_scale.copy_(torch.as_tensor(np.where(spread > 1e-9, spread, 1.0)))


def fit(net, x, y, updates, batch_size, lr, rng) -> float:
    """Squared error in units of the targets' spread (y_scale) on the calm rows; the last loss."""
    keep = calm(x, y)
    xt = torch.as_tensor(x[keep], dtype=torch.float32)
    yt = torch.as_tensor(y[keep], dtype=torch.float32)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    loss = torch.zeros(())
    for _ in range(updates):
        idx = torch.as_tensor(rng.integers(0, len(xt), batch_size))
        loss = (((net(xt[idx]) - yt[idx]) / net.y_scale) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


def warm_steps(net, cases, seed, horizon) -> np.ndarray:
    """The residual's feature rows of the warm start (net's policy, no exploration) driving `cases`."""
    batch = fleet.episodes(cases, seed, horizon)
    memory = memory_for(net, *batch.told())
    xs, zero = [], np.zeros((len(cases), 3))
    while not batch.done:
        alive = batch.alive.copy()
        xs.append(memory.features(batch.obs)[alive])
        batch.step(memory.command(zero))
    batch.env.close()
    return np.concatenate(xs)


def train(cfg: PredictorTrainConfig, log=print, learners=("td3",)) -> dict:
    """Stages (a) and (b) (module docstring): {"predictor": the policy after (a), "policy": the first
    learner's kept policy (the predictor policy without learners), "runs": per learner its kept
    policy, validation checks and wall time, "stages": wall seconds and figures}."""
    cfg.check()
    for name in learners:
        if name not in LEARNERS:
            raise FingerRLError(f"learner must be one of {', '.join(LEARNERS)}, got {name!r}")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = ResidualNet(base=PREDICTED_BASE, predictor_hidden=tuple(int(h) for h in cfg.hidden))
    predictor = sp.trainable(net.predictor)  # (its initial weights: the net's)
    start = time.perf_counter()
    xs, ys = [], []
    for b in range(cfg.smith_batches):
        cases = [hw.hardware_case(rng, cfg.rl.inertias) for _ in range(cfg.fingers)]
        x, y, _ = driven(cases, 1000 * cfg.seed + b, horizon=cfg.horizon)
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    standardise(predictor, x, y)
    loss = fit(predictor, x, y, cfg.first_updates, cfg.batch_size, cfg.lr, rng)
    rounds = []
    log(
        f"predictor: {len(x)} samples driven on the Smith prior, loss {loss:.4f}, "
        f"{time.perf_counter() - start:.0f} s"
    )
    for r in range(cfg.rounds):
        cases = [hw.hardware_case(rng, cfg.rl.inertias) for _ in range(cfg.fingers)]
        dx, dy, kept = driven(cases, 1000 * cfg.seed + 100 + r, predictor, cfg.horizon)
        x, y = np.concatenate([x, dx]), np.concatenate([y, dy])
        loss = fit(predictor, x, y, cfg.round_updates, cfg.batch_size, cfg.lr * 0.3, rng)
        rounds.append({"kept": kept, "samples": len(x), "loss": loss})
        log(
            f"predictor round {r + 1}: it kept {kept}/{cfg.fingers} in range, {len(x)} samples, "
            f"loss {loss:.4f}, {time.perf_counter() - start:.0f} s"
        )
    net.predictor = sp.frozen(predictor)
    stages = {"predictor": {"wall_s": time.perf_counter() - start, "samples": len(x), "rounds": rounds}}
    info = {"config": asdict(cfg)}
    warm = HardwarePolicy(copy.deepcopy(net).eval(), {"stage": "predictor", **info})
    rl = cfg.rl
    runs = {}
    if learners:
        t0 = time.perf_counter()
        demo_rng = np.random.default_rng([cfg.seed, 7])
        demo_x = warm_steps(
            net,
            [hw.hardware_case(demo_rng, rl.inertias) for _ in range(rl.fingers)],
            9000 + cfg.seed,
            rl.horizon,
        )
        net.standardise(demo_x)
        demos = (demo_x, np.zeros((len(demo_x), 3)))
        cases = hw.validation_cases(cfg.seed, rl.validation_fingers, rl.inertias)

        def check(policy):
            return hw.validate(policy, cases, rl.validation_horizon)

        base = hw.validate(HardwarePolicy.base_only(CT_BASE), cases, rl.validation_horizon)
        stages["validation"] = {"base": base, "fingers": len(cases), "horizon": rl.validation_horizon}
        stages["warm_s"] = time.perf_counter() - t0
        for name in learners:
            run = hw.learn(name, rl, net, demos, check, log)
            run["policy"].info = {"stage": f"predictor+{name}", **info, "learner": name}
            runs[name] = run
            stages[name] = {
                "wall_s": run["wall_s"],
                "updates": run["updates"],
                "checks": run["checks"],
                "kept_round": int(np.argmin([c["score"] for c in run["checks"]])),
            }
    policy = runs[learners[0]]["policy"] if learners else warm
    return {"predictor": warm, "policy": policy, "runs": runs, "stages": stages}


def main(argv=None) -> int:
    """python -m finger_rl.learn.predictor --out DIR [--seed S] [--rounds R] [--rl-batches B]
    [--learner td3|ddpg|none] [--inertias]: writes DIR/predictor.pt (after (a)), DIR/policy.pt (the
    learner's kept policy) and DIR/stages.json."""
    import argparse

    from finger_rl.io import check_writable_dir

    parser = argparse.ArgumentParser(description="train the predictor policy (state predictor, then TD3)")
    parser.add_argument("--out", required=True)
    for name in ("seed", "fingers", "smith_batches", "rounds", "first_updates", "round_updates"):
        parser.add_argument(
            f"--{name.replace('_', '-')}", type=int, default=getattr(PredictorTrainConfig, name)
        )
    parser.add_argument("--rl-batches", type=int, default=rl_config().rl_batches)
    parser.add_argument("--learner", choices=(*LEARNERS, "none"), default="td3")
    parser.add_argument(
        "--inertias", action="store_true", help="draw the phalanx inertias with the masses' factors"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        out = check_writable_dir(args.out)
        rl = rl_config(args.seed, args.inertias)
        rl.rl_batches = args.rl_batches
        skip = ("out", "rl_batches", "learner", "inertias")
        options = {k: v for k, v in vars(args).items() if k not in skip}
        learners = () if args.learner == "none" else (args.learner,)
        result = train(PredictorTrainConfig(**options, rl=rl), learners=learners)
    except FingerRLError as exc:
        print(f"error: {exc}")
        return 2
    hw.write_run(out, {"predictor.pt": result["predictor"], "policy.pt": result["policy"]}, result["stages"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
