"""Training configurations as data: typed dataclasses, two presets (`paper`, `fast`), TOML on top.

Every field is declared with `knob(default, doc, ...)`: its type annotation and its bounds in the
metadata are the whole validation (no parallel schema). Algorithm settings are sub-configs
(`td3`, `sac`, `ou`, `bc`), written as TOML tables and read back from them, or from the flat
`td3_policy_noise`-style keys of config files and checkpoints written before.

`fast` is FAST_DEVIATIONS, one table {field: (value, why)}; the preset's values and the prose
(`deviations_text`) both come from it. A run's config.toml (`config_toml`) writes every value in
force, with the `why` beside each fast deviation still in force.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from finger_rl.errors import ConfigError
from finger_rl.learn import config_checks
from finger_rl.model import finger as fg

SEED_MAX = 2**32 - 1  # numpy and torch both take seeds up to here


def knob(default, doc, *, gt=None, ge=None, lt=None, le=None, choices=None, length=None, check=None):
    """A config field: its default, a one-line doc, and the bounds its value must meet. `check`
    names a function of this module that judges values no bound can state (scales, selectors)."""
    meta = {
        "doc": doc,
        "gt": gt,
        "ge": ge,
        "lt": lt,
        "le": le,
        "choices": choices,
        "length": length,
        "check": check,
    }
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class TD3Settings:
    """algo = "td3" (agents/td3.py): target smoothing and the actor's delay."""

    policy_noise: float = knob(0.2, "target-policy smoothing noise, in units of action_scale", ge=0, le=1)
    noise_clip: float = knob(0.5, "its clip, same units", ge=0, le=1)
    policy_delay: int = knob(2, "critic updates per actor and target update", ge=1)


@dataclass
class SACSettings:
    """algo = "sac" (agents/sac.py): the entropy temperature and the policy's initial width."""

    alpha: float = knob(0.2, "initial entropy temperature", gt=0, le=1)
    alpha_lr: float = knob(3e-4, "temperature learning rate", gt=0, le=1)
    autotune: bool = knob(True, "tune the temperature to a target entropy of -3")
    init_log_std: float = knob(
        -3.0, "initial log-std of the policy before tanh (narrow, for this twitchy finger)"
    )


@dataclass
class OUSettings:
    """The Ornstein-Uhlenbeck exploration noise of ddpg and td3 (agents/noise.py)."""

    theta: float = knob(0.15, "OU mean reversion (Keras DDPG example)", ge=0)
    sigma: float = knob(0.2, "OU scale, in units of each joint's action_scale (Keras DDPG example)", ge=0)
    dt: float = knob(0.01, "OU time step (Keras DDPG example)", gt=0)


@dataclass
class BCSettings:
    """Demonstrations from the computed-torque controller and behaviour cloning (not in the paper)."""

    episodes: int = knob(0, "demonstration episodes per selector (0: none)", ge=0)
    noise: float = knob(0.0, "action noise injected while recording demos (DART), action units", ge=0)
    margin: tuple = knob(
        (1e-3, 1e-3),
        "the demonstrator aims this far (rad) inside the (lower, upper) range edges",
        ge=0,
        lt=0.5,
        length=2,
    )
    end_repeats: int = knob(
        1,
        "demo states of the last 100 steps (where both paths settle "
        "onto the upper edges) enter the clone's data this many times",
        ge=1,
    )
    batched_env: bool = knob(
        False,
        "record each round's demonstrations together, as the "
        "fingers of one vector env (else one finger at a time)",
    )
    updates: int = knob(0, "behaviour-cloning updates of the actor before RL", ge=0)
    select_every: int = knob(
        0,
        "every N cloning updates (and at the end) run the noiseless "
        "evaluation and keep the best clone; 0: keep the last",
        ge=0,
    )
    dagger_rounds: int = knob(0, "DAgger rounds after cloning: the clone drives, the controller labels", ge=0)
    dagger_episodes: int = knob(2, "clone-driven episodes per selector in each DAgger round", ge=0)
    batch_size: int = knob(256, "behaviour-cloning minibatch", ge=1)
    lr: float = knob(1e-3, "behaviour-cloning learning rate", gt=0, le=1)
    weight: float = knob(0.0, "weight of the BC term in the actor loss during RL (TD3+BC style)", ge=0)


SUBCONFIGS = {"td3": TD3Settings, "sac": SACSettings, "ou": OUSettings, "bc": BCSettings}


