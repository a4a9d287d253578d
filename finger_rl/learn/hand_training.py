"""Training the learned hand controller: DART demonstrations, behaviour cloning, selection.

    finger-rl train --hand --seed 0 --out finger_rl/pretrained/hand_policy.pt

1. Label spread: a few clean computed-torque episodes give each joint's label spread, the unit
   of both the DART noise and the nets' outputs.
2. Demonstrations: `demo_hands` hand episodes side by side in HandTrajectoryVectorEnv, each at
   its own hand scale drawn from `scale_range` and each digit on its own selector (sinusoidal,
   linear or a random blend). Hand i executes the computed-torque action plus white noise of
   `noise` x i / (demo_hands - 1) label spreads, off for the first 20 steps (every long finger
   sits on its lower edge) and faded out over the last 30; the label is always the clean
   action at the state reached (DART). The demonstrator aims `margin` inside the edges: 3 mrad
   at the start, and at the end 10 mrad for the MCP and 20 for PIP and DIP, where the clones
   otherwise overshot the upper edges (measured: with 3 mrad most episodes failed between steps
   790 and 990; with 10 mrad on every joint one of 16 still did, a PIP/DIP leading its reference
   by 8 mrad; README). The margins cost tracking only in the last 70-100 ms of the paths.
3. Cloning: Adam on the mean squared error in label-spread units, minibatches drawn with the
   first 10 steps counted `start_repeats` times and the last 200 `end_repeats` times, the
   learning rate falling along a cosine to a tenth. Every `check_every` updates (and at the
   end) learned.HandPolicy is checked on evaluate.grid_check (8 hand scales x 2 selectors, one
   batched run), and the best, by (episodes completed, worst long-finger error, worst thumb
   error), is what is saved.
4. DAgger (Ross, Gordon and Bagnell, AISTATS 2011): `dagger_rounds` rounds of demo_hands // 2
   episodes driven by the clone (plus the same DART noise), labelled by the demonstrator at the
   states the clone reaches, then `dagger_updates` more updates on all the data. Off by
   default: measured, one round made the clone worse (the loss rose 50x on the clone's own
   off-path states, and 14 completed episodes of 16 became 10; README).
Seeded (numpy, torch), one torch thread: same seed, same weights.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from finger_rl.agents import hand_learned as learned
from finger_rl.control.hand_controllers import HandComputedTorqueController
from finger_rl.errors import ConfigError
from finger_rl.eval import hand_evaluate as he
from finger_rl.io import atomic_safe_save
from finger_rl.model import finger as fg
from finger_rl.model import hand as an
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.hand_env import HandTrajectoryVectorEnv

START_STEPS, NOISE_FREE_STEPS, NOISE_FADE_STEPS, END_STEPS = 10, 20, 30, 200


@dataclass(frozen=True)
class HandBCConfig:
    seed: int = 0
    demo_hands: int = 64  # demonstration episodes (whole hands), side by side
    # hand scales drawn for the demonstrations (a little beyond the goal's 0.9-1.25)
    scale_range: tuple = (0.86, 1.29)
    noise: float = 0.5  # DART noise of the noisiest demonstration, in label spreads
    # rad, the demonstrator's aim inside the long fingers' lower edges, and upper (MCP, PIP, DIP)
    margin: tuple = (3e-3, (10e-3, 20e-3, 20e-3))
    updates: int = 14000  # cloning updates (each: one minibatch for each net)
    batch_size: int = 512
    lr: float = 1e-3
    hidden: tuple = (256, 256)
    start_hands: int = 512  # extra clean episodes of the first START_STEPS steps only (see record)
    start_repeats: int = 8  # weight of each start sample, in the main and the extra episodes
    end_repeats: int = 6  # weight of the last END_STEPS steps, where the long fingers near their upper edges
    check_every: int = 1000
    # extra rounds of demo_hands // 2 episodes driven by the clone (DAgger), labelled by the demonstrator
    dagger_rounds: int = 0
    dagger_updates: int = 4000  # cloning updates after each DAgger round
    select: bool = True  # keep the best check (False: the last one, for comparison)
    ema: float = (
        0.9995  # the checked and saved nets are this exponential moving average of the trained ones (0: off)
    )
    dip_weight: float = (
        2.0  # loss weight of the long fingers' DIP, the joint whose errors ended most episodes
    )
    torch_threads: int = 1
    spread_hands: int = 8  # clean episodes that measure the label spreads (step 1)
    check_scales: tuple = he.EVAL_SCALES  # hand scales of each check (with both selectors)
    episode_steps: int = tr.EPISODE_STEPS  # length of the recorded episodes (shorter only in tests)

    def validate(self):
        if (
            self.demo_hands < 2
            or self.spread_hands < 2
            or self.updates < 1
            or self.batch_size < 1
            or self.check_every < 1
        ):
            raise ConfigError(
                "demo_hands and spread_hands >= 2, updates, batch_size and check_every >= 1 are needed"
            )
        lo, hi = self.scale_range
        if not (fg.SCALE_MIN <= lo <= hi <= fg.SCALE_MAX):
            raise ConfigError(
                f"scale_range must lie in [{fg.SCALE_MIN}, {fg.SCALE_MAX}], got {self.scale_range}"
            )
        return self


def _draw_selector(rng):
    r = rng.uniform()
    if r < 0.35:
        return "sinusoidal"
    if r < 0.7:
        return "linear"
    w = rng.uniform()
    return (w, 1.0 - w)


def _noise_ramp(k):
    return min(
        1.0, max(0.0, (k - NOISE_FREE_STEPS) / NOISE_FREE_STEPS), (tr.EPISODE_STEPS - k) / NOISE_FADE_STEPS
    )


def _weight(k, cfg):
    return (
        cfg.start_repeats if k < START_STEPS else cfg.end_repeats if k >= tr.EPISODE_STEPS - END_STEPS else 1
    )


def record(cfg, rng, n_hands, noise, drive=None, spread=None, steps=tr.EPISODE_STEPS):
    """n_hands episodes side by side, `steps` long. Returns (long x, long y, long weight,
    thumb x, thumb y, thumb weight): inputs, clean computed-torque labels (action units) and
    sample weights.

    Why the extra start episodes: every long finger starts on the lower edge of all three
    ranges, where the first action must be nearly exact (measured: a DIP action 0.003 off the
    demonstrator's at step 1 already takes the little finger out of its range). The start
    states depend only on the selector, the scale and the finger, so many short clean episodes
    cover them densely."""
    hands = [an.Hand(float(rng.uniform(*cfg.scale_range))) for _ in range(n_hands)]
    selectors = [{d: _draw_selector(rng) for d in an.DIGITS} for _ in range(n_hands)]
    env = HandTrajectoryVectorEnv(n_hands, selectors=selectors, scales=[h.scale for h in hands])
    ct = HandComputedTorqueController(hands=hands, selector=selectors, margin=cfg.margin)
    scales = np.array([[h.finger_scales[d] for d in an.DIGITS] for h in hands])
    level = noise * np.arange(n_hands)[:, None] / max(1, n_hands - 1)
    spread = np.ones(an.NQ) if spread is None else spread
    obs, _ = env.reset()
    alive = np.ones(n_hands, bool)
    out = {k: [] for k in ("lx", "ly", "lw", "tx", "ty", "tw")}
    for k in range(steps):
        labels = ct(obs)
        live = np.flatnonzero(alive)
        w = _weight(k, cfg)
        out["lx"].append(learned.long_features(obs[live], scales[live]).reshape(-1, learned.LONG_INPUTS))
        out["ly"].append(labels[live, an.DOF_SLICES["index"].start :].reshape(-1, 3))
        out["tx"].append(learned.thumb_features(obs[live], scales[live]))
        out["ty"].append(labels[live, an.DOF_SLICES["thumb"]])
        out["lw"].append(np.full(4 * live.size, w))
        out["tw"].append(np.full(live.size, w))
        executed = labels if drive is None else drive(obs, scales)
        executed = executed + _noise_ramp(k) * level * spread * rng.standard_normal((n_hands, an.NQ))
        obs, _, terminated, truncated, _ = env.step(np.where(alive[:, None], np.clip(executed, -1, 1), 0.0))
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    return tuple(np.concatenate(out[k]) for k in ("lx", "ly", "lw", "tx", "ty", "tw"))


def _fit_stats(net, x, y, groups):
    """Input standardization and per-(group, joint) output scales (label spread, sizes taken
    out by s^5) from the data."""
    net.in_mean.copy_(torch.as_tensor(x.mean(0), dtype=torch.float32))
    net.in_std.copy_(torch.as_tensor(np.maximum(x.std(0), 1e-6), dtype=torch.float32))
    y = y / x[:, net.scale_column : net.scale_column + 1] ** 5
    if groups == 1:
        net.out_scale.copy_(torch.as_tensor(np.maximum(y.std(0), 1e-4)[None], dtype=torch.float32))
    else:
        ids = x[:, 9:13].argmax(1)
        net.out_scale.copy_(
            torch.as_tensor(
                np.stack([np.maximum(y[ids == g].std(0), 1e-4) for g in range(groups)]), dtype=torch.float32
            )
        )


class _Cloner:
    """Adam on both nets over one growing data set; sampling by repeated indices. `averaged`
    holds the exponential moving averages of their weights (Polyak averaging), which are what
    the checks see: the trained weights jump from minibatch to minibatch, and whether a clone
    stays inside the ranges jumped with them (measured: 10, 1 and 2 of 16 episodes completed
    at three checks 1000 updates apart)."""

    def __init__(self, cfg, long_net, thumb_net, gen):
        self.cfg, self.gen = cfg, gen
        self.nets = (long_net, thumb_net)
        self.averaged = tuple(copy.deepcopy(n) for n in self.nets)
        self.opts = [torch.optim.Adam(n.parameters(), lr=cfg.lr) for n in self.nets]
        self.joint_weights = (torch.tensor([1.0, 1.0, cfg.dip_weight]), torch.ones(4))
        self.data = None

    def set_data(self, lx, ly, lw, tx, ty, tw):
        def pack(x, y, w):
            return (
                torch.as_tensor(x, dtype=torch.float32),
                torch.as_tensor(y, dtype=torch.float32),
                torch.as_tensor(np.repeat(np.arange(len(x)), w.astype(int))),
            )

        self.data = (pack(lx, ly, lw), pack(tx, ty, tw))

    def update(self, lr):
        losses = []
        for net, avg, opt, weights, (x, y, index) in zip(
            self.nets, self.averaged, self.opts, self.joint_weights, self.data, strict=True
        ):
            for group in opt.param_groups:
                group["lr"] = lr
            pick = index[torch.randint(len(index), (self.cfg.batch_size,), generator=self.gen)]
            xb, yb = x[pick], y[pick]
            loss = (weights * (net.normalized(xb) - yb / net.group_scale(xb)) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            with torch.no_grad():
                decay = self.cfg.ema
                for pa, p in zip(avg.parameters(), net.parameters(), strict=True):
                    pa.mul_(decay).add_(p, alpha=1.0 - decay)
            losses.append(float(loss.detach()))
        return losses


def _key(check):
    return (check["completed"], -check["worst_long_mm"], -check["worst_thumb_mm"])


def train(cfg: HandBCConfig, out_path, log=print) -> learned.HandPolicy:
    """Train, select and save (atomically) the hand policy; returns it."""
    cfg = cfg.validate()
    start = time.perf_counter()
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    clean = record(cfg, rng, cfg.spread_hands, 0.0, steps=cfg.episode_steps)
    spread = np.concatenate([clean[4].std(0), np.tile(clean[1].std(0), 4)])
    data = record(cfg, rng, cfg.demo_hands, cfg.noise, spread=spread, steps=cfg.episode_steps)
    starts = record(cfg, rng, cfg.start_hands, 0.0, steps=START_STEPS + 2)
    data = tuple(np.concatenate(parts) for parts in zip(clean, data, starts, strict=True))
    log(
        f"demonstrations: {len(data[3])} hand steps ({cfg.demo_hands + cfg.spread_hands} "
        f"episodes, {cfg.start_hands} starts) in {time.perf_counter() - start:.1f} s"
    )
    long_net, thumb_net = learned.make_nets(cfg.hidden)
    _fit_stats(long_net, data[0], data[1], 4)
    _fit_stats(thumb_net, data[3], data[4], 1)
    cloner = _Cloner(cfg, long_net, thumb_net, gen)
    policy = learned.HandPolicy(*cloner.averaged)  # what is checked, driven (DAgger) and saved
    cloner.set_data(*data)
    best, checks = None, []
    total = cfg.updates + cfg.dagger_updates * cfg.dagger_rounds
    done = 0
    for round_ in range(cfg.dagger_rounds + 1):
        if round_:
            extra = record(
                cfg,
                rng,
                max(2, cfg.demo_hands // 2),
                cfg.noise,
                drive=policy.act,
                spread=spread,
                steps=cfg.episode_steps,
            )
            data = tuple(np.concatenate([a, b]) for a, b in zip(data, extra, strict=True))
            cloner.set_data(*data)
            log(f"DAgger round {round_}: {len(extra[3])} hand steps driven by the clone")
        n_updates = cfg.dagger_updates if round_ else cfg.updates
        for u in range(1, n_updates + 1):
            done += 1
            lr = cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * done / total)))
            losses = cloner.update(lr)
            if u % cfg.check_every == 0 or u == n_updates:
                check = he.grid_check(policy.act, scales=cfg.check_scales)
                row = {
                    "updates": done,
                    "loss_long": losses[0],
                    "loss_thumb": losses[1],
                    "completed": check["completed"],
                    "episodes": check["episodes"],
                    "worst_long_mm": check["worst_long_mm"],
                    "worst_thumb_mm": check["worst_thumb_mm"],
                }
                kept = best is None or _key(check) > best[0] or not cfg.select
                if kept:
                    best = (
                        _key(check),
                        done,
                        *({k: v.clone() for k, v in n.state_dict().items()} for n in cloner.averaged),
                    )
                checks.append({**row, "kept": kept})
                log(
                    f"updates {done:6d}  loss {losses[0]:.4f} / {losses[1]:.4f}  "
                    f"completed {check['completed']}/{check['episodes']}  "
                    f"worst long {check['worst_long_mm']:.3f} mm, thumb "
                    f"{check['worst_thumb_mm']:.3f} mm{'  (best so far)' if kept else ''}  "
                    f"[{time.perf_counter() - start:.0f} s]"
                )
    policy.long_net.load_state_dict(best[2])
    policy.thumb_net.load_state_dict(best[3])
    policy.info = {
        "config": asdict(cfg),
        "kept_after_updates": best[1],
        "checks": checks,
        "train_seconds": time.perf_counter() - start,
    }
    atomic_safe_save(out_path, policy.state())  # numpy values packed: learned.load reads it safely
    policy.source = str(out_path)
    log(f"kept the check after {best[1]} updates; wrote {out_path} ({time.perf_counter() - start:.0f} s)")
    return policy
