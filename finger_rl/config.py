"""Training configurations: one dataclass, two presets (`paper`, `fast`), TOML files on top.

Every field has a one-line doc. `fast` names each way it departs from `paper` in DEVIATIONS,
with one line on why; scripts/ablate_fast.py measures them.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from finger_rl.errors import ConfigError


@dataclass
class TrainConfig:
    name: str = "fast"  # preset the run started from
    algo: str = "ddpg"  # learning algorithm
    # -- the task
    selectors: tuple = ("sinusoidal", "linear")  # episodes alternate through these (Algorithm 1)
    scale: float = 1.0  # finger scale trained on (and evaluated at during training)
    scale_range: tuple = ()  # (lo, hi): draw each episode's scale uniformly from it; () trains at `scale` only
    inertia: str = "paper"  # inertia source of the training finger
    damping: object = "none"  # joint damping: a finger.PASSIVE_PRESETS name or three values, N m s/rad (paper: none)
    stiffness: object = "none"  # joint stiffness about rest: a preset name or three values, N m/rad (paper: none)
    # -- networks and optimisation (paper §2.2)
    actor_lr: float = 1e-4  # actor Adam learning rate
    critic_lr: float = 1e-3  # critic Adam learning rate
    gamma: float = 0.99  # discount
    tau: float = 1e-5  # target-network soft-update factor (as printed in the paper)
    batch_size: int = 32  # minibatch size
    failure_fraction: float = 6 / 32  # share of each minibatch drawn from failure transitions
    buffer_size: int = 100_000  # replay capacity
    failure_cap: float = 0.2  # failures may fill at most this share of the buffer
    updates_per_step: int = 1  # critic + actor updates per env step
    num_envs: int = 1  # fingers stepped together through the batched env in RL, each with its own episodes; 1: Algorithm 1's one at a time (see Trainer._vector_step)
    mask_failures: bool = False  # (1 - done) mask on failure transitions; the paper has none
    failure_penalty: str = "paper"  # training reward of a failure: paper (Eq. 11) or steps_left (Eq. 11 minus 5 per step cut off, discounted)
    observe_scale: bool = False  # variant: the networks also see the finger scale (a 9th input); not the paper's observation
    observation_norm: bool = False  # affine-normalise the observation inside the networks
    action_scale: tuple = (1.0, 1.0, 1.0)  # per-joint output scale of the actor, in action units
    # -- TD3 and SAC (algo = "td3" / "sac"; ignored by ddpg)
    td3_policy_noise: float = 0.2  # target-policy smoothing noise, in units of action_scale
    td3_noise_clip: float = 0.5  # its clip, same units
    td3_policy_delay: int = 2  # critic updates per actor and target update
    sac_alpha: float = 0.2  # initial entropy temperature
    sac_alpha_lr: float = 3e-4  # temperature learning rate
    sac_autotune: bool = True  # tune the temperature to a target entropy of -3
    sac_init_log_std: float = -3.0  # initial log-std of the policy before tanh (narrow, for this twitchy finger)
    # -- exploration
    ou_theta: float = 0.15  # OU mean reversion (Keras DDPG example)
    ou_sigma: float = 0.2  # OU scale, in action units (Keras DDPG example)
    ou_dt: float = 0.01  # OU time step (Keras DDPG example)
    # -- demonstrations (not in the paper)
    bc_episodes: int = 0  # computed-torque demonstration episodes per selector (0: none)
    bc_noise: float = 0.0  # action noise injected while recording demos (DART), action units
    bc_margin: tuple = (1e-3, 1e-3)  # the demonstrator aims this far (rad) inside the (lower, upper) range edges
    bc_end_repeats: int = 1  # demo states of the last 100 steps (where both paths settle onto the upper edges) enter the clone's data this many times
    bc_batched_env: bool = False  # record each round's demonstrations together, as the fingers of one batched env (pin.abaInParallel)
    bc_updates: int = 0  # behaviour-cloning updates of the actor before RL
    bc_select_every: int = 0  # every N cloning updates (and at the end) run the noiseless evaluation and keep the best clone (rank_key); 0: keep the last
    bc_dagger_rounds: int = 0  # DAgger rounds after cloning: the clone drives, the controller labels
    bc_dagger_episodes: int = 2  # clone-driven episodes per selector in each DAgger round
    bc_batch_size: int = 256  # behaviour-cloning minibatch
    bc_lr: float = 1e-3  # behaviour-cloning learning rate
    bc_weight: float = 0.0  # weight of the BC term in the actor loss during RL (TD3+BC style)
    q_weight: float = 1.0  # weight of the (scale-normalised) Q term beside the BC term
    critic_warmup: int = 0  # env steps at the start of RL during which only the critic learns
    # -- evaluation and stopping (Algorithm 1)
    eval_every_iterations: int = 50  # noiseless evaluation of both selectors every N iterations
    eval_scales: tuple = ()  # finger scales of each noiseless evaluation, run together through the batched env; () evaluates at `scale` only
    reward_threshold: float = -650.0  # noisy episode above this triggers an evaluation; both noiseless above it stops
    stop_at_threshold: bool = True  # stop when both noiseless episodes pass the threshold
    seed: int = 0  # seeds torch, numpy and the envs
    torch_threads: int = 1  # torch intra-op threads (1 is fastest for these small nets)
    deviations: dict = field(default_factory=dict)  # fast: each departure from paper, with why

    def validate(self) -> "TrainConfig":
        def check(ok, what):
            if not ok:
                raise ConfigError(f"config {self.name!r}: {what}")

        from finger_rl import finger as fg
        from finger_rl import trajectory as tr

        from finger_rl.agents import ALGOS

        check(self.algo in ALGOS, f"unknown algo {self.algo!r}; use one of {', '.join(ALGOS)}")
        check(self.failure_penalty in ("paper", "steps_left"), f"failure_penalty must be 'paper' or 'steps_left', got {self.failure_penalty!r}")
        check(len(self.selectors) >= 1, "selectors must name at least one trajectory")
        for s in self.selectors:
            tr.selector_weights(s)
        try:
            fg.validate_scale(self.scale)
        except Exception as exc:
            raise ConfigError(f"config {self.name!r}: {exc}") from None
        if self.scale_range:
            check(len(self.scale_range) == 2, f"scale_range must be (lo, hi) or empty, got {self.scale_range!r}")
            lo, hi = (float(x) for x in self.scale_range)
            check(lo < hi, f"scale_range is inverted or empty: lo {lo:g} must be below hi {hi:g}")
            for x in (lo, hi):
                try:
                    fg.validate_scale(x)
                except Exception as exc:
                    raise ConfigError(f"config {self.name!r}: scale_range: {exc}") from None
        for x in self.eval_scales:
            check(not isinstance(x, bool), f"eval_scales must be numbers, got {x!r}")
            try:
                fg.validate_scale(x)
            except Exception as exc:
                raise ConfigError(f"config {self.name!r}: eval_scales: {exc}") from None
        # results are keyed by f"{scale:g}", so two scales must differ there
        check(len({f"{float(x):g}" for x in self.eval_scales}) == len(self.eval_scales),
              f"eval_scales repeats a scale (to 6 digits): {list(self.eval_scales)!r}")
        for key in ("damping", "stiffness"):
            try:
                fg.passive_values(getattr(self, key), key)
            except Exception as exc:
                raise ConfigError(f"config {self.name!r}: {exc}") from None
        check(self.inertia in fg.INERTIA_SOURCES, f"inertia must be one of {fg.INERTIA_SOURCES}, got {self.inertia!r}")
        for key in ("actor_lr", "critic_lr", "tau", "bc_lr", "sac_alpha", "sac_alpha_lr"):
            v = getattr(self, key)
            check(isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 1, f"{key} must be in (0, 1], got {v!r}")
        check(0 <= self.gamma < 1, f"gamma must be in [0, 1), got {self.gamma!r}")
        for key in ("batch_size", "buffer_size", "updates_per_step", "num_envs", "td3_policy_delay", "eval_every_iterations", "bc_batch_size", "torch_threads",
                    "bc_end_repeats"):
            v = getattr(self, key)
            check(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{key} must be an integer >= 1, got {v!r}")
        for key in ("bc_episodes", "bc_updates", "seed", "critic_warmup", "bc_dagger_rounds", "bc_dagger_episodes", "bc_select_every"):
            v = getattr(self, key)
            check(isinstance(v, int) and not isinstance(v, bool) and v >= 0, f"{key} must be an integer >= 0, got {v!r}")
        check(self.batch_size <= self.buffer_size, "batch_size must not exceed buffer_size")
        check(0 <= self.failure_fraction < 1, f"failure_fraction must be in [0, 1), got {self.failure_fraction!r}")
        check(0 < self.failure_cap < 1, f"failure_cap must be in (0, 1), got {self.failure_cap!r}")
        for key in ("ou_theta", "ou_sigma", "ou_dt", "bc_noise", "bc_weight", "q_weight", "td3_policy_noise", "td3_noise_clip"):
            v = getattr(self, key)
            check(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, f"{key} must be a finite number >= 0, got {v!r}")
        check(len(self.action_scale) == 3 and all(0 < float(a) <= 1 for a in self.action_scale),
              f"action_scale must be three numbers in (0, 1], got {self.action_scale!r}")
        check(len(self.bc_margin) == 2 and all(0 <= float(m) < 0.5 for m in self.bc_margin),
              f"bc_margin must be two numbers (lower, upper) in [0, 0.5) rad, got {self.bc_margin!r}")
        check(math.isfinite(self.reward_threshold), "reward_threshold must be finite")
        check(self.bc_updates == 0 or self.bc_episodes > 0, "bc_updates needs bc_episodes > 0")
        return self

    def env_kwargs(self) -> dict:
        """The finger the config trains on, as FingerTrajectoryEnv keyword arguments."""
        return {"inertia": self.inertia, "damping": self.damping, "stiffness": self.stiffness}

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["selectors"] = list(self.selectors)
        d["action_scale"] = list(self.action_scale)
        d["bc_margin"] = list(self.bc_margin)
        d["scale_range"] = list(self.scale_range)
        d["eval_scales"] = [float(x) for x in self.eval_scales]
        for key in ("damping", "stiffness"):
            if not isinstance(d[key], str):
                d[key] = [float(x) for x in d[key]]
        return d


PAPER = TrainConfig(name="paper")

# Each entry: the field, and one line on why fast departs from paper there.
FAST_DEVIATIONS = {
    "bc_episodes": "demonstrations from the computed-torque controller: the paper's agent spends hours finding the path at all",
    "bc_noise": "DART-style noise while recording, so the demos show how to recover from the drift a clone will have",
    "bc_margin": "the demonstrator brakes 10 mrad short of the upper edges, where both paths end: a clone's few-mrad overshoot there would fail the episode",
    "bc_updates": "behaviour-clone the actor before RL, so RL starts from a tracking policy instead of from failure at step 1",
    "bc_weight": "keep a BC term in the actor loss (TD3+BC) so an untrained critic cannot wreck the cloned policy",
    "observation_norm": "angles and velocities span very different ranges; normalising them speeds both BC and RL",
    "action_scale": "per-joint output scale near each joint's authority: the distal joint needs 1-5 N mm, not 100",
    "mask_failures": "the (1 - done) mask is the textbook target, which the paper's unmasked bootstrap on failures is not",
    "failure_penalty": "with the mask, a failure must cost the steps it cuts off, or leaving the range near the end pays (SPEC §7)",
    "critic_warmup": "the critic learns alone for 5000 steps first: a random critic's gradient would wreck the cloned actor",
    "q_weight": "the Q term is a small nudge beside the BC anchor; at weight 1 it undid the clone within a few hundred steps",
    "batch_size": "256 instead of 32: steadier gradients beside the BC anchor, at 2.5x the time per update (scripts/bench_train.py); not ablated yet",
    "tau": "5e-3 instead of 1e-5: targets that follow the critic within an episode instead of over ~1e5 steps",
    "ou_sigma": "0.02 of each joint's action scale: the paper's 0.2 of full scale ends an episode within a few steps on this twitchy finger",
    "actor_lr": "1e-5 for RL fine-tuning of a cloned actor",
    "eval_every_iterations": "evaluate every iteration: a fine-tuned policy is worth checking often, and checkpoints go with it",
}

FAST = dataclasses.replace(
    PAPER,
    name="fast",
    bc_episodes=12,
    bc_noise=0.2,
    bc_margin=(1e-3, 1e-2),
    bc_updates=4000,
    bc_weight=1.0,
    observation_norm=True,
    action_scale=(1.0, 0.3, 0.1),
    mask_failures=True,
    failure_penalty="steps_left",
    critic_warmup=5000,
    q_weight=0.01,
    batch_size=256,
    tau=5e-3,
    ou_sigma=0.02,
    actor_lr=1e-5,
    eval_every_iterations=1,
    deviations=dict(FAST_DEVIATIONS),
)

PRESETS = {"paper": PAPER, "fast": FAST}


def load_config(spec: str | Path) -> TrainConfig:
    """A preset name, or a TOML file: `preset = "fast"` (optional) plus fields to override."""
    if str(spec) in PRESETS:
        return dataclasses.replace(PRESETS[str(spec)]).validate()
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(f"config {spec!r} is neither a preset ({', '.join(PRESETS)}) nor a file")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
    return config_from_dict(data, where=str(path))


def config_from_dict(data: dict, where: str = "config") -> TrainConfig:
    data = dict(data)
    preset = data.pop("preset", data.get("name", "fast"))
    if preset not in PRESETS:
        raise ConfigError(f"{where}: unknown preset {preset!r}; use one of {', '.join(PRESETS)}")
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{where}: unknown keys {sorted(unknown)}")
    base = PRESETS[preset]
    for key, value in data.items():
        default = getattr(base, key)
        if key in ("damping", "stiffness"):
            data[key] = value if isinstance(value, str) else tuple(value) if isinstance(value, (list, tuple)) else value
            continue
        if isinstance(default, tuple):
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{where}: {key} must be a list, got {value!r}")
            data[key] = tuple(value)
        elif isinstance(default, bool) and not isinstance(value, bool):
            raise ConfigError(f"{where}: {key} must be true or false, got {value!r}")
        elif isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            data[key] = float(value)
        elif isinstance(default, (int, float, str)) and not isinstance(default, bool) and type(value) is not type(default):
            raise ConfigError(f"{where}: {key} must be {type(default).__name__}, got {value!r}")
    return dataclasses.replace(base, **data).validate()
