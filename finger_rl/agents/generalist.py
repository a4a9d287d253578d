"""The generalist policy: one controller for every intent, finger size and a finger not quite Table 1.

    policy = finger_rl.agents.generalist.load("finger_rl/pretrained/generalist.pt")
    policy.reset(scale=1.1)                  # a finger of size 1.1 starts an episode
    action = policy(obs)                     # the paper's 8 numbers -> 3 actions in [-1, 1]

What a prosthesis can measure is all it sees. Its network input (INPUTS, 28 numbers) is the
env's observation (w_s, w_l, theta1-3, theta_dot1-3) followed by what the policy keeps itself:
its own size (the scale given to reset), its own clock (steps since reset x 1 ms; a policy with
its past actions knows how many steps it has taken, and the desired path is a function of time
that angles alone do not give once the selector moves), its own previous action (zeros at the
start), the reference the demonstrator tracks, computed from the selector it has seen and its
clock alone (reference_features: the desired angles, velocities and accelerations with the
launch warp and the upper-edge brake of finger_rl.control.demonstrator; no finger parameter enters),
the velocities it observed one step before (the current ones at the start), and its estimate
of the torque its nominal model does not explain (disturbance_update): the last applied action
minus what the Table 1 finger at its size needs for the motion it observed, low-passed over
about 10 ms. The passive joint torque is invisible in the angles at any one instant (the
physiological stiffness needs up to 0.6 of joint 1's 0.1 N m, and the first generalist, which
had only the one-step acceleration, missed it by 4.5-6 mm); in that estimate it is plain, to
0.01 of the action scale, under 1 mrad noise and a 20 % heavier distal (tests).

A residual actor (the shipped one; `actor.residual`) adds its output to the policy's own base
action: the robust computed torque of finger_rl.control.demonstrator on the nominal Table 1 model at
its size, from the observed state and the reference inputs, i.e. the nominal teacher's action
had it only these sensors (EpisodeMemory.base). The launch from rest lies on the range edges, where
a 2 % error of the MCP torque flips the PIP's first acceleration negative; the base gives it
exactly, and the network learns what the base lacks (mostly the passive torque, from the
disturbance estimate). A first-generation file (INPUTS_V1, 25 inputs, not residual) still loads.
How each step's input, base and action are computed is in finger_rl.agents.generalist_step.

`policy.actor` maps the vector to its output: a plain nn.Module of a fixed linear expansion, an
affine input normalisation, Linear layers with LeakyReLU, and tanh times a per-joint action
scale (1, 0.6, 0.35). The file holds only tensors and JSON-able metadata
(torch.load(weights_only=True) reads it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch import nn

from finger_rl.agents.generalist_step import (
    EpisodeMemory,
    FingerMemory,
)
from finger_rl.control.demonstrator import ACTION_SCALE, LAUNCH_S, UPPER_MARGIN_RAD
from finger_rl.errors import ActionError, CheckpointError
from finger_rl.io import atomic_torch_save, first_line, load_safe
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import input_bounds

FORMAT = "finger_rl/generalist-v1"
INPUTS = (
    "w_s",
    "w_l",
    "theta1",
    "theta2",
    "theta3",
    "theta_dot1",
    "theta_dot2",
    "theta_dot3",
    "scale",
    "time_s",
    "previous_action1",
    "previous_action2",
    "previous_action3",
    "theta_ref1",
    "theta_ref2",
    "theta_ref3",
    "theta_dot_ref1",
    "theta_dot_ref2",
    "theta_dot_ref3",
    "theta_ddot_ref1",
    "theta_ddot_ref2",
    "theta_ddot_ref3",
    "previous_theta_dot1",
    "previous_theta_dot2",
    "previous_theta_dot3",
    "disturbance1",
    "disturbance2",
    "disturbance3",
)
INPUTS_V1 = INPUTS[:25]  # the first generalist's layout (no disturbance estimate); its files still load
_N_INPUTS = len(INPUTS)
# what a residual actor's output is added to
BASES = ("none", "computed-torque", "computed-torque+disturbance")
PRETRAINED = Path(__file__).parents[1] / "pretrained" / "generalist.pt"
LEAK = 0.01


def _expansion(n_inputs=_N_INPUTS) -> torch.Tensor:
    """The fixed linear map INPUTS (25) -> features (34): the inputs, then the tracking errors
    theta_ref - theta and theta_dot_ref - theta_dot, and the acceleration estimate
    (theta_dot - previous theta_dot) / 1 ms. They are linear in the inputs, but given apart (and
    normalised by their own spread) they are well-conditioned inputs instead of the small
    difference of two large ones."""
    n = n_inputs
    rows = [np.eye(n)]
    for a, b, gain in (
        ("theta_ref", "theta", 1.0),
        ("theta_dot_ref", "theta_dot", 1.0),
        ("theta_dot", "previous_theta_dot", 1.0 / tr.CONTROL_DT),
    ):
        e = np.zeros((3, n))
        for j in range(3):
            e[j, INPUTS.index(f"{a}{j + 1}")], e[j, INPUTS.index(f"{b}{j + 1}")] = gain, -gain
        rows.append(e)
    return torch.as_tensor(np.concatenate(rows), dtype=torch.float32)


class Actor(nn.Module):
    """tanh(MLP((E x - mean) / std)) * action_scale, x the INPUTS vector (N, 25), E the fixed
    expansion that appends the tracking errors and the acceleration estimate (_expansion)."""

    def __init__(self, hidden=(256, 256, 128), mean=None, std=None, n_inputs=_N_INPUTS, base="none"):
        super().__init__()
        if base not in BASES:
            raise CheckpointError(f"unknown base {base!r}; use one of {', '.join(BASES)}")
        # what its output is added to (EpisodeMemory.base): nothing, or the policy's own computed torque
        self.base = base
        self.register_buffer("expand", _expansion(n_inputs))
        n = self.expand.shape[0]
        self.register_buffer(
            "mean", torch.zeros(n) if mean is None else torch.as_tensor(mean, dtype=torch.float32)
        )
        self.register_buffer(
            "std", torch.ones(n) if std is None else torch.as_tensor(std, dtype=torch.float32)
        )
        self.register_buffer("action_scale", torch.as_tensor(ACTION_SCALE, dtype=torch.float32))
        layers, width = [], n
        for h in hidden:
            layers += [nn.Linear(width, h), nn.LeakyReLU(LEAK)]
            width = h
        layers.append(nn.Linear(width, 3))
        self.net = nn.Sequential(*layers)
        self.hidden = tuple(hidden)

    @property
    def residual(self) -> bool:
        return self.base != "none"

    @property
    def n_inputs(self) -> int:
        """How many of INPUTS it reads (the first n): 28, or 25 for a first-generation file."""
        return self.expand.shape[1]

    @classmethod
    def fitted(cls, hidden, x, n_inputs=_N_INPUTS, base="none"):
        """An actor whose normalisation is the spread of the inputs x (N, >= n_inputs)."""
        feats = np.asarray(x, float)[:, :n_inputs] @ _expansion(n_inputs).numpy().T
        std = feats.std(0)
        std[std < 1e-6] = 1.0
        return cls(hidden, feats.mean(0), std, n_inputs, base)

    def forward(self, x):
        return torch.tanh(self.net((x @ self.expand.T - self.mean) / self.std)) * self.action_scale


class GeneralistPolicy:
    """The paper's 8 numbers in, one step at a time; the action (3,) in [-1, 1] out.

    reset(scale=s) starts an episode for a finger of size s (default 1.0); the policy keeps its
    size, clock, previous action and disturbance estimate itself. `last_input` is the network
    input of the last call (all of INPUTS; a first-generation actor reads the first 25).
    lean (default True) builds it in plain floats (FingerMemory); False: with the batch's arrays
    (EpisodeMemory, N = 1), the reference the lean one is tested and timed against.

    residual (default True): whether a residual actor's learned output is added to its base.
    False is the base alone (the same policy with the network's output zeroed: the robust
    computed torque on the nominal model, from the same inputs; finger_rl.load_policy(name,
    residual=False)); a CheckpointError for an actor that is not residual.
    """

    lean = True

    def __init__(self, actor: Actor, metadata: dict | None = None, source: str = "", residual: bool = True):
        if not residual and not actor.residual:
            raise CheckpointError(
                f"{source or 'this generalist'} has no residual (its actor acts alone): residual=False "
                "asks for a base it does not have"
            )
        self.actor = actor.eval()
        # whether the learned residual is added to the base (False: the base alone)
        self.residual = bool(residual)
        self.metadata = dict(metadata or {})
        self.source = source
        self.observe_scale = True
        # what finger_rl.cli.app's evaluate reads from a policy: the finger it was trained around
        self.config = {
            "name": "generalist",
            "algo": "imitation",
            "inertia": "paper",
            "damping": "none",
            "stiffness": "none",
            "observe_scale": True,
        }
        self.reference = reference_of(self.metadata)
        self.base = actor.base  # kept: a deployment may stand its backend in for self.actor
        self._bounds = input_bounds(8)
        self.reset()

    def reset(self, selector=None, scale=None):
        """Start an episode (selector is accepted for evaluate.rollout and ignored: the policy
        reads the weights from each observation)."""
        self.scale = 1.0 if scale is None else fg.validate_scale(scale)
        self.episode = _Episodes(self, [self.scale])

    # the episode's state, as the deployments read it (finger_rl.deploy.cstep)
    step = property(lambda self: self.episode.step)
    memory = property(lambda self: self.episode.memory)
    last_input = property(
        lambda self: None if self.episode.last_input is None else self.episode.last_input[0]
    )

    @property
    def input_names(self) -> list:
        """The names of its network inputs, INPUTS: what its export and C build read, and what
        tells a deployment that it builds them itself each step (finger_rl.deploy)."""
        return list(INPUTS)

    def trained_finger(self):
        """None: it was trained around the paper's finger (at every size), as Policy's says."""
        return None

    @property
    def previous_action(self):
        return self.memory.previous[0]

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=float)
        if x.shape != (8,):
            raise ActionError(
                "the generalist takes one observation of the paper's 8 numbers "
                f"(w_s, w_l, theta1-3, theta_dot1-3), got shape {x.shape}"
            )
        return self.episode(x[None])[0]

    def _checked(self, x, step):
        """Observations (N, 8) as read: finite, within the episode, clipped to the env's bounds."""
        if not np.isfinite(x).all():
            raise ActionError("policy input holds NaN or inf")
        if step >= tr.EPISODE_STEPS:
            raise ActionError(
                f"the episode has {tr.EPISODE_STEPS} steps; call reset(scale=...) to start another"
            )
        return np.clip(x, *self._bounds)

    def batched(self, scales):
        """The policy for N fresh episodes of fingers of sizes `scales` (N,) at once: a callable
        (N, 8) -> (N, 3) keeping each finger's history as reset() and the call do (_Episodes, the
        call's own), with one actor call for every finger (finger_rl.eval.evaluate.rollouts). Leaves
        self's episode alone."""
        return _Episodes(self, [fg.validate_scale(s) for s in np.atleast_1d(scales)])

    def __repr__(self):
        return f"GeneralistPolicy({self.source!r})"


