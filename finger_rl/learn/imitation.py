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
   The student is an exponential moving average of the fitted weights (ema, per update): it is
   the one checked, driven in DAgger and kept. The raw weights of one check and the next can
   differ on the table's marginal rows; their average moves less.
4. DAgger: the student drives (with a little noise), the demonstrator labels, the data grows.
5. Clone selection: every select_every updates, a noiseless check of the student over a fixed
   validation set (fixed fingers, streams and sensor seeds); the best (fewest failures, then the
   lowest waypoint plus half the final-point error) is kept.
Same seed and config => the same file, bit for bit, on one machine (the same torch thread
count, seeded NumPy and torch).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch

from finger_rl.agents.generalist import BASES, INPUTS, INPUTS_V1, Actor, BatchedStudent, save
from finger_rl.control.demonstrator import ACTION_SCALE, LAUNCH_S, MODELS, UPPER_MARGIN_RAD, Demonstrator
from finger_rl.errors import BudgetExceeded, ConfigError, FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim.batched import available_cores
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr

PHYS = fg.PASSIVE_PRESETS["physiological"]
START_STEPS, START_REPEAT, END_STEPS, END_REPEAT = 30, 20, 150, 4
JUMP_STEPS = 80  # steps after a jump that are repeated GeneralistConfig.jump_repeat times in the fit
VALIDATION_SEED = 20261215
DART_SCALE = np.array([1.0, 0.3, 0.1])  # DART noise per joint, x dart: the distal is light
# torch threads of the rollouts' actor calls (the checks, DAgger): at 32-256 rows a second thread
# costs more than it gains, and far more when another job holds the other core (the fit keeps
# train's threads)
ROLLOUT_THREADS = 1


@dataclass
class GeneralistConfig:
    seed: int = 0
    # Table 1 masses + the finger's damping and stiffness (measured best with the disturbance input);
    # "nominal"; "true"
    demonstrator: str = "nominal-masses"
    demos: int = 512  # demonstration episodes
    dart: float = 0.08  # max DART noise, x action scale
    dagger_rounds: int = 2
    dagger_episodes: int = 256
    bc_updates: int = 10000
    round_updates: int = 4000
    batch: int = 512
    jump_repeat: int = 8  # how often the fit draws the JUMP_STEPS steps after a selector jump
    lr: float = 1e-3
    hidden: tuple = (128, 128, 128)
    select_every: int = 2500
    validation: int = 32
    # 0, or the decay of an exponential moving average of the weights: the average is then the
    # student that is checked, driven in DAgger and kept (measured: steadier checkpoint to checkpoint)
    ema: float = 0.999
    nominal_fraction: float = 0.25
    mass_range: float = 0.25  # mass and inertia factors per phalanx U(1 - mass_range, 1 + mass_range)
    # rad, the demonstrator's and the student's brake below the upper edges (every path ends on
    # them); MCP's thinner than UPPER_MARGIN_RAD's: with the weight average, the pair with which
    # seeds 0-2 meet their tables (docs/reproducibility.md)
    upper_margin: tuple = (6.5e-3, 1e-2, 1.5e-2)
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
        if not (isinstance(out.ema, (int, float)) and 0 <= out.ema < 1):
            raise ConfigError(f"ema must be 0 (off) or a decay in (0, 1), got {out.ema!r}")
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
        # the student's reference inputs (INPUTS 13-21) are the teacher's reference on every alive
        # finger (the observed weights are the stream's, the step and the formulas the same), so
        # the teacher labels with them unless it brakes at a lower edge too
        self.shared_reference = demonstrator.lower_margin is None
        self.x, self.y, self.since_jump = [], [], []
        self.weights, self.steps_since = None, None

    def start(self, batch):
        self.demo.start(batch)
        self.inputs.start(batch)
        self.weights, self.steps_since = None, None

    def act(self, batch, obs):
        x = self.inputs.inputs(batch, obs)
        q, v = batch.state()
        reference = (x[:, 13:16], x[:, 16:19], x[:, 19:22]) if self.shared_reference else None
        label = self.demo.label(q, v, batch.k, reference)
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
    with torch_threads(ROLLOUT_THREADS):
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
    with torch.inference_mode(), torch_threads(ROLLOUT_THREADS):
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


