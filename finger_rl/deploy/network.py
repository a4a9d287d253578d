"""A trained actor as plain arrays: the dense layers the C export writes, read from the torch
modules of `policy.actor` (not from the agents' private helpers), and a numpy forward pass of
exactly what the C computes.

Every actor finger_rl trains has the same shape (finger_rl/agents/ddpg.py, sac.py):

    x = (obs - center) / spread            if actor.norm.enabled, else x = obs
    h = selector_branch(x[:k])             Linear/LeakyReLU layers, k = its first in_features
    z = trunk(concat(h, x[k:]))            Linear/LeakyReLU layers
    action = tanh(z[:3]) * action_scale    DDPG/TD3: the trunk ends in Tanh on 3 outputs;
                                           SAC: the trunk ends in 6 (mean, log-std), the
                                           deterministic action is tanh(mean)

The observation's width is read from the actor (norm.center), not assumed to be 8, so a policy
that observes more (the scale with observe_scale) is exported the same way. The generalist's
actor (finger_rl.agents.generalist.Actor: tanh(net((x @ expand.T - mean) / std)) x action_scale) has
no branch: its fixed expansion and normalisation fold (in float64) into its first Linear, which
becomes the "selector branch" over the whole input vector, and the rest is the trunk; its input
is the policy's own network input (finger_rl.agents.generalist_step.network_input), named in the
header. The torque is TORQUE_SCALE x clip(action, -1, 1), as the env applies it; for a residual
generalist the action is the actor's plus its base (finger_rl.deploy.residual),
which the C computes after the network (`base`).
Anything else in the modules (another layer type, a shape that does not chain) is an
ExportError naming it; the export then checks the arrays numerically against the torch actor.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from finger_rl.deploy import residual
from finger_rl.deploy.export_formats import check_observations as export_observations
from finger_rl.errors import ExportError

ACTION_DIM = 3
# layers with at least this many weights get int8 weights in the int8 variant: all but the trunk's first
# (10 x 256), whose quantisation tripled the error for 2.5 KB (max 5.9e-4 against 1.9e-4 N m, pretrained)
INT8_MIN_WEIGHTS = 3000
INT8_LEVELS = 127  # symmetric int8: q in [-127, 127], w = q x scale (one scale per output)
OBS_NAMES = (
    "w_s, selector weight of the sinusoidal path (-)",
    "w_l, selector weight of the linear path (-)",
    "theta1, MCP angle, phalanx 1 from x0 (rad, rest pi/2)",
    "theta2, PIP angle relative to phalanx 1 (rad)",
    "theta3, DIP angle relative to phalanx 2 (rad)",
    "theta_dot1 (rad/s)",
    "theta_dot2 (rad/s)",
    "theta_dot3 (rad/s)",
    "finger scale s (-, observe_scale policies)",
)


@dataclass
class Dense:
    """y = act(W x + b); W (out, in) float32. slope: the LeakyReLU slope, or None for none."""

    weight: np.ndarray
    bias: np.ndarray
    slope: float | None
    quant: np.ndarray | None = None  # int8 weights (out, in), when quantised
    quant_scale: np.ndarray | None = None  # (out,) float32: W ~ quant x quant_scale[:, None]

    @property
    def n_in(self) -> int:
        return self.weight.shape[1]

    @property
    def n_out(self) -> int:
        return self.weight.shape[0]


@dataclass
class ActorNetwork:
    """The actor as arrays; `kind` is "deterministic" (DDPG/TD3), "sac-mean" or "generalist"."""

    kind: str
    obs_dim: int
    selector_dim: int
    center: np.ndarray | None  # None: no observation normalisation
    spread: np.ndarray | None
    selector: list = field(default_factory=list)  # Dense layers of the selector branch
    # Dense layers of the trunk; the last one keeps its first 3 rows
    trunk: list = field(default_factory=list)
    action_scale: np.ndarray = None
    torque_scale: float = 0.1
    weights: str = "float32"  # or "int8"
    input_names: list | None = None  # what each input is, where it is not the env's observation
    input_range: tuple | None = (
        None  # (centre, spread) of the inputs seen in training, where not in center/spread
    )
    base: object = (
        None  # residual.BaseParameters of a residual generalist: its action is the network's plus this base
    )
    controller: object = (
        None  # ccontroller.ControllerParameters of a generalist's export: its whole step in C
    )

    @property
    def layers(self):
        return self.selector + self.trunk

    def macs(self) -> int:
        """Multiply-accumulates per call (the rows the C evaluates)."""
        return sum(d.n_in * d.n_out for d in self.layers)

    def parameters(self) -> int:
        return sum(d.weight.size + d.bias.size for d in self.layers)

    def weight_bytes(self) -> int:
        """Bytes of const data the C holds: weights, biases, scales, normalisation."""
        total = 4 * (self.action_scale.size + (0 if self.center is None else 2 * self.obs_dim))
        for d in self.layers:
            total += 4 * d.bias.size + (
                d.quant.size + 4 * d.quant_scale.size if d.quant is not None else 4 * d.weight.size
            )
        if self.base is not None:
            total += 4 * (residual.CHAIN_CONSTANTS + residual.BASE_CONSTANTS)
        elif (
            self.controller is not None
        ):  # the controller's disturbance estimate needs the chain without the base
            total += 4 * residual.CHAIN_CONSTANTS
        return total + (4 * self.controller.const_floats() if self.controller is not None else 0)

    def observation_names(self):
        if self.input_names is not None:
            return list(self.input_names)
        return [
            OBS_NAMES[i] if i < len(OBS_NAMES) else f"input {i} (as the actor was trained)"
            for i in range(self.obs_dim)
        ]


def _leaves(module):
    for child in module.children():
        if isinstance(child, nn.Sequential):
            yield from _leaves(child)
        else:
            yield child


def _dense_layers(module, where):
    """Linear layers, each with the activation that follows it: (Dense list, ends_in_tanh)."""
    layers, tanh_end = [], False
    for m in _leaves(module):
        if tanh_end:
            raise ExportError(
                f"{where}: a {type(m).__name__} after the final Tanh; the C export does not know this actor"
            )
        if isinstance(m, nn.Linear):
            w = m.weight.detach().float().numpy().copy()
            b = (
                m.bias.detach().float().numpy().copy()
                if m.bias is not None
                else np.zeros(w.shape[0], np.float32)
            )
            if layers and layers[-1].n_out != w.shape[1]:
                raise ExportError(
                    f"{where}: a Linear of {w.shape[1]} inputs after one of {layers[-1].n_out} outputs"
                )
            layers.append(Dense(w, b, None))
        elif isinstance(m, nn.LeakyReLU) and layers and layers[-1].slope is None:
            layers[-1].slope = float(m.negative_slope)
        elif isinstance(m, nn.Tanh) and layers:
            tanh_end = True
        else:
            raise ExportError(
                f"{where}: unsupported module {type(m).__name__} for "
                "the C export (Linear, LeakyReLU and a final Tanh only)"
            )
    if not layers:
        raise ExportError(f"{where} holds no Linear layer")
    return layers, tanh_end


def input_names(policy):
    """The names of a generalist policy's network inputs (finger_rl.agents.generalist.INPUTS), else None
    (the env's observation, OBS_NAMES): the policy's own input_names."""
    return getattr(policy, "input_names", None)


def read_generalist(actor: nn.Module, torque_scale: float, input_names=None) -> ActorNetwork:
    """The ActorNetwork of a generalist's actor (module docstring), through its buffers
    `expand`, `mean`, `std`, `action_scale` and its Linear/LeakyReLU `net`."""
    layers, tanh_end = _dense_layers(actor.net, "net")
    if (
        tanh_end
        or len(layers) < 2
        or any(d.slope is None for d in layers[:-1])
        or layers[-1].slope is not None
        or layers[-1].n_out != ACTION_DIM
    ):
        raise ExportError(
            f"the generalist's net must be Linear/LeakyReLU layers ending in a Linear of {ACTION_DIM}"
        )
    first = next(m for m in _leaves(actor.net) if isinstance(m, nn.Linear))
    w, b = first.weight.detach().double(), first.bias.detach().double()
    std, mean, expand = (
        actor.std.detach().double(),
        actor.mean.detach().double(),
        actor.expand.detach().double(),
    )
    folded = (w / std) @ expand  # W ((E x - mean) / std) + b = (W / std) E x + (b - W (mean / std))
    layers[0] = Dense(
        folded.float().numpy().copy(), (b - w @ (mean / std)).float().numpy().copy(), layers[0].slope
    )
    n_in = int(expand.shape[1])
    names = list(input_names) if input_names is not None and len(input_names) == n_in else None
    scale = actor.action_scale.detach().float().numpy().reshape(-1).copy()
    # the expansion starts with the inputs themselves
    seen = (mean[:n_in].float().numpy().copy(), std[:n_in].float().numpy().copy())
    return ActorNetwork(
        "generalist",
        n_in,
        n_in,
        None,
        None,
        layers[:1],
        layers[1:],
        scale,
        float(torque_scale),
        input_names=names,
        input_range=seen,
        base=residual.actor_base(actor),
    )


def read_actor(actor: nn.Module, torque_scale: float, input_names=None) -> ActorNetwork:
    """The ActorNetwork of a finger_rl actor (Actor or SACActor), through its modules
    `norm`, `selector_branch`, `trunk` and buffer `action_scale`; or of a generalist's actor
    (read_generalist; `input_names` name its inputs)."""
    if not hasattr(actor, "norm") and all(
        hasattr(actor, n) for n in ("expand", "mean", "std", "net", "action_scale")
    ):
        return read_generalist(actor, torque_scale, input_names)
    for name in ("norm", "selector_branch", "trunk", "action_scale"):
        if not hasattr(actor, name):
            raise ExportError(
                f"the actor ({type(actor).__name__}) has no `{name}`; the "
                "C export reads norm, selector_branch, trunk, action_scale"
            )
    norm = actor.norm
    obs_dim = int(norm.center.numel())
    enabled = bool(norm.enabled)
    selector, sel_tanh = _dense_layers(actor.selector_branch, "selector_branch")
    trunk, tanh_end = _dense_layers(actor.trunk, "trunk")
    if sel_tanh or any(d.slope is None for d in selector):
        raise ExportError("selector_branch: every Linear must be followed by a LeakyReLU")
    if any(d.slope is None for d in trunk[:-1]) or trunk[-1].slope is not None:
        raise ExportError(
            "trunk: every hidden Linear must be followed by a LeakyReLU, and the last by Tanh or nothing"
        )
    k = selector[0].n_in
    if trunk[0].n_in != selector[-1].n_out + obs_dim - k:
        raise ExportError(
            f"trunk input {trunk[0].n_in} != selector output "
            f"{selector[-1].n_out} + the {obs_dim - k} other observations"
        )
    last = trunk[-1]
    if tanh_end and last.n_out == ACTION_DIM:
        kind = "deterministic"
    elif not tanh_end and last.n_out == 2 * ACTION_DIM:  # SAC: (mean, log-std); the action is tanh(mean)
        kind = "sac-mean"
        trunk[-1] = Dense(last.weight[:ACTION_DIM].copy(), last.bias[:ACTION_DIM].copy(), None)
    else:
        raise ExportError(
            f"trunk ends in {last.n_out} outputs {'with' if tanh_end else 'without'} "
            "Tanh: neither DDPG/TD3's (3, Tanh) nor SAC's (6)"
        )
    center = norm.center.detach().float().numpy().copy() if enabled else None
    spread = norm.spread.detach().float().numpy().copy() if enabled else None
    scale = actor.action_scale.detach().float().numpy().reshape(-1).copy()
    if scale.shape != (ACTION_DIM,):
        raise ExportError(f"action_scale has shape {scale.shape}; expected ({ACTION_DIM},)")
    return ActorNetwork(kind, obs_dim, k, center, spread, selector, trunk, scale, float(torque_scale))


def quantise_int8(net: ActorNetwork) -> ActorNetwork:
    """A copy whose layers of >= INT8_MIN_WEIGHTS weights hold symmetric int8 weights with one
    float32 scale per output (max |w| of the row / 127); the small layers stay float32, and so
    does a generalist's first layer (one int8 scale per row of it gave 0.13 N m of error)."""
    layers = []
    folded = (
        net.kind == "generalist"
    )  # its first layer holds the folded normalisation: columns orders of magnitude apart
    for i, d in enumerate(net.layers):
        d = Dense(d.weight, d.bias, d.slope)
        if d.weight.size >= INT8_MIN_WEIGHTS and not (folded and i == 0):
            top = np.abs(d.weight).max(axis=1)
            scale = np.where(top > 0, top / INT8_LEVELS, 1.0).astype(np.float32)
            d.quant = np.clip(np.rint(d.weight / scale[:, None]), -INT8_LEVELS, INT8_LEVELS).astype(np.int8)
            d.quant_scale = scale
        layers.append(d)
    n = len(net.selector)
    return dataclasses.replace(net, selector=layers[:n], trunk=layers[n:], weights="int8")


def _apply(d: Dense, x):
    if d.quant is not None:  # the C: accumulate q x in float, then x scale, + bias
        y = (x @ d.quant.T.astype(np.float32)) * d.quant_scale + d.bias
    else:
        y = x @ d.weight.T + d.bias
    y = y.astype(np.float32)
    return y if d.slope is None else np.where(y > 0, y, np.float32(d.slope) * y).astype(np.float32)


def torque(net: ActorNetwork, obs) -> np.ndarray:
    """What the C computes, in numpy float32: obs (N, obs_dim) -> torque (N, 3) in N m."""
    x = np.asarray(obs, np.float32)
    if net.center is not None:
        x = ((x - net.center) / net.spread).astype(np.float32)
    h = x[:, : net.selector_dim]
    for d in net.selector:
        h = _apply(d, h)
    z = np.concatenate([h, x[:, net.selector_dim :]], axis=1)
    for d in net.trunk:
        z = _apply(d, z)
    action = (np.tanh(z) * net.action_scale).astype(np.float32)
    if net.base is not None:  # the C's base, in float32 too
        with torch.no_grad():
            action = (
                action
                + residual.ComputedTorqueBase(net.base, torch.float32)(
                    torch.from_numpy(np.asarray(obs, np.float32))
                ).numpy()
            )
    return (np.float32(net.torque_scale) * np.clip(action, -1.0, 1.0)).astype(np.float32)


def torch_torque(actor: nn.Module, obs, torque_scale: float) -> np.ndarray:
    """The reference: torque_scale x clip(action, -1, 1) for the actor's own input (N, obs_dim),
    the action being actor(obs), plus the base in float64 for a residual generalist (the policy's
    own arithmetic, finger_rl.agents.generalist_step.base_action)."""
    with torch.no_grad():
        action = actor(torch.as_tensor(np.asarray(obs, np.float32))).double().numpy()
    kind = getattr(actor, "base", "none")
    if kind != "none":
        action = action + residual.reference_base(np.asarray(obs, np.float32), kind)
    return torque_scale * np.clip(action, -1.0, 1.0)


def check_observations(net: ActorNetwork, n: int = 1000, seed: int = 0) -> np.ndarray:
    """n deterministic float32 observations of the actor's width: finger_rl.deploy.export's (named
    selectors, angles over the range and beyond, velocities to +-30 rad/s, scales 0.9-1.25 as
    the 9th input), and any further inputs drawn within centre +- 2 spread of the actor's norm
    (a generalist's: of the inputs it was trained on)."""
    base = export_observations(n, seed=seed, with_scale=net.obs_dim >= 9)
    if net.obs_dim <= base.shape[1]:
        return np.ascontiguousarray(base[:, : net.obs_dim])
    extra = net.obs_dim - base.shape[1]
    center, spread = (net.center, net.spread) if net.center is not None else net.input_range or (None, None)
    center = center[base.shape[1] :] if center is not None else np.zeros(extra, np.float32)
    spread = spread[base.shape[1] :] if spread is not None else np.ones(extra, np.float32)
    more = np.random.default_rng(seed + 1).uniform(-2.0, 2.0, (n, extra)) * spread + center
    return np.ascontiguousarray(np.concatenate([base, more], axis=1), dtype=np.float32)