class _Episodes:
    """N episodes of a GeneralistPolicy stepped together, one actor call per step for all: each
    finger's history (EpisodeMemory; one finger: the lean FingerMemory, the same inputs to 1e-12), the clock
    and the last network inputs. The policy's own call is a batch of one."""

    def __init__(self, policy: GeneralistPolicy, scales):
        self.policy, self.n = policy, len(scales)
        lean = policy.lean and self.n == 1
        self.memory = (
            FingerMemory(scales[0], policy.reference, policy.base)
            if lean
            else EpisodeMemory(scales, policy.reference, policy.base)
        )
        self.step = 0
        self.last_input = None

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=float)
        if x.shape != (self.n, 8):
            raise ActionError(
                f"this batch takes {self.n} observations of the paper's 8 numbers, got shape {x.shape}"
            )
        x = self.policy._checked(x, self.step)
        self.last_input = self.memory.inputs(x, self.step)
        # the actor read each step: a deployment may stand in; with residual=False, zeros
        actor = self.policy.actor if self.policy.residual else no_residual
        a = self.memory.action(actor, self.last_input)
        self.memory.advance(x, a)
        self.step += 1
        return a


class BatchedStudent:
    """The policy for a batch of the vector env (finger_rl.tasks.fleet.Batch): start(batch),
    act(batch, obs). Each finger's input is built exactly as GeneralistPolicy builds it
    (EpisodeMemory), from its observation and its size (batch.scales, as reset(scale=...) is told
    it). Without an actor (actor None, `base` given) it only builds the inputs and the base, for a
    teacher that drives (finger_rl.learn.imitation)."""

    def __init__(
        self, actor: Actor | None, launch=LAUNCH_S, margin=UPPER_MARGIN_RAD, base: str | None = None
    ):
        self.actor, self.reference = actor, (launch, margin)
        self.base = actor.base if base is None else base

    def start(self, batch):
        self.memory = EpisodeMemory(list(batch.scales), self.reference, self.base)

    def inputs(self, batch, obs):
        return self.memory.inputs(obs, batch.k)

    def advance(self, obs, applied):
        """Remember what this step observed and applied, for the next step's input."""
        self.memory.advance(obs, applied)

    def act(self, batch, obs):
        a = self.memory.action(self.actor, self.inputs(batch, obs))
        self.advance(obs, a)
        return a