@dataclass
class TrainConfig:
    name: str = knob("fast", "preset the run started from", choices=("paper", "fast"))
    algo: str = knob("ddpg", "learning algorithm", choices=("ddpg", "td3", "sac"))
    # -- the task
    selectors: tuple = knob(
        ("sinusoidal", "linear"), "training episodes alternate through these (Algorithm 1)", check="selectors"
    )
    eval_selectors: tuple = knob(
        (),
        "trajectories of each noiseless evaluation; () evaluates the training selectors",
        check="selectors",
    )
    scale: float = knob(1.0, "finger scale trained on (and evaluated at during training)", check="scale")
    scale_range: tuple = knob(
        (),
        "(lo, hi): draw each episode's scale uniformly from it; () trains at `scale` only",
        check="scale_range",
    )
    inertia: str = knob("paper", "inertia source of the training finger", choices=("paper", "mesh"))
    anthropometry: str = knob(
        "",
        "TOML file of your own finger (finger.load_anthropometry, as `finger-rl urdf --anthropometry` "
        "takes; relative to the config file), read at each start "
        'and resume, with inertia = "mesh"; "" is the paper\'s finger',
        check="anthropometry",
    )
    damping: object = knob(
        "none",
        "joint damping: a finger.PASSIVE_PRESETS name or three values, N m s/rad (paper: none)",
        check="passive",
    )
    stiffness: object = knob(
        "none",
        "joint stiffness about rest: a preset name or three values, N m/rad (paper: none)",
        check="passive",
    )
    # -- networks and optimisation (paper §2.2)
    actor_lr: float = knob(1e-4, "actor Adam learning rate", gt=0, le=1)
    critic_lr: float = knob(1e-3, "critic Adam learning rate", gt=0, le=1)
    gamma: float = knob(0.99, "discount", ge=0, lt=1)
    tau: float = knob(1e-5, "target-network soft-update factor (as printed in the paper)", gt=0, le=1)
    batch_size: int = knob(32, "minibatch size", ge=1)
    failure_fraction: float = knob(
        6 / 32, "share of each minibatch drawn from failure transitions", ge=0, lt=1
    )
    buffer_size: int = knob(100_000, "replay capacity", ge=1)
    failure_cap: float = knob(0.2, "failures may fill at most this share of the buffer", gt=0, lt=1)
    updates_per_step: int = knob(1, "critic + actor updates per env step", ge=1)
    env_steps_per_update: int = knob(
        1,
        "env transitions per round of updates_per_step updates, counted over all fingers: the update-to-data "
        "ratio is updates_per_step / env_steps_per_update (1: Algorithm 1's update every step)",
        ge=1,
    )
    num_envs: int = knob(
        1,
        "fingers stepped together through the vector env in RL, "
        "each with its own episodes; 1: Algorithm 1's one at a time",
        ge=1,
    )
    mask_failures: bool = knob(False, "(1 - done) mask on failure transitions; the paper has none")
    failure_penalty: str = knob(
        "paper",
        "training reward of a failure: paper (Eq. 11) or "
        "steps_left (Eq. 11 minus 5 per step cut off, discounted)",
        choices=("paper", "steps_left"),
    )
    observe_scale: bool = knob(
        False, "variant: the networks also see the finger scale (a 9th input); not the paper's observation"
    )
    observation_norm: bool = knob(False, "affine-normalise the observation inside the networks")
    action_scale: tuple = knob(
        (1.0, 1.0, 1.0), "per-joint output scale of the actor, in action units", gt=0, le=1, length=3
    )
    q_weight: float = knob(1.0, "weight of the (scale-normalised) Q term beside the BC term", ge=0)
    critic_warmup: int = knob(0, "env steps at the start of RL during which only the critic learns", ge=0)
    # -- evaluation and stopping (Algorithm 1)
    eval_every_iterations: int = knob(
        50, "noiseless evaluation of every evaluation selector every N iterations", ge=1
    )
    eval_scales: tuple = knob(
        (),
        "finger scales of each noiseless evaluation, run together "
        "through the vector env; () evaluates at `scale` only",
        check="eval_scales",
    )
    reward_threshold: float = knob(
        -650.0, "noisy episode above this triggers an evaluation; all noiseless above it stops"
    )
    stop_at_threshold: bool = knob(True, "stop when every noiseless episode passes the threshold")
    seed: int = knob(0, "seeds torch, numpy and the envs", ge=0, le=SEED_MAX)
    torch_threads: int = knob(1, "torch intra-op threads (1 is fastest for these small nets)", ge=1)
    # -- the algorithms' own settings
    td3: TD3Settings = field(default_factory=TD3Settings, metadata={"doc": "TD3 (algo = td3)"})
    sac: SACSettings = field(default_factory=SACSettings, metadata={"doc": "SAC (algo = sac)"})
    ou: OUSettings = field(default_factory=OUSettings, metadata={"doc": "exploration noise (ddpg, td3)"})
    bc: BCSettings = field(
        default_factory=BCSettings, metadata={"doc": "demonstrations and behaviour cloning"}
    )

    def validate(self) -> TrainConfig:
        config_checks.validate(self)
        return self

    @property
    def evaluation_selectors(self) -> tuple:
        return tuple(self.eval_selectors) or tuple(self.selectors)

    def env_kwargs(self) -> dict:
        """The finger the config trains on, as env keyword arguments; with observe_scale the
        envs append the scale themselves (a 9th observation), which network_input passes on."""
        return {
            "inertia": self.inertia,
            "damping": self.damping,
            "stiffness": self.stiffness,
            "observe_scale": self.observe_scale,
            "finger": self.finger(),
        }

    def finger(self):
        """The unscaled finger trained on: the anthropometry file's, or None for the paper's."""
        if not self.anthropometry:
            return None
        return fg.load_anthropometry(self.anthropometry)

    def to_dict(self) -> dict:
        """Plain data (lists for tuples), nested tables for the sub-configs."""
        return _plain(dataclasses.asdict(self))

    def replace(self, **changes) -> TrainConfig:
        """A validated copy with fields changed: top-level names, dotted ("bc.updates") or the
        flat names of earlier versions ("bc_updates")."""
        return _with_values(self, {_dotted(k): v for k, v in changes.items()}).validate()


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _dotted(key: str) -> str:
    """'bc_updates' -> 'bc.updates' (the flat names of earlier versions); others unchanged."""
    prefix, _, rest = key.partition("_")
    if rest and prefix in SUBCONFIGS and "." not in key:
        return f"{prefix}.{rest}"
    return key


