"""The base of a residual generalist in the exports: the whole torque from the network input.

A residual generalist's action is clip(actor(x) + base(x), -1, 1) (finger_rl.agents.generalist,
base_action): base(x) is the robust computed torque of finger_rl.control.demonstrator on the nominal
Table 1 chain at the policy's size x[8], from q = x[2:5], v = x[5:8] and the reference
x[13:22], plus, for base "computed-torque+disturbance", the disturbance estimate x[25:28].
An export of `policy.actor` alone would give the residual only; the exports (TorchScript, ONNX,
C) therefore compute

    torque = TORQUE_SCALE x clip(actor(x) + base(x), -1, 1)                          (N m)

The chain's constants are baked at size 1 and scaled by the size x[8]: Table 1 scales lengths
by s, masses by s^3 and inertias by s^5 (finger.Finger.mass_properties, source "paper"), so
every mass-matrix and Coriolis constant (A, B, E, d11c, d22c, d33: mass x length^2) is s^5 times
its size-1 value and the gravity constants (mass x length) s^4 times; exact, no fit (the tests
hold the base against demonstrator.computed_torque at random sizes to 1e-5 N m, and every
export checks itself on inputs of sizes 0.9-1.25). So one export serves every finger size;
what x[8] says is what it computes for.

ComputedTorqueBase is the base in torch ops (float64 inside: the exports agree with the float64
policy to 2e-8 N m on float32 inputs); c_chain and c_function write it in C99 float, with cosf (libm).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from finger_rl.agents.generalist_step import base_action
from finger_rl.control.demonstrator import LABEL_LIMIT, OMEGA_N
from finger_rl.deploy.cliteral import float_literal
from finger_rl.sim.chain import ChainBatch
from finger_rl.tasks.env_checks import TORQUE_SCALE

BASE_FORMULA = (
    "base(x) = computed torque on the nominal Table 1 chain "
    "at size x[8] (finger_rl.control.demonstrator.computed_torque): "
    "a = x[19:22] + kd (x[16:19] - x[5:8]) + kp (x[13:16] - "
    "x[2:5]); tau = clip(bias + alpha M a, -limit, limit), "
    "M = M(q), bias = C(q, v) v + g(q) at q = x[2:5], v = "
    "x[5:8], alpha in [0, 1] the largest keeping every joint "
    "within limit; base = tau / TORQUE_SCALE"
)
BASE_FLOPS = (
    193  # per call of c_function with c_chain, counted by hand (multiplies, adds, 3 divisions, compares)
)
BASE_TRIG = 9  # cosf calls per call of c_function (in c_chain) (sines as shifted cosines)
CHAIN_CONSTANTS, BASE_CONSTANTS = 11, 5  # floats c_chain_constants and c_base_constants write


@dataclass(frozen=True)
class BaseParameters:
    """What a residual generalist's base needs: the size-1 chain constants, gains, limit, kind."""

    kind: str  # "computed-torque" or "computed-torque+disturbance"
    couplings: tuple  # A, B, E (kg m^2)
    diagonal: tuple  # d11c, d22c, d33 (kg m^2)
    gravity: tuple  # g x g1: (N m) per joint cosine term
    kp: float  # 1/s^2
    kd: float  # 1/s
    limit_nm: tuple  # per joint
    torque_scale: float  # N m per unit action

    @property
    def with_disturbance(self) -> bool:
        return self.kind == "computed-torque+disturbance"

    def formula(self) -> str:
        return BASE_FORMULA + (" + x[25:28] (the disturbance estimate)" if self.with_disturbance else "")


def base_parameters(kind: str) -> BaseParameters | None:
    """The parameters of base `kind` (generalist.BASES), None for "none": the ones
    generalist_step.base_action uses (computed_torque's default gains and limit, ChainBatch at size 1)."""

    if kind == "none":
        return None
    chain = ChainBatch([1.0])
    one = lambda a: float(np.asarray(a).reshape(-1)[0])  # noqa: E731
    return BaseParameters(
        kind,
        (one(chain.A), one(chain.B), one(chain.E)),
        (one(chain.d11c), one(chain.d22c), one(chain.d33)),
        tuple(chain.g * one(k) for k in chain.g1),
        OMEGA_N**2,
        2.0 * OMEGA_N,
        tuple(float(v) for v in LABEL_LIMIT),
        float(TORQUE_SCALE),
    )