class Selection:
    """The clone selection (module docstring, item 5): check(actor, loss, round_) checks the
    student, logs the check and keeps the best so far (`best`, its weights in best["state"]);
    `checks` lists them all. on_check(check, weights), if given, sees every check and a copy of
    the weights it checked."""

    def __init__(self, cfg, cases, t0, log, on_check=None):
        self.cfg, self.cases, self.t0, self.log = cfg, cases, t0, log
        self.best = {"score": [np.inf, np.inf]}
        self.checks = []
        self.on_check = on_check

    def check(self, actor, loss, round_):
        c = check(actor, self.cases, self.cfg.horizon, (self.cfg.launch, self.cfg.upper_margin))
        c.update(loss=loss, wall_s=round(time.perf_counter() - self.t0, 1), round=round_)
        self.checks.append(c)
        self.log(
            f"  check: {c['failures']} failures {c['failure_steps'][:8]}, {c['mean_mm']:.3f} "
            f"mm, final {c['final_mm']:.3f} mm, loss {loss:.4f}, {c['wall_s']} s"
        )
        better = tuple(c["score"]) < tuple(self.best["score"])
        if better or self.on_check is not None:
            state = {k: v.clone() for k, v in actor.state_dict().items()}
            if better:
                self.best = {**c, "state": state}
            if self.on_check is not None:
                self.on_check(c, state)


class WeightAverage:
    """An exponential moving average of a module's parameters: `module` is a copy of it whose
    parameters, from the first update() on, are the average (each update: average += (1 - decay)
    x (parameters - average); the first copies them), torch's AveragedModel with its EMA function,
    in one foreach op."""

    def __init__(self, source, decay: float):
        self.module, self.decay, self.updates = copy.deepcopy(source), decay, 0
        self.average = [p.detach() for p in self.module.parameters()]
        self.source = [p.detach() for p in source.parameters()]

    @torch.no_grad()
    def update(self):
        if self.updates:
            torch._foreach_lerp_(self.average, self.source, 1 - self.decay)
        else:
            torch._foreach_copy_(self.average, self.source)
        self.updates += 1


def _pool(data, jump_repeat=1):
    """Index pool with the start and end steps, and those just after a selector jump, repeated
    (uniform sampling from it)."""
    steps = data.steps
    reps = np.ones(len(steps), int)
    reps[data.since_jump < JUMP_STEPS] = jump_repeat
    reps[steps < START_STEPS] = START_REPEAT
    reps[steps >= tr.EPISODE_STEPS - END_STEPS] = END_REPEAT
    return np.repeat(np.arange(len(steps)), reps)