def no_residual(x) -> np.ndarray:
    """The actor's stand-in for the base alone (GeneralistPolicy residual=False): zeros (N, 3)."""
    return np.zeros((len(x), 3))


def reference_of(metadata) -> tuple:
    """(launch, upper margin) of the reference a policy file's actor was trained on."""
    cfg = metadata.get("config", {})
    return tuple(cfg.get("launch", LAUNCH_S)), tuple(cfg.get("upper_margin", UPPER_MARGIN_RAD))


def save(path, actor: Actor, metadata: dict):
    """Write the policy file atomically: tensors and JSON-able metadata only."""
    json.dumps(metadata)  # fails loudly on anything not JSON-able
    state = {k: v.detach().clone() for k, v in actor.state_dict().items()}
    atomic_torch_save(
        path,
        {
            "format": FORMAT,
            "hidden": list(actor.hidden),
            "inputs": list(INPUTS[: actor.n_inputs]),
            "base": actor.base,
            "actor": state,
            "metadata": metadata,
        },
    )


def is_generalist_data(data) -> bool:
    """Whether a loaded policy file (finger_rl.io.load_safe) is a generalist's."""
    return isinstance(data, dict) and data.get("format") == FORMAT


def load(path=PRETRAINED, residual=True) -> GeneralistPolicy:
    """The GeneralistPolicy in a policy file (residual=False: its base alone), or a one-line
    CheckpointError."""
    data = load_safe(path, "generalist policy file")  # never runs code from the file
    if not is_generalist_data(data):
        raise CheckpointError(f"{path} is not a finger_rl generalist policy file")
    return from_data(data, path, residual)


def from_data(data: dict, path, residual=True) -> GeneralistPolicy:
    """The GeneralistPolicy of a loaded generalist policy file's contents (residual=False: its
    base alone)."""
    inputs = tuple(data.get("inputs", ()))
    if inputs not in (INPUTS, INPUTS_V1):
        raise CheckpointError(f"{path} was made for the inputs {data.get('inputs')}, not {list(INPUTS)}")
    try:
        base = data.get("base", "none")  # a first-generation file has no base
        actor = Actor(tuple(data["hidden"]), n_inputs=len(inputs), base=base)
        actor.load_state_dict(data["actor"])
    except Exception as exc:
        raise CheckpointError(
            f"{path} does not hold a usable actor ({type(exc).__name__}: {first_line(exc)})"
        ) from None
    return GeneralistPolicy(actor, data.get("metadata", {}), str(path), residual)
