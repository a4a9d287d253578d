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
    scale: float = 1.0  # finger scale trained on
    inertia: str = "paper"  # inertia source of the training finger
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
    mask_failures: bool = False  # (1 - done) mask on failure transitions; the paper has none
    observation_norm: bool = False  # affine-normalise the observation inside the networks
    action_scale: tuple = (1.0, 1.0, 1.0)  # per-joint output scale of the actor, in action units
    # -- exploration
    ou_theta: float = 0.15  # OU mean reversion (Keras DDPG example)
    ou_sigma: float = 0.2  # OU scale, in action units (Keras DDPG example)
    ou_dt: float = 0.01  # OU time step (Keras DDPG example)
    # -- demonstrations (not in the paper)
    bc_episodes: int = 0  # computed-torque demonstration episodes per selector (0: none)
    bc_noise: float = 0.0  # action noise injected while recording demos (DART), action units
    bc_updates: int = 0  # behaviour-cloning updates of the actor before RL
    bc_batch_size: int = 256  # behaviour-cloning minibatch
    bc_lr: float = 1e-3  # behaviour-cloning learning rate
    bc_weight: float = 0.0  # weight of the BC term in the actor loss during RL (TD3+BC style)
    # -- evaluation and stopping (Algorithm 1)
    eval_every_iterations: int = 50  # noiseless evaluation of both selectors every N iterations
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

        check(self.algo in ("ddpg",), f"algo must be 'ddpg', got {self.algo!r}")
        check(len(self.selectors) >= 1, "selectors must name at least one trajectory")
        for s in self.selectors:
            tr.selector_weights(s)
        try:
            fg.validate_scale(self.scale)
        except Exception as exc:
            raise ConfigError(f"config {self.name!r}: {exc}") from None
        check(self.inertia in fg.INERTIA_SOURCES, f"inertia must be one of {fg.INERTIA_SOURCES}, got {self.inertia!r}")
        for key in ("actor_lr", "critic_lr", "tau", "bc_lr"):
            v = getattr(self, key)
            check(isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 1, f"{key} must be in (0, 1], got {v!r}")
        check(0 <= self.gamma < 1, f"gamma must be in [0, 1), got {self.gamma!r}")
        for key in ("batch_size", "buffer_size", "updates_per_step", "eval_every_iterations", "bc_batch_size", "torch_threads"):
            v = getattr(self, key)
            check(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{key} must be an integer >= 1, got {v!r}")
        for key in ("bc_episodes", "bc_updates", "seed"):
            v = getattr(self, key)
            check(isinstance(v, int) and not isinstance(v, bool) and v >= 0, f"{key} must be an integer >= 0, got {v!r}")
        check(self.batch_size <= self.buffer_size, "batch_size must not exceed buffer_size")
        check(0 <= self.failure_fraction < 1, f"failure_fraction must be in [0, 1), got {self.failure_fraction!r}")
        check(0 < self.failure_cap < 1, f"failure_cap must be in (0, 1), got {self.failure_cap!r}")
        for key in ("ou_theta", "ou_sigma", "ou_dt", "bc_noise", "bc_weight"):
            v = getattr(self, key)
            check(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, f"{key} must be a finite number >= 0, got {v!r}")
        check(len(self.action_scale) == 3 and all(0 < float(a) <= 1 for a in self.action_scale),
              f"action_scale must be three numbers in (0, 1], got {self.action_scale!r}")
        check(math.isfinite(self.reward_threshold), "reward_threshold must be finite")
        check(self.bc_updates == 0 or self.bc_episodes > 0, "bc_updates needs bc_episodes > 0")
        return self

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["selectors"] = list(self.selectors)
        d["action_scale"] = list(self.action_scale)
        return d


PAPER = TrainConfig(name="paper")

# Each entry: the field, and one line on why fast departs from paper there.
FAST_DEVIATIONS = {
    "bc_episodes": "demonstrations from the computed-torque controller: the paper's agent spends hours finding the path at all",
    "bc_noise": "DART-style noise while recording, so the demos show how to recover from the drift a clone will have",
    "bc_updates": "behaviour-clone the actor before RL, so RL starts from a tracking policy instead of from failure at step 1",
    "bc_weight": "keep a BC term in the actor loss (TD3+BC) so an untrained critic cannot wreck the cloned policy",
    "observation_norm": "angles and velocities span very different ranges; normalising them speeds both BC and RL",
    "action_scale": "per-joint output scale near each joint's authority: the distal joint needs 1-5 N mm, not 100",
    "mask_failures": "the (1 - done) mask is the textbook target; with the BC anchor it no longer makes failing attractive",
    "batch_size": "256 instead of 32: steadier gradients for the same wall time per update on CPU",
    "tau": "5e-3 instead of 1e-5: targets that follow the critic within an episode instead of over ~1e5 steps",
    "ou_sigma": "0.02: the paper's 0.2 ends an episode within a few steps on this twitchy finger",
    "actor_lr": "1e-5 for RL fine-tuning of a cloned actor",
    "eval_every_iterations": "evaluate every iteration: a fine-tuned policy is worth checking often, and checkpoints go with it",
}

FAST = dataclasses.replace(
    PAPER,
    name="fast",
    bc_episodes=6,
    bc_noise=0.05,
    bc_updates=4000,
    bc_weight=1.0,
    observation_norm=True,
    action_scale=(1.0, 0.3, 0.1),
    mask_failures=True,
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