def fit(actor, opt, data, updates, cfg, rng, on_check=None, averaged=None):
    """Adam on the squared action error in units of the action scale; `averaged` (a
    WeightAverage of the actor) follows each update."""
    Xt, Yt = torch.from_numpy(np.ascontiguousarray(data.x[:, : actor.n_inputs])), torch.from_numpy(data.y)
    pool = _pool(data, cfg.jump_repeat)
    scale = actor.action_scale
    for u in range(1, updates + 1):
        idx = torch.from_numpy(pool[rng.integers(0, len(pool), cfg.batch)])
        loss = ((actor(Xt[idx]) / scale - Yt[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if averaged is not None:
            averaged.update()
        if on_check is not None and (u % cfg.select_every == 0 or u == updates):
            on_check(float(loss.detach()))


def default_threads() -> int:
    """The torch threads that the command-line trainings use: OMP_NUM_THREADS where it is a
    positive integer (the first of a comma list, as torch reads it; the test suite's workers set
    it to 1), else two where the process may run on two cores or more, else one. More do not pay
    at these sizes: the fit's matrices are 512 x 128."""
    first = os.environ.get("OMP_NUM_THREADS", "").split(",")[0].strip()
    try:
        wanted = int(first) if first.isascii() else 0
    except ValueError:
        wanted = 0
    if wanted > 0:
        return wanted
    return min(2, available_cores())


@contextmanager
def torch_threads(n: int):
    """torch's intra-op threads set to n inside the block, and put back after it."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train(cfg: GeneralistConfig, log=print, minutes: float | None = None, on_check=None, threads: int = 1):
    """Train the generalist; returns (best actor, summary dict). With `minutes`, a wall-time
    budget: past it, at the next progress line (the demonstrations, a clone check, a DAgger
    round), a BudgetExceeded (a cut-short run is not the policy its config describes).
    on_check(check, weights) sees every clone check (Selection). `threads`: torch's intra-op
    threads for the run (the command lines give default_threads(); trainings that share the
    cores, as the test suite's workers or generalist_seeds --jobs 2, keep 1), put back after it."""
    with torch_threads(threads):
        return _train(cfg, log, minutes, on_check)


def _train(cfg, log, minutes, on_check):
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    t0 = time.perf_counter()

    def progress(text):  # log a progress line, then hold the budget
        log(text)
        elapsed = time.perf_counter() - t0
        if minutes is not None and elapsed > 60 * minutes:
            raise BudgetExceeded(
                f"the generalist's training passed its {minutes:g}-minute budget after {elapsed:.0f} s; "
                "nothing was written (give it more minutes)"
            )

    demo = Demonstrator(cfg.demonstrator, launch=cfg.launch, margin=cfg.upper_margin)
    n_inputs = len(INPUTS if cfg.disturbance else INPUTS_V1)
    selection = Selection(cfg, validation_cases(cfg.validation), t0, progress, on_check)
    cases = [draw_case(rng, cfg.nominal_fraction, cfg.mass_range) for _ in range(cfg.demos)]
    data, m = collect(
        cases, demo, rng, rng.uniform(0, cfg.dart, len(cases)), horizon=cfg.horizon, base=cfg.base
    )
    fails = [q["failure_step"] for q in m if q["failure_step"] is not None]
    progress(
        f"demonstrations: {len(cases)} episodes ({len(fails)} failed, at steps "
        f"{sorted(fails)[:8]}), {len(data)} steps, {time.perf_counter() - t0:.0f} s"
    )
    actor = Actor.fitted(cfg.hidden, data.x, n_inputs, cfg.base)
    # foreach: the same update as the per-tensor loop (the same ops on each tensor, the same
    # numbers) with a fraction of its Python overhead, a sixth of an update's time at these sizes
    opt = torch.optim.Adam(actor.parameters(), lr=cfg.lr, foreach=True)
    # the student that is checked, driven in DAgger and kept: the actor, or its weights' average
    averaged = None
    if cfg.ema:
        averaged = WeightAverage(actor, cfg.ema)
    checked = actor if averaged is None else averaged.module
    for r in range(cfg.dagger_rounds + 1):
        if r:
            student = Actor(cfg.hidden, n_inputs=n_inputs, base=cfg.base)
            student.load_state_dict(selection.best["state"])
            new = [draw_case(rng, cfg.nominal_fraction, cfg.mass_range) for _ in range(cfg.dagger_episodes)]
            noise = rng.uniform(0, cfg.dart / 2, len(new))
            more, m = collect(new, demo, rng, noise, student.eval(), cfg.horizon, cfg.base)
            data = data + more
            fails = sum(q["failure_step"] is not None for q in m)
            progress(
                f"DAgger round {r}: {len(new)} episodes driven by the student ({fails} failed), "
                f"{len(data)} steps"
            )
        updates = cfg.round_updates if r else cfg.bc_updates
        fit(actor, opt, data, updates, cfg, rng, partial(selection.check, checked, round_=r), averaged)
    best = selection.best
    actor.load_state_dict(best["state"])
    summary = {
        "config": recorded_config(cfg),
        "wall_s": round(time.perf_counter() - t0, 1),
        "samples": int(len(data)),
        "best_check": {k: v for k, v in best.items() if k != "state"},
        "checks": selection.checks,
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


def train_policy(
    cfg: GeneralistConfig,
    out,
    log=print,
    command: str | None = None,
    minutes: float | None = None,
    threads: int = 1,
) -> dict:
    """Train the generalist of `cfg` (config_for builds one from a seed) and write the policy
    file `out` (its metadata: the summary, and the command if given); `minutes` and `threads`
    as train's."""
    actor, summary = train(cfg, log=log, minutes=minutes, threads=threads)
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
            config_for(args.seed, over),
            args.out,
            log=lambda s: print(s, flush=True),
            command=command,
            threads=default_threads(),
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
