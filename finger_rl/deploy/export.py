"""Deployable policies: a trained actor as one standalone file whose output is joint torque.

    finger-rl export runs/fast-ddpg-s0 --format torchscript --out policy.pt
    finger-rl export runs/fast-ddpg-s0/best.pt --format onnx --out policy.onnx

The exported module is FoldedTorquePolicy (TorquePolicy rewritten with fewer operations): it is
measured faster than the plain TorquePolicy export (scripts/bench_policy.py prints the folded /
unfolded ONNX ratio in one run: 0.74 and 0.90 on this machine), so it stays.
Input "observation": (N, 8) float32, the env's observation in its order and units (w_s, w_l,
theta1-3 in rad, theta_dot1-3 in rad/s; see FingerTrajectoryEnv); a policy trained with
observe_scale takes (N, 9), the finger scale appended. Output "torque": (N, 3) float32, the
MCP, PIP and DIP torques in N m,

    torque = TORQUE_SCALE * clip(actor(observation), -1, 1),

exactly what the env applies for the actor's action (the actor's action_scale is inside the
actor, TORQUE_SCALE = 0.1 N m inside the export). A generalist's export takes its 28 network
inputs instead (metadata input_names) and, for a residual one, computes its whole torque,
TORQUE_SCALE * clip(actor(x) + base(x), -1, 1), the base in float64 inside
(finger_rl.deploy.residual). A controller needs neither finger_rl nor its config to use the file:

    torch.jit.load("policy.pt")(obs)                                               # TorchScript
    onnxruntime.InferenceSession("policy.onnx").run(None, {"observation": obs})[0]  # ONNX

Before anything is written, the export is loaded back from its bytes and run on
CHECK_OBSERVATIONS observations; it must agree with the torch policy (its action x 0.1) to
TOLERANCE_NM. The file is then written atomically. Where it came from (source, config, algo)
is stored in the file: TorchScript's extra file META_FILE, ONNX's metadata_props.

How each format is written and loaded back (TorchScript traced and frozen, ONNX through either
torch.onnx exporter) is in finger_rl.deploy.export_formats; its names are importable from here too.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

import finger_rl
from finger_rl.agents.networks import LEAK, SELECTOR_DIM
from finger_rl.deploy import network as nw
from finger_rl.deploy import residual
from finger_rl.deploy.export_formats import (
    CHECK_OBSERVATIONS,
    INPUT_NAME,
    OUTPUT_NAME,
    check_observations,
    onnx_bytes,
    onnx_exporter,
    onnx_runner,
    require,
    torchscript_bytes,
    torchscript_runner,
)
from finger_rl.errors import ExportError
from finger_rl.io import atomic_write_bytes, first_line
from finger_rl.learn.policy import load_policy
from finger_rl.tasks.env_checks import TORQUE_SCALE

FORMATS = ("torchscript", "onnx")
EXPORT_FORMAT = "finger_rl/exported-policy-v1"
TOLERANCE_NM = 1e-6


class TorquePolicy(nn.Module):
    """observation (N, 8), or (N, 9) with the scale -> joint torque (N, 3) in N m:
    TORQUE_SCALE * clip(actor(obs), -1, 1)."""

    def __init__(self, actor: nn.Module):
        super().__init__()

        self.actor = copy.deepcopy(actor).eval()
        self.register_buffer("torque_scale", torch.tensor(TORQUE_SCALE, dtype=torch.float32))

    def forward(self, observation):
        return torch.clamp(self.actor(observation), -1.0, 1.0) * self.torque_scale


class FoldedTorquePolicy(nn.Module):
    """TorquePolicy rewritten for inference with fewer, larger operations; what is exported.

    - The observation normalisation (obs - center) / spread is folded into the first layers'
      weights and biases.
    - The selector branch's first layer and the trunk's first layer read the whole observation
      through zero-padded weights, so there is no slice and no concatenation: the trunk's first
      layer is W_h h + W_s' obs + b'.
    - The output is tanh(z) x (action_scale x TORQUE_SCALE). The clip to [-1, 1] is dropped,
      being the identity for action_scale <= 1 (what every config validates).
    - For a SAC actor only the mean rows of the last layer are kept (its deterministic action).

    It is the same function up to float32 rounding; export_policy checks it against the torch
    policy to TOLERANCE_NM before writing anything. Works for Actor and SACActor."""

    def __init__(self, actor: nn.Module):
        super().__init__()

        actor = copy.deepcopy(actor).eval()
        scale = actor.action_scale.detach().double()
        if not bool((scale <= 1.0).all()):
            raise ExportError(
                f"action_scale {scale.tolist()} has an entry above 1; "
                "the folded export assumes the clip is the identity"
            )
        self.leak = LEAK
        norm = actor.norm
        center = norm.center.double() if norm.enabled else torch.zeros_like(norm.center, dtype=torch.float64)
        spread = norm.spread.double() if norm.enabled else torch.ones_like(norm.spread, dtype=torch.float64)
        n_in = center.numel()
        selector = [m for m in actor.selector_branch.modules() if isinstance(m, nn.Linear)]
        trunk = [m for m in actor.trunk if isinstance(m, nn.Linear)]

        def linear(weight, bias):
            layer = nn.Linear(weight.shape[1], weight.shape[0])
            with torch.no_grad():
                layer.weight.copy_(weight.float())
                layer.bias.copy_(bias.float())
            return layer

        def fold(weight, bias, columns):  # weight acts on normalised inputs `columns`; return it on raw obs
            w = torch.zeros(weight.shape[0], n_in, dtype=torch.float64)
            w[:, columns] = weight.double() / spread[columns]
            return w, bias.double() - w[:, columns] @ center[columns]

        first_sel = fold(selector[0].weight.detach(), selector[0].bias.detach(), slice(0, SELECTOR_DIM))
        self.selector = nn.ModuleList(
            [linear(*first_sel)] + [linear(m.weight.detach(), m.bias.detach()) for m in selector[1:]]
        )
        w0, b0 = trunk[0].weight.detach(), trunk[0].bias.detach()
        h_width = selector[-1].out_features
        self.trunk_h = nn.Linear(h_width, w0.shape[0], bias=False)
        with torch.no_grad():
            self.trunk_h.weight.copy_(w0[:, :h_width])
        self.trunk_obs = linear(*fold(w0[:, h_width:], b0, slice(SELECTOR_DIM, n_in)))
        last = trunk[-1]
        rest = [linear(m.weight.detach(), m.bias.detach()) for m in trunk[1:-1]]
        rest.append(linear(last.weight.detach()[:3], last.bias.detach()[:3]))
        self.trunk = nn.ModuleList(rest)
        self.register_buffer("out_scale", (scale * TORQUE_SCALE).float())

    def forward(self, observation):
        h = observation
        for layer in self.selector:
            h = torch.nn.functional.leaky_relu(layer(h), self.leak)
        # one Gemm
        z = torch.nn.functional.leaky_relu(
            torch.addmm(self.trunk_obs(observation), h, self.trunk_h.weight.t()), self.leak
        )
        for layer in self.trunk[:-1]:
            z = torch.nn.functional.leaky_relu(layer(z), self.leak)
        return torch.tanh(self.trunk[-1](z)) * self.out_scale


@dataclass
class ExportResult:
    path: Path
    format: str
    exporter: str
    bytes: int
    max_abs_diff_nm: float  # export against the torch policy x 0.1 on the check observations
    observations: int
    metadata: dict

    def summary(self) -> str:
        return (
            f"wrote {self.path} ({self.format} via {self.exporter}, {self.bytes / 1024:.1f} KiB): "
            f"{self.metadata['input'].split(':')[0]} -> {OUTPUT_NAME} (N, 3) float32 in N m; "
            f"max |export - torch policy x 0.1| = {self.max_abs_diff_nm:.2e} "
            f"N m on {self.observations} observations"
        )


def _policy_torque(policy, obs) -> np.ndarray:
    """The torch policy's torque for (N, 8) or, with observe_scale, (N, 9) observations: its
    action through the Policy API (the 9th column passed as each row's scale), clipped and
    x TORQUE_SCALE as the env applies it."""

    scale = obs[:, 8].astype(float) if obs.shape[1] == 9 else None
    return TORQUE_SCALE * np.clip(policy(obs[:, :8], scale=scale), -1.0, 1.0)


# -- the export ---------------------------------------------------------------------------------------------
def export_policy(source, fmt: str, out, exporter: str | None = None, policy=None) -> ExportResult:
    """Export the policy of `source` (a run directory, a checkpoint or policy file, or
    'pretrained') as `fmt` to the file `out`. `exporter` picks the ONNX exporter ("dynamo" or
    "torchscript", default onnx_exporter()). Raises ExportError if the export disagrees with the
    torch policy by more than TOLERANCE_NM; nothing is written then. policy: the already loaded
    policy of `source` (finger_rl.load_policy), not loaded again."""

    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; use one of {', '.join(FORMATS)}")
    if fmt == "onnx":
        require("onnx", "ONNX export")
        require("onnxruntime", "Checking an ONNX export")
        exporter = exporter or onnx_exporter()
        if exporter not in ("dynamo", "torchscript"):
            raise ExportError(f"unknown ONNX exporter {exporter!r}; use dynamo or torchscript")
        if exporter == "dynamo":
            require("onnxscript", "The dynamo ONNX exporter")
    else:
        exporter = "torch.jit.trace+optimize_for_inference"

    policy = load_policy(source) if policy is None else policy
    if getattr(policy, "told_hardware", False):
        raise ExportError(
            f"a hardware policy has no {fmt} export: its step keeps a history a stateless graph cannot "
            "(use --format c for the default base and computed-torque-predicted, or finger-rl serve)"
        )
    names = nw.input_names(policy)
    base = None
    if (
        names is not None
    ):  # a generalist: its actor (and a residual's base) over its own network input, unfolded
        module = residual.GeneralistTorque(policy.actor, TORQUE_SCALE).eval()
        obs = nw.check_observations(nw.read_actor(policy.actor, TORQUE_SCALE, names), CHECK_OBSERVATIONS)
        reference = nw.torch_torque(policy.actor, obs, TORQUE_SCALE)
        inputs = (
            f"{INPUT_NAME} (N, {len(names)}) float32: the "
            "generalist's network input in the order of input_names, "
            "built each step by finger_rl.agents.generalist.network_input "
            "from the observation and the policy's own history"
        )
        base = residual.actor_base(policy.actor)
    else:
        module = FoldedTorquePolicy(policy.actor).eval()
        with_scale = bool(getattr(policy, "observe_scale", False))
        obs = check_observations(with_scale=with_scale)
        reference = _policy_torque(policy, obs)
        inputs = (
            f"{INPUT_NAME} (N, {8 + with_scale}) float32: w_s, w_l, theta1-3 (rad), theta_dot1-3 (rad/s)"
            + (", finger scale" if with_scale else "")
        )
    metadata = {
        "format": EXPORT_FORMAT,
        "source": str(policy.source),
        "config": policy.config.get("name"),
        "algo": policy.config.get("algo", "ddpg"),
        "input": inputs,
        "output": f"{OUTPUT_NAME} (N, 3) float32: MCP, PIP, DIP joint torque (N m)",
        "torque_scale_nm": float(TORQUE_SCALE),
        "action_scale": [float(x) for x in policy.config.get("action_scale", (1.0, 1.0, 1.0))],
        "finger_rl_version": finger_rl.__version__,
        "torch_version": torch.__version__,
        "exporter": exporter,
        **({"input_names": names} if names is not None else {}),
        **(
            {
                "base": base.kind,
                "torque": f"{TORQUE_SCALE:g} x clip(actor(x) + base(x), -1, 1)",
                "base_formula": base.formula(),
                "base_sizes": "any: the chain constants scale with x[8] (s^5, s^4), exact for Table 1",
            }
            if base is not None
            else {}
        ),
    }
    example = torch.from_numpy(np.ascontiguousarray(obs[:2], np.float32))
    try:
        with torch.no_grad():
            data = (
                torchscript_bytes(module, example, metadata)
                if fmt == "torchscript"
                else onnx_bytes(module, example, metadata, exporter)
            )
        run = torchscript_runner(data) if fmt == "torchscript" else onnx_runner(data)
    except ExportError:
        raise
    except Exception as exc:  # the exporters raise many types; say which one failed, in one line
        first = first_line(exc, 160)
        raise ExportError(f"the {fmt} export ({exporter}) failed: {type(exc).__name__}: {first}") from None
    got = np.asarray(run(obs), dtype=float)
    if got.shape != reference.shape:
        raise ExportError(
            f"the {fmt} export returned shape {got.shape} for "
            f"{obs.shape} observations; expected {reference.shape}"
        )
    diff = float(np.abs(got - reference).max())
    if not diff <= TOLERANCE_NM:
        raise ExportError(
            f"the {fmt} export disagrees with the torch policy by "
            f"{diff:.3g} N m (> {TOLERANCE_NM:g}); nothing written"
        )
    path = atomic_write_bytes(out, data)
    return ExportResult(Path(path), fmt, exporter, len(data), diff, len(obs), metadata)