def actor_base(actor) -> BaseParameters | None:
    """The base of a generalist actor (its `base` attribute; none for every other actor)."""
    return base_parameters(getattr(actor, "base", "none"))


def reference_base(x, kind: str) -> np.ndarray:
    """The policy's own base action (N, 3) for inputs x, in float64: generalist_step.base_action on the
    nominal chains at the rows' sizes x[:, 8]."""

    x = np.asarray(x, float)
    model = ChainBatch(x[:, 8])  # the chains are built once per size (chain.chain_parameters keeps them)
    return base_action(model, x, kind)


class ComputedTorqueBase(nn.Module):
    """x (N, 28) -> the base action (N, 3), computed in `dtype` (module docstring)."""

    def __init__(self, p: BaseParameters, dtype=torch.float64):
        super().__init__()
        self.dtype, self.with_disturbance = dtype, p.with_disturbance
        self.kp, self.kd = p.kp, p.kd
        for name, values in (
            ("couplings", p.couplings),
            ("diagonal", p.diagonal),
            ("gravity", p.gravity),
            ("limit", p.limit_nm),
        ):
            self.register_buffer(name, torch.tensor(values, dtype=dtype))
        self.register_buffer("inverse_torque_scale", torch.tensor(1.0 / p.torque_scale, dtype=dtype))

    def forward(self, x):
        x = x.to(self.dtype)
        s = x[:, 8]
        s4 = s * s * s * s
        s5 = s4 * s
        q1, q2, q3, v1, v2, v3 = (x[:, i] for i in range(2, 8))
        a = x[:, 19:22] + self.kd * (x[:, 16:19] - x[:, 5:8]) + self.kp * (x[:, 13:16] - x[:, 2:5])
        A, B, E = (self.couplings[i] * s5 for i in range(3))
        d11c, d22c, d33 = (self.diagonal[i] * s5 for i in range(3))
        c2, c3, c23 = torch.cos(q2), torch.cos(q3), torch.cos(q2 + q3)
        sn2, sn3, sn23 = torch.sin(q2), torch.sin(q3), torch.sin(q2 + q3)
        d23 = d33 + E * c3
        d13 = d23 + B * c23
        d22 = d22c + 2 * E * c3
        d12 = d22 + A * c2 + B * c23
        d11 = d11c + 2 * A * c2 + 2 * B * c23 + 2 * E * c3
        a1, a2, a3 = a[:, 0], a[:, 1], a[:, 2]
        push = torch.stack(
            [d11 * a1 + d12 * a2 + d13 * a3, d12 * a1 + d22 * a2 + d23 * a3, d13 * a1 + d23 * a2 + d33 * a3],
            1,
        )
        # C(q, v) v = Ddot v - 1/2 (v^T dD/dq_k v)_k, as chain.ChainBatch.bias (D depends on theta2,
        # theta3 only). dD/dtheta2: entries 11, 12, 13 (the rest 0)
        p2 = (-2 * A * sn2 - 2 * B * sn23, -A * sn2 - B * sn23, -B * sn23)
        # dD/dtheta3: entries 11 12 13 22 23
        p3 = (
            -2 * B * sn23 - 2 * E * sn3,
            -B * sn23 - 2 * E * sn3,
            -B * sn23 - E * sn3,
            -2 * E * sn3,
            -E * sn3,
        )
        # p2 has entries 11, 12, 13 only: the zip stops there, and p3's 22 and 23 come next
        e11, e12, e13 = (u * v2 + w * v3 for u, w in zip(p2, p3, strict=False))
        e22, e23 = p3[3] * v3, p3[4] * v3
        quad2 = p2[0] * v1 * v1 + 2 * (p2[1] * v1 * v2 + p2[2] * v1 * v3)
        quad3 = p3[0] * v1 * v1 + p3[3] * v2 * v2 + 2 * (p3[1] * v1 * v2 + p3[2] * v1 * v3 + p3[4] * v2 * v3)
        g3 = self.gravity[2] * s4 * torch.cos(q1 + q2 + q3)
        g2 = self.gravity[1] * s4 * torch.cos(q1 + q2) + g3
        g1 = self.gravity[0] * s4 * torch.cos(q1) + g2
        bias = torch.stack(
            [
                e11 * v1 + e12 * v2 + e13 * v3 + g1,
                e12 * v1 + e22 * v2 + e23 * v3 - 0.5 * quad2 + g2,
                e13 * v1 + e23 * v2 - 0.5 * quad3 + g3,
            ],
            1,
        )
        # alpha: the largest in [0, 1] that keeps every joint within the limit (joints with push 0 do not
        # bound it)
        edge = torch.where(push > 0, self.limit, -self.limit)
        room = torch.where(
            push != 0,
            (edge - bias) / torch.where(push != 0, push, torch.ones_like(push)),
            torch.ones_like(push),
        )
        alpha = torch.clamp(torch.min(room, dim=1, keepdim=True).values, 0.0, 1.0)
        tau = torch.minimum(torch.maximum(bias + alpha * push, -self.limit), self.limit)
        action = tau * self.inverse_torque_scale
        return action + x[:, 25:28] if self.with_disturbance else action


