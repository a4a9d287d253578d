"""Training the generalist: behaviour cloning of the robust demonstrator, DART noise, DAgger.

    python -m finger_rl.learn.imitation --seed 0 --out finger_rl/pretrained/generalist.pt

1. Draw fingers and selectors from the generalist's distribution (draw_case): constant blends over the
   whole simplex, random streams (ramps, swings, steps, piecewise-linear), scales 0.9-1.25, mass
   and inertia factors 0.75-1.25 per phalanx, damping and stiffness from 0 to the physiological
   presets, sensor noise up to 1.5 mrad (0.03 rad/s), observation delay 0 or 1 step. Each finger
   is a dict of the vector env's options, and every batch of them one
   `gymnasium.make_vec("finger_rl/FingerTrajectory-v0", ...)` env (finger_rl.tasks.fleet).
2. Record demonstrations of the demonstrator (finger_rl.control.demonstrator) driving each finger with
   DART noise on its actions (the demonstrator reads the finger from the env's episode values,
   env.variations, and the true state from env.get_state()); the student's input is what the
   finger's sensors emit plus what it keeps itself (finger_rl.agents.generalist.INPUTS), the label
   the demonstrator's action at the true state, minus the student's own base action for a
   residual student. The teacher is "nominal-masses": Table 1 masses (so its launch from the
   range edges is the robust nominal one, which no student can improve on without knowing the
   masses) with the finger's own damping and stiffness (which the student sees in its
   disturbance estimate).
3. Fit the student (MSE in units of the action scale), the first steps repeated START_REPEAT
   times and the last END_STEPS steps END_REPEAT times (the start and the end lie on the range
   edges), and the JUMP_STEPS steps after a selector jump jump_repeat times (the transient after
   a jump is rare in the data and decides the jumping rows of the table).
4. DAgger: the student drives (with a little noise), the demonstrator labels, the data grows.
5. Clone selection: every select_every updates, a noiseless check of the student over a fixed
   validation set (fixed fingers, streams and sensor seeds); the best (fewest failures, then the
   lowest waypoint plus half the final-point error) is kept.
Same seed => the same file, bit for bit (one torch thread, seeded NumPy and torch).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch

from finger_rl.agents.generalist import BASES, INPUTS, INPUTS_V1, Actor, BatchedStudent, save
from finger_rl.control.demonstrator import ACTION_SCALE, LAUNCH_S, MODELS, UPPER_MARGIN_RAD, Demonstrator
from finger_rl.errors import ConfigError, FingerRLError
from finger_rl.model import finger as fg
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr

PHYS = fg.PASSIVE_PRESETS["physiological"]
START_STEPS, START_REPEAT, END_STEPS, END_REPEAT = 30, 20, 150, 4
JUMP_STEPS = 80  # steps after a jump that are repeated GeneralistConfig.jump_repeat times in the fit
VALIDATION_SEED = 20261215
DART_SCALE = np.array([1.0, 0.3, 0.1])  # DART noise per joint, x dart: the distal is light


@dataclass
class GeneralistConfig:
    seed: int = 0
    # Table 1 masses + the finger's damping and stiffness (measured best with the disturbance input);
    # "nominal"; "true"
    demonstrator: str = "nominal-masses"
    demos: int = 512  # demonstration episodes
    dart: float = 0.08  # max DART noise, x action scale
    dagger_rounds: int = 3
    dagger_episodes: int = 256
    bc_updates: int = 10000
    round_updates: int = 4000
    batch: int = 512
    jump_repeat: int = 8  # how often the fit draws the JUMP_STEPS steps after a selector jump
    lr: float = 1e-3
    hidden: tuple = (128, 128, 128)
    select_every: int = 2500
    validation: int = 32
    nominal_fraction: float = 0.25
    mass_range: float = 0.25  # mass and inertia factors per phalanx U(1 - mass_range, 1 + mass_range)
    upper_margin: tuple = UPPER_MARGIN_RAD  # rad, the demonstrator's brake below the upper edges
    launch: tuple = LAUNCH_S  # s, the demonstrator's per-joint launch warp
    horizon: int = tr.EPISODE_STEPS  # steps per episode: fewer only for quick tests
    disturbance: bool = True  # the student reads its own disturbance estimate (generalist.INPUTS 26-28)
    # the student learns the teacher's action minus this base of its own (generalist.BASES,
    # EpisodeMemory.base; measured best)
    base: str = "computed-torque+disturbance"

    @classmethod
    def from_dict(cls, d):
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(
                f"unknown generalist config keys {sorted(unknown)}; use {', '.join(sorted(names))}"
            )
        out = cls(**{**d, **{k: tuple(d[k]) for k in ("hidden", "upper_margin", "launch") if k in d}})
        if out.demonstrator not in MODELS:
            raise ConfigError(f"demonstrator must be one of {', '.join(MODELS)}, got {out.demonstrator!r}")
        if out.base not in BASES:
            raise ConfigError(f"base must be one of {', '.join(BASES)}, got {out.base!r}")
        return out


def draw_stream(rng) -> np.ndarray:
    """A random selector: a constant blend (a third of the time) or a random stream (1000, 2)."""
    t = np.arange(1, tr.EPISODE_STEPS + 1) * tr.CONTROL_DT
    kind = rng.integers(0, 6)
    a, b = rng.uniform(0, 1, 2)
    if kind <= 1:
        ws = np.full_like(t, rng.choice([0.0, 0.25, 0.5, 0.75, 1.0]) if rng.uniform() < 0.3 else a)
    elif kind == 2:  # ramp
        t0, t1 = np.sort(rng.uniform(0, 1, 2))
        ws = a + (b - a) * np.clip((t - t0) / max(t1 - t0, 1e-3), 0, 1)
    elif kind == 3:  # swing
        period, phase = rng.uniform(0.2, 2.0), rng.uniform(0, 2 * np.pi)
        ws = a + (b - a) * 0.5 * (1 - np.cos(2 * np.pi * t / period + phase))
    elif kind == 4:  # step
        ws = np.where(t < rng.uniform(0.05, 0.95), a, b)
    else:  # piecewise linear through random knots
        knots = np.sort(rng.uniform(0, 1, int(rng.integers(2, 6))))
        ws = np.interp(t, np.concatenate([[0], knots, [1]]), rng.uniform(0, 1, knots.size + 2))
    return np.stack([ws, 1 - ws], 1)


def draw_case(rng, nominal_fraction=0.25, mass_range=0.25) -> dict:
    """One finger and selector from the training distribution (module docstring, item 1), as the
    vector env's options for one finger (finger_rl.tasks.fleet: "selector" and the variation
    options of finger_rl.sim.variations, fixed values)."""
    stream, scale = draw_stream(rng), float(rng.uniform(0.9, 1.25))
    if rng.uniform() < nominal_fraction:
        return {"selector": stream, "scale": scale}
    return {
        "selector": stream,
        "scale": scale,
        "mass_factors": tuple(rng.uniform(1 - mass_range, 1 + mass_range, 3)),
        "inertia_factors": tuple(rng.uniform(1 - mass_range, 1 + mass_range, 3)),
        "damping": tuple(rng.uniform() * np.array(PHYS["damping"])),
        "stiffness": tuple(rng.uniform() * np.array(PHYS["stiffness"])),
        "angle_noise": float(rng.uniform(0, 1.5e-3)),
        "velocity_noise": float(rng.uniform(0, 0.03)),
        "observation_delay": int(rng.integers(0, 2)),
    }


def validation_cases(n) -> list:
    rng = np.random.default_rng(VALIDATION_SEED)
    return [draw_case(rng) for _ in range(n)]


class _Recorder:
    """Drives a batch (the demonstrator with DART noise, or the student with a little noise)
    and records the student's inputs with the demonstrator's labels at the true state."""

    def __init__(self, demonstrator, student_actor, noise_levels, rng, base="none"):
        self.demo, self.rng, self.levels = demonstrator, rng, noise_levels
        self.student = student_actor  # the actor only
        # inputs and base only
        self.inputs = BatchedStudent(None, demonstrator.launch, demonstrator.margin, base)
        self.x, self.y, self.since_jump = [], [], []
        self.weights, self.steps_since = None, None

    def start(self, batch):
        self.demo.start(batch)
        self.inputs.start(batch)
        self.weights, self.steps_since = None, None

    def act(self, batch, obs):
        x = self.inputs.inputs(batch, obs)
        q, v = batch.state()
        label = self.demo.label(q, v, batch.k)
        own = self.inputs.memory.base if self.inputs.memory.residual else 0.0
        w = np.asarray(obs, float)[:, :2]
        if self.weights is None:
            self.steps_since = np.full(len(w), JUMP_STEPS)
        else:
            jumped = np.abs(w - self.weights).max(axis=1) > tr.JUMP
            self.steps_since = np.where(jumped, 0, self.steps_since + 1)
        self.weights = w
        self.since_jump.append(self.steps_since[batch.alive])
        self.x.append(x[batch.alive].astype(np.float32))
        self.y.append(((label - own)[batch.alive] / ACTION_SCALE).astype(np.float32))
        base = label if self.student is None else self.inputs.memory.action(self.student, x)
        k = batch.k
        ramp = (
            min(1.0, max(0.0, (k - 20) / 20), (tr.EPISODE_STEPS - k) / 100) if self.student is None else 1.0
        )
        a = np.clip(
            base + ramp * self.levels[:, None] * self.rng.standard_normal(base.shape) * DART_SCALE, -1, 1
        )
        self.inputs.advance(obs, a)
        return a


def collect(
    cases, demonstrator, rng, noise_levels, student_actor=None, horizon=tr.EPISODE_STEPS, base="none"
):
    """Data of every alive step of every case (inputs, labels in units of the action scale,
    step index) and the episodes' metrics; residual: labels minus the student's own base."""
    rec = _Recorder(demonstrator, student_actor, noise_levels, rng, base)
    metrics = fleet.run(cases, rec, seed=int(rng.integers(2**31)), horizon=horizon)
    steps = np.concatenate([np.full(len(x), k) for k, x in enumerate(rec.x)])
    return Data(np.concatenate(rec.x), np.concatenate(rec.y), steps, np.concatenate(rec.since_jump)), metrics


@dataclass
class Data:
    x: np.ndarray
    y: np.ndarray
    steps: np.ndarray
    since_jump: np.ndarray  # steps since the selector last jumped (JUMP_STEPS or more: none recent)

    def __add__(self, other):
        return Data(
            *(
                np.concatenate([a, b])
                for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other), strict=True)
            )
        )

    def __len__(self):
        return len(self.x)


def check(actor, cases, horizon=tr.EPISODE_STEPS, reference=(LAUNCH_S, UPPER_MARGIN_RAD)) -> dict:
    """The noiseless check: the student alone on the validation cases (fixed sensor seed), outside
    autograd (the same numbers)."""
    with torch.inference_mode():
        m = fleet.run(cases, BatchedStudent(actor, *reference), seed=VALIDATION_SEED, horizon=horizon)
    fails = sum(r["failure_step"] is not None for r in m)
    done = [r for r in m if r["completed"]]
    mean = float(np.mean([r["mean_mm"] for r in done])) if done else float("inf")
    final = float(np.mean([r["final_mm"] for r in done])) if done else float("inf")
    steps = sorted(r["failure_step"] for r in m if r["failure_step"] is not None)
    return {
        "failures": fails,
        "failure_steps": steps,
        "mean_mm": mean,
        "final_mm": final,
        "score": [fails, mean + 0.5 * final],
    }


def _pool(data, jump_repeat=1):
    """Index pool with the start and end steps, and those just after a selector jump, repeated
    (uniform sampling from it)."""
    steps = data.steps
    reps = np.ones(len(steps), int)
    reps[data.since_jump < JUMP_STEPS] = jump_repeat
    reps[steps < START_STEPS] = START_REPEAT
    reps[steps >= tr.EPISODE_STEPS - END_STEPS] = END_REPEAT
    return np.repeat(np.arange(len(steps)), reps)


def fit(actor, opt, data, updates, cfg, rng, on_check=None):
    """Adam on the squared action error in units of the action scale."""
    Xt, Yt = torch.from_numpy(np.ascontiguousarray(data.x[:, : actor.n_inputs])), torch.from_numpy(data.y)
    pool = _pool(data, cfg.jump_repeat)
    scale = actor.action_scale
    for u in range(1, updates + 1):
        idx = torch.from_numpy(pool[rng.integers(0, len(pool), cfg.batch)])
        loss = ((actor(Xt[idx]) / scale - Yt[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if on_check is not None and (u % cfg.select_every == 0 or u == updates):
            on_check(float(loss.detach()))


def train(cfg: GeneralistConfig, log=print):
    """Train the generalist; returns (best actor, summary dict)."""
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    t0 = time.perf_counter()
    demo = Demonstrator(cfg.demonstrator, launch=cfg.launch, margin=cfg.upper_margin)
    val = validation_cases(cfg.validation)
    cases = [draw_case(rng, cfg.nominal_fraction, cfg.mass_range) for _ in range(cfg.demos)]
    data, m = collect(
        cases, demo, rng, rng.uniform(0, cfg.dart, len(cases)), horizon=cfg.horizon, base=cfg.base
    )
    fails = [q["failure_step"] for q in m if q["failure_step"] is not None]
    log(
        f"demonstrations: {len(cases)} episodes ({len(fails)} failed, at steps "
        f"{sorted(fails)[:8]}), {len(data)} steps, {time.perf_counter() - t0:.0f} s"
    )
    n_inputs = len(INPUTS if cfg.disturbance else INPUTS_V1)
    actor = Actor.fitted(cfg.hidden, data.x, n_inputs, cfg.base)
    # foreach: the same update as the per-tensor loop (the same ops on each tensor, the same numbers)
    # with a fraction of its Python overhead, a sixth of an update's time at these sizes
    opt = torch.optim.Adam(actor.parameters(), lr=cfg.lr, foreach=True)
    best = {"score": [np.inf, np.inf]}
    checks = []

    def on_check(loss):
        nonlocal best
        c = check(actor, val, cfg.horizon, (cfg.launch, cfg.upper_margin))
        c.update(loss=loss, wall_s=round(time.perf_counter() - t0, 1), round=len(rounds) - 1)
        checks.append(c)
        log(
            f"  check: {c['failures']} failures {c['failure_steps'][:8]}, {c['mean_mm']:.3f} "
            f"mm, final {c['final_mm']:.3f} mm, loss {loss:.4f}, {c['wall_s']} s"
        )
        if tuple(c["score"]) < tuple(best["score"]):
            best = {**c, "state": {k: v.clone() for k, v in actor.state_dict().items()}}

    rounds = [0]
    fit(actor, opt, data, cfg.bc_updates, cfg, rng, on_check)
    for r in range(1, cfg.dagger_rounds + 1):
        rounds.append(r)
        student = Actor(cfg.hidden, n_inputs=n_inputs, base=cfg.base)
        student.load_state_dict(best["state"])
        new = [draw_case(rng, cfg.nominal_fraction, cfg.mass_range) for _ in range(cfg.dagger_episodes)]
        more, m = collect(
            new, demo, rng, rng.uniform(0, cfg.dart / 2, len(new)), student.eval(), cfg.horizon, cfg.base
        )
        data = data + more
        fails = sum(q["failure_step"] is not None for q in m)
        log(
            f"DAgger round {r}: {len(new)} episodes driven by the student ({fails} failed), {len(data)} steps"
        )
        fit(actor, opt, data, cfg.round_updates, cfg, rng, on_check)
    actor.load_state_dict(best["state"])
    summary = {
        "config": recorded_config(cfg),
        "wall_s": round(time.perf_counter() - t0, 1),
        "samples": int(len(data)),
        "best_check": {k: v for k, v in best.items() if k != "state"},
        "checks": checks,
    }
    return actor.eval(), summary


def config_for(seed: int, overrides: dict | None = None) -> GeneralistConfig:
    """The GeneralistConfig of a seed: its defaults, `overrides` on top."""
    return GeneralistConfig.from_dict({**(overrides or {}), "seed": seed})


def parse_overrides(items) -> dict:
    """GeneralistConfig overrides from KEY=JSON strings (a text field takes its value as is)."""
    over = {}
    for item in items:
        key, _, value = item.partition("=")
        text_field = isinstance(getattr(GeneralistConfig, key, None), str)
        try:
            over[key] = value if text_field else json.loads(value)
        except json.JSONDecodeError:
            over[key] = value
    return over


def recorded_config(cfg: GeneralistConfig) -> dict:
    """The config as a policy file's metadata records it: plain JSON values (tuples as lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def train_policy(cfg: GeneralistConfig, out, log=print, command: str | None = None) -> dict:
    """Train the generalist of `cfg` (config_for builds one from a seed) and write the policy
    file `out` (its metadata: the summary, and the command if given)."""
    actor, summary = train(cfg, log=log)
    if command:
        summary["command"] = command
    save(out, actor, summary)
    return summary


def main(argv=None):
    p = argparse.ArgumentParser(prog="finger-rl-generalist", description="Train the generalist policy.")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", required=True, help="policy file to write (e.g. finger_rl/pretrained/generalist.pt)"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=JSON", help="override a GeneralistConfig field"
    )
    args = p.parse_args(argv)
    try:
        over = parse_overrides(args.set)
        command = " ".join(
            ["python -m finger_rl.learn.imitation", "--seed", str(args.seed), "--out", args.out]
            + [f"--set {item}" for item in args.set]
        )
        summary = train_policy(
            config_for(args.seed, over), args.out, log=lambda s: print(s, flush=True), command=command
        )
    except FingerRLError as exc:
        print(f"finger-rl-generalist: error: {exc}", file=sys.stderr)
        return 2
    b = summary["best_check"]
    print(
        f"wrote {args.out}: {summary['wall_s']} s, best check {b['failures']} "
        f"failures, {b['mean_mm']:.3f} mm, final {b['final_mm']:.3f} mm"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
