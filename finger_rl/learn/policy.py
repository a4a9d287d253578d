"""Trained policies as plain callables, for evaluation, replays, export and other tools.

    policy = finger_rl.load_policy("runs/fast-s0")  # a run directory (its best policy)
    policy = finger_rl.load_policy("runs/fast-s0/checkpoint.pt")
    policy = finger_rl.load_policy("pretrained")    # the policy shipped with the package (the generalist)
    policy = finger_rl.load_policy("specialist")    # a shipped policy by name (shipped_names())
    action = policy(obs)                            # (8,) observation -> (3,) action in [-1, 1]

A run directory resolves to its best policy (best.pt, the lowest noiseless waypoint error) when
there is one, else to its latest checkpoint. Files load without executing code (io.load_safe).
The call is deterministic: no noise (a generalist keeps the state described below).

The shipped policies are finger_rl/pretrained/NAME.pt. "pretrained" is an alias (ALIASES) of
"generalist", one controller for every blend, stream, finger size and a finger not
quite Table 1 (finger_rl/agents/generalist.py; `finger-rl main`, i.e. `make run`, trains it again:
finger_rl/cli/mainjob.py). "specialist" is `finger-rl train --seed 1` of the fast config at scale 1,
kept by name for the paper's tables. A generalist takes one observation per call and keeps its
own history (reset(scale=...) starts an episode); the specialist is stateless and batched.

Inputs: NaN or inf is refused (ActionError: a controller must not act on a broken sensor
reading silently); finite values beyond the env's observation bounds (env.observation_space:
the joint ranges plus a margin, +-VELOCITY_BOUND rad/s) are clipped to them, since no real
finger gets there and an unclipped 1e300 overflows float32 into a NaN action. The action is
then always finite and in [-1, 1].

The base alone: load_policy(source, residual=False) is a generalist whose actor is residual (the
shipped one) with the learned residual's output zeroed, i.e. its computed-torque base on the
nominal model from the same inputs (finger_rl.agents.generalist). A policy without a residual
(the specialist, a first-generation generalist) refuses it with a one-line CheckpointError.

Threads: load_policy sets torch to one intra-op thread (threads=1, the default), because one
call per env step on a small net is fastest on one thread: torch's default of one thread per
core made a user's own gym loop about 9x slower than the CLI. Pass threads=None to leave
torch's setting alone (e.g. when the same process trains big models), or another count.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from finger_rl.agents import generalist, hardware_policy, make_actor
from finger_rl.agents.networks import network_input
from finger_rl.errors import ActionError, CheckpointError
from finger_rl.io import first_line, load_safe
from finger_rl.learn.config import config_from_dict
from finger_rl.learn.state import checked_format, is_policy_file, read_file
from finger_rl.tasks.env_checks import input_bounds

PRETRAINED_DIR = Path(__file__).parents[1] / "pretrained"
ALIASES = {"pretrained": "generalist"}  # the name `--pretrained` and load_policy("pretrained") mean


def named_policy(name: str) -> Path | None:
    """The shipped policy file of a name (or alias), or None if it is no shipped name."""
    name = ALIASES.get(str(name), str(name))
    if "/" in name or "\\" in name or name.startswith("."):
        return None
    path = PRETRAINED_DIR / f"{name}.pt"
    return path if path.is_file() else None


def shipped_names() -> list[str]:
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.pt"))


PRETRAINED = named_policy("pretrained") or PRETRAINED_DIR / f"{ALIASES['pretrained']}.pt"


def resolve(source) -> Path:
    """The file a policy source names: a shipped name, a run directory or a .pt file."""
    named = named_policy(source)
    if named is not None:
        return named
    if str(source) in ALIASES:
        raise CheckpointError(f"the shipped policy {source!r} is missing from the install ({PRETRAINED_DIR})")
    path = Path(source)
    if path.is_dir():
        for name in ("best.pt", "checkpoint.pt"):
            if (path / name).is_file():
                return path / name
        raise CheckpointError(f"{path} holds no best.pt or checkpoint.pt; is it a run directory?")
    if not path.exists():
        raise CheckpointError(
            f"no run directory or checkpoint at {path} (shipped policies: {', '.join(shipped_names())})"
        )
    return path


def read(path) -> dict:
    """A finger_rl checkpoint or policy file as a dict, or a one-line CheckpointError."""
    return read_file(path)


class Policy:
    """A deterministic actor: obs (8,) or (N, 8) in, action (3,) or (N, 3) in [-1, 1] out.

    A policy trained with observe_scale also sees the finger scale: the call appends `scale`
    (or, if not given, `self.scale`: the config's scale until reset(scale=...) sets another)
    through agents.networks.network_input, so callers still pass the paper's 8 numbers; the 9
    of an env built with observe_scale=True pass as they are."""

    def __init__(self, actor: torch.nn.Module, config: dict, source: str, info: dict | None = None):
        self.actor = actor.eval()
        self.config = config
        self.source = source
        self.info = info or {}
        self.observe_scale = bool(config.get("observe_scale", False))
        self.scale = float(config.get("scale", 1.0))

    def reset(self, selector=None, scale=None):
        """An episode starts (the serve loop and callers stepping it by hand); only the scale matters here."""
        if scale is not None:
            self.scale = float(scale)

    def __call__(self, obs, scale=None) -> np.ndarray:
        x = np.asarray(obs, dtype=float)
        width = (
            9 if self.observe_scale and x.shape[-1:] == (9,) else 8
        )  # an env built with observe_scale appends the scale
        if x.shape[-1:] != (width,) or x.ndim > 2:
            raise ActionError(f"policy input must be an observation of shape (8,) or (N, 8), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ActionError("policy input holds NaN or inf")
        x = np.clip(x, *input_bounds(x.shape[-1]))
        x = network_input(x, self.scale if scale is None else scale, self.observe_scale)
        with torch.no_grad():
            return self.actor(torch.as_tensor(x, dtype=torch.float32)).numpy().astype(float)

    input_names = (
        None  # it reads the env's observation (deploy.network.OBS_NAMES), no network input of its own
    )

    def trained_finger(self):
        """The unscaled finger it was trained around: its config's anthropometry file's, or None
        for the paper's (finger_rl.learn.config.TrainConfig.finger)."""

        return config_from_dict(self.config).finger()

    def batched(self, scales):
        """The policy for N episodes at once, of fingers of sizes `scales` (N,): a callable
        (N, 8) -> (N, 3), one actor call for every finger (finger_rl.eval.evaluate.rollouts)."""
        scales = np.asarray(scales, float)
        return lambda obs: self(obs, scales)

    def __repr__(self):
        return f"Policy({self.source!r}, algo={self.config.get('algo', 'ddpg')!r})"


def load_policy(
    source="pretrained", threads: int | None = 1, residual: bool = True
) -> Policy | generalist.GeneralistPolicy | hardware_policy.HardwarePolicy:
    """The deterministic policy of a shipped name, a run directory, a checkpoint or a policy file.

    Sets torch.set_num_threads(threads) unless threads is None (see the module doc).
    residual=False: the same policy with its learned residual's output zeroed, i.e. its base
    alone (a generalist with a residual actor only; others get a one-line CheckpointError)."""

    if threads is not None:
        if not (isinstance(threads, int) and threads >= 1):
            raise ActionError(f"threads must be an integer >= 1 or None, got {threads!r}")
        torch.set_num_threads(threads)

    path = resolve(source)
    data = load_safe(path)  # read once, without executing code
    if generalist.is_generalist_data(data):  # its own inputs and history (finger_rl/agents/generalist.py)
        return generalist.from_data(data, path, residual)
    if hardware_policy.is_hardware_data(
        data
    ):  # base plus residual, told d and tau (agents/hardware_policy.py)
        return hardware_policy.from_data(data, path, residual)
    if not residual:
        raise CheckpointError(
            f"{path} has no learned residual (no base to run alone); residual=False needs one"
        )
    data = checked_format(data, path)
    try:
        config = config_from_dict(data["config"], where=str(path))
        actor = make_actor(config)
        actor.load_state_dict(data["actor"] if is_policy_file(data) else data["agent"]["actor"])
    except CheckpointError:
        raise
    except Exception as exc:
        raise CheckpointError(
            f"{path} does not hold a usable actor ({type(exc).__name__}: {first_line(exc)})"
        ) from None
    info = {k: data[k] for k in ("evaluation", "env_steps", "wall_s") if k in data}
    return Policy(actor, config.to_dict(), str(path), info)