class GeneralistTorque(nn.Module):
    """x (N, n) float32 -> torque (N, 3) float32 in N m: TORQUE_SCALE x clip(actor(x) + base(x), -1, 1),
    without the base for a non-residual actor."""

    def __init__(self, actor: nn.Module, torque_scale: float):
        super().__init__()
        self.actor = copy.deepcopy(actor).eval()
        p = actor_base(actor)
        self.base = ComputedTorqueBase(p) if p is not None else None
        self.torque_scale = float(torque_scale)

    def forward(self, x):
        action = self.actor(x)
        if self.base is not None:
            action = (action.to(torch.float64) + self.base(x)).to(torch.float32)
        return torch.clamp(action, -1.0, 1.0) * self.torque_scale


def _c_float(v) -> str:
    return float_literal(np.float32(v))


def c_chain_constants(p: BaseParameters) -> str:
    """The nominal chain's constants as `static const float` (size-1 values, module docstring):
    what nominal_chain needs, for the base and for the generalist's controller (ccontroller.py)."""
    rows = [
        ("BASE_A", p.couplings[0], "kg m^2, at size 1 (x s^5)"),
        ("BASE_B", p.couplings[1], ""),
        ("BASE_E", p.couplings[2], ""),
        ("BASE_D11C", p.diagonal[0], ""),
        ("BASE_D22C", p.diagonal[1], ""),
        ("BASE_D33", p.diagonal[2], ""),
        ("BASE_G1", p.gravity[0], "N m, at size 1 (x s^4)"),
        ("BASE_G2", p.gravity[1], ""),
        ("BASE_G3", p.gravity[2], ""),
    ]
    lines = [
        f"static const float {name} = {_c_float(v)};" + (f" /* {note} */" if note else "")
        for name, v, note in rows
    ]
    lines.append(f"static const float BASE_INV_TORQUE_SCALE = {_c_float(1.0 / p.torque_scale)};")
    lines.append(f"static const float BASE_HALF_PI = {_c_float(np.pi / 2)};")
    return "\n".join(lines) + "\n"


def c_base_constants(p: BaseParameters) -> str:
    """The base's own constants: its gains and torque limit."""
    lines = [
        f"static const float BASE_KP = {_c_float(p.kp)}; /* 1/s^2 */",
        f"static const float BASE_KD = {_c_float(p.kd)}; /* 1/s */",
        "static const float BASE_LIMIT[3] = {" + ", ".join(_c_float(v) for v in p.limit_nm) + "}; /* N m */",
    ]
    return "\n".join(lines) + "\n"