def _with_values(config, values: dict):
    top, nested = {}, {}
    for key, value in values.items():
        head, _, sub = key.partition(".")
        if sub:
            nested.setdefault(head, {})[sub] = value
        else:
            top[key] = value
    for head, sub_values in nested.items():
        top[head] = dataclasses.replace(getattr(config, head), **sub_values)
    return dataclasses.replace(config, **top)


def get(config, dotted: str):
    head, _, sub = dotted.partition(".")
    return getattr(getattr(config, head), sub) if sub else getattr(config, head)


PAPER = TrainConfig(name="paper")

# fast: each departure from paper, with its value and one line on why (scripts/ablate_fast.py
# measures them). The why never restates the value: deviations_text() prints it beside.
FAST_DEVIATIONS = {
    "bc.episodes": (
        12,
        "demonstrations from the computed-torque controller: "
        "the paper's agent spends hours finding the path at all",
    ),
    "bc.noise": (
        0.2,
        "DART-style noise while recording, so the demos show how to recover from the drift a clone will have",
    ),
    "bc.margin": (
        (1e-3, 1e-2),
        "the demonstrator brakes short of the upper edges, where both paths "
        "end: a clone's few-mrad overshoot there would fail the episode",
    ),
    "bc.updates": (
        4000,
        "behaviour-clone the actor before RL, so RL starts from "
        "a tracking policy instead of from failure at step 1",
    ),
    "bc.weight": (
        1.0,
        "keep a BC term in the actor loss (TD3+BC) so an untrained critic cannot wreck the cloned policy",
    ),
    "observation_norm": (
        True,
        "angles and velocities span very different ranges; normalising them speeds both BC and RL",
    ),
    "action_scale": (
        (1.0, 0.3, 0.1),
        "per-joint output scale near each joint's authority: the distal joint needs 1-5 N mm, not 100",
    ),
    "mask_failures": (
        True,
        "the (1 - done) mask is the textbook target, which the paper's unmasked bootstrap on failures is not",
    ),
    "failure_penalty": (
        "steps_left",
        "with the mask, a failure must cost the steps it cuts "
        "off, or leaving the range near the end pays (SPEC §7)",
    ),
    "critic_warmup": (
        5000,
        "the critic learns alone first: a random critic's gradient would wreck the cloned actor",
    ),
    "q_weight": (
        0.01,
        "the Q term is a small nudge beside the BC anchor; at "
        "weight 1 it undid the clone within a few hundred steps",
    ),
    "batch_size": (
        256,
        "steadier gradients beside the BC anchor, at 2.5x the "
        "time per update (scripts/bench_train.py); not ablated yet",
    ),
    "tau": (5e-3, "targets that follow the critic within an episode instead of over ~1e5 steps"),
    "ou.sigma": (
        0.02,
        "of each joint's action scale: the paper's value of full scale "
        "ends an episode within a few steps on this twitchy finger",
    ),
    "actor_lr": (1e-5, "RL fine-tuning of a cloned actor"),
    "eval_every_iterations": (1, "a fine-tuned policy is worth checking often, and checkpoints go with it"),
}