def c_chain() -> str:
    """static void nominal_chain(s, q, v, m, bias): M(q) and C(q, v) v + g(q) of the nominal Table 1
    chain at size s in C99 float (libm's cosf only), ComputedTorqueBase's formulas."""
    return """/* the nominal Table 1 chain at size s (finger_rl.deploy.residual): M(q)'s entries 11, 12, 13, 22, 23, 33 into m,
 * C(q, v) v + g(q) into bias (N m); the constants at size 1, scaled by s^5 (M, C) and s^4 (g) */
static void nominal_chain(float s, const float q[3], const float v[3], float m[6], float bias[3])
{
    const float s4 = s * s * s * s, s5 = s4 * s;
    const float q1 = q[0], q2 = q[1], q3 = q[2], v1 = v[0], v2 = v[1], v3 = v[2];
    const float A = BASE_A * s5, B = BASE_B * s5, E = BASE_E * s5, d33 = BASE_D33 * s5;
    /* sin x as cos(x - pi/2) (within 1e-7): GCC fuses a sinf and a cosf of one angle into sincosf, outside C99 */
    const float c2 = cosf(q2), c3 = cosf(q3), c23 = cosf(q2 + q3);
    const float sn2 = cosf(q2 - BASE_HALF_PI), sn3 = cosf(q3 - BASE_HALF_PI), sn23 = cosf(q2 + q3 - BASE_HALF_PI);
    const float d23 = d33 + E * c3, d13 = d23 + B * c23, d22 = BASE_D22C * s5 + 2.0f * E * c3;
    const float d12 = d22 + A * c2 + B * c23, d11 = BASE_D11C * s5 + 2.0f * A * c2 + 2.0f * B * c23 + 2.0f * E * c3;
    const float p211 = -2.0f * A * sn2 - 2.0f * B * sn23, p212 = -A * sn2 - B * sn23, p213 = -B * sn23;
    const float p311 = -2.0f * B * sn23 - 2.0f * E * sn3, p312 = -B * sn23 - 2.0f * E * sn3, p313 = -B * sn23 - E * sn3;
    const float p322 = -2.0f * E * sn3, p323 = -E * sn3;
    const float e11 = p211 * v2 + p311 * v3, e12 = p212 * v2 + p312 * v3, e13 = p213 * v2 + p313 * v3;
    const float e22 = p322 * v3, e23 = p323 * v3;
    const float quad2 = p211 * v1 * v1 + 2.0f * (p212 * v1 * v2 + p213 * v1 * v3);
    const float quad3 = p311 * v1 * v1 + p322 * v2 * v2 + 2.0f * (p312 * v1 * v2 + p313 * v1 * v3 + p323 * v2 * v3);
    const float g3 = BASE_G3 * s4 * cosf(q1 + q2 + q3), g2 = BASE_G2 * s4 * cosf(q1 + q2) + g3, g1 = BASE_G1 * s4 * cosf(q1) + g2;
    m[0] = d11; m[1] = d12; m[2] = d13; m[3] = d22; m[4] = d23; m[5] = d33;
    bias[0] = e11 * v1 + e12 * v2 + e13 * v3 + g1;
    bias[1] = e12 * v1 + e22 * v2 + e23 * v3 - 0.5f * quad2 + g2;
    bias[2] = e13 * v1 + e23 * v2 - 0.5f * quad3 + g3;
}
"""  # noqa: E501 (C source, emitted line for line)


def c_function(p: BaseParameters) -> str:
    """static void base_action(obs, base): ComputedTorqueBase in C99 float, on nominal_chain."""
    disturbance = " + obs[25 + j]" if p.with_disturbance else ""
    return f"""/* the residual's base: computed torque on the nominal Table 1 chain at the size obs[8] (finger_rl.deploy.residual; the formula is in finger_policy.h) */
static void base_action(const float obs[FINGER_POLICY_OBS_DIM], float base[3])
{{
    float m[6], a[3], push[3], bias[3], alpha = 1.0f;
    int j;
    nominal_chain(obs[8], obs + 2, obs + 5, m, bias);
    for (j = 0; j < 3; ++j) a[j] = obs[19 + j] + BASE_KD * (obs[16 + j] - obs[5 + j]) + BASE_KP * (obs[13 + j] - obs[2 + j]);
    push[0] = m[0] * a[0] + m[1] * a[1] + m[2] * a[2];
    push[1] = m[1] * a[0] + m[3] * a[1] + m[4] * a[2];
    push[2] = m[2] * a[0] + m[4] * a[1] + m[5] * a[2];
    for (j = 0; j < 3; ++j) {{ /* alpha: the largest in [0, 1] keeping every joint within BASE_LIMIT */
        float room = 1.0f;
        if (push[j] > 0.0f) room = (BASE_LIMIT[j] - bias[j]) / push[j];
        else if (push[j] < 0.0f) room = (-BASE_LIMIT[j] - bias[j]) / push[j];
        if (room < alpha) alpha = room;
    }}
    if (alpha < 0.0f) alpha = 0.0f;
    for (j = 0; j < 3; ++j) {{
        float tau = bias[j] + alpha * push[j];
        tau = tau > BASE_LIMIT[j] ? BASE_LIMIT[j] : (tau < -BASE_LIMIT[j] ? -BASE_LIMIT[j] : tau);
        base[j] = tau * BASE_INV_TORQUE_SCALE{disturbance};
    }}
}}
"""  # noqa: E501 (C source, emitted line for line)