FAST = _with_values(PAPER, {"name": "fast", **{k: v for k, (v, _) in FAST_DEVIATIONS.items()}})
PRESETS = {"paper": PAPER, "fast": FAST}


def deviations_in_force(config: TrainConfig) -> dict:
    """{field: why} of the fast deviations a config (of the fast preset) still has."""
    if config.name != "fast":
        return {}
    return {k: why for k, (value, why) in FAST_DEVIATIONS.items() if _plain(get(config, k)) == _plain(value)}


def deviations_text() -> str:
    """The fast preset as prose: one line per deviation, with fast's and paper's values."""
    return "\n".join(
        f"- {k} = {_toml(_plain(v))} (paper {_toml(_plain(get(PAPER, k)))}): {why}"
        for k, (v, why) in FAST_DEVIATIONS.items()
    )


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
    if not data:
        raise ConfigError(f'config file {path} is empty; give at least `preset = "fast"` (or "paper")')
    finger_file = data.get("anthropometry")
    if isinstance(finger_file, str) and finger_file and not Path(finger_file).is_absolute():
        # beside the config, wherever the run goes
        data["anthropometry"] = str((path.parent / finger_file).resolve())
    return config_from_dict(data, where=str(path))


def config_from_dict(data: dict, where: str = "config") -> TrainConfig:
    """A config from TOML or checkpoint data: nested tables or the flat keys of earlier
    versions, on top of its preset. A `deviations` table (earlier config.toml files) is prose
    only and ignored."""
    data = dict(data)
    data.pop("deviations", None)
    preset = data.pop("preset", data.get("name", "fast"))
    if preset not in PRESETS:
        raise ConfigError(f"{where}: unknown preset {preset!r}; use one of {', '.join(PRESETS)}")
    if data.setdefault("name", preset) != preset:
        raise ConfigError(f"{where}: name {data['name']!r} differs from preset {preset!r}")
    values = {}
    for key, value in data.items():
        if key in SUBCONFIGS and isinstance(value, dict):
            values.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            values[_dotted(key)] = value
    base = PRESETS[preset]
    values = {k: config_checks.coerce(base, k, v, where) for k, v in values.items()}
    try:
        config = _with_values(base, values)
    except TypeError as exc:  # a sub-config given as a plain value
        raise ConfigError(f"{where}: {exc}") from None
    return config.validate()


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in value) + "]"
    raise TypeError(f"no TOML for {value!r}")


def config_toml(config: TrainConfig) -> str:
    """The config as TOML that load_config reads back: every value in force, each fast
    deviation still in force with its why as a comment, sub-configs as tables."""
    d = config.to_dict()
    why = deviations_in_force(config)
    name = d.pop("name")

    def lines(items, prefix=""):
        out = []
        for k, v in items:
            note = why.get(prefix + k)
            out.append(f"{k} = {_toml(v)}" + (f"  # fast: {note}" if note else ""))
        return out

    text = [
        "# finger_rl training config (`finger-rl train --config THIS_FILE` starts the same run)",
        f"preset = {_toml(name)}",
    ]
    text += lines((k, v) for k, v in d.items() if k not in SUBCONFIGS)
    for sub in SUBCONFIGS:
        text += ["", f"[{sub}]"] + lines(d[sub].items(), f"{sub}.")
    return "\n".join(text) + "\n"


def differences(a: TrainConfig, b: TrainConfig) -> list[str]:
    """The dotted fields where two configs differ, as 'field: A -> B'."""
    da, db = _flatten(a.to_dict()), _flatten(b.to_dict())
    return [f"{k}: {_toml(da.get(k))} -> {_toml(db.get(k))}" for k in da if da.get(k) != db.get(k)]


def _flatten(d: dict, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out
