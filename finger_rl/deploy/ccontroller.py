"""The generalist's whole 1 kHz step in C: its network input built on the device, not in Python.

A generalist's torch actor reads the policy's own network input (finger_rl.agents.generalist.INPUTS,
28 numbers), which GeneralistPolicy builds each step from the 8 numbers the prosthesis measures
and what it keeps itself (its size, clock, last action, last observation, disturbance
estimate). The C export of a generalist therefore writes, beside `finger_policy(obs, torque)`,

    int finger_controller_reset(finger_controller_state *s, float scale);
    int finger_controller_step(finger_controller_state *s, const float raw[8], float torque_Nm[3]);
    int finger_controller_inputs(const finger_controller_state *s, const float raw[8], float x[28]);

raw being the env's observation (w_s, w_l, theta1-3, theta_dot1-3). The step is GeneralistPolicy's:
the raw numbers clipped to the env's bounds, disturbance_update (on nominal_chain, the base's
chain in finger_rl.deploy.residual), the reference (demonstrator.warped_reference_1: launch warp,
path, soft clip below the upper edge), network_input, then finger_policy's arithmetic, and the
history committed into the caller-owned struct (no malloc, no static state). Everything is
float32; libm's cosf and expf besides tanhf, and its own series for log1p (no logf).

finger_rl.deploy.cstep calls it from Python (what `finger-rl serve` runs for a generalist when a
C compiler is found) and puts it beside the Python policy (the export's and serve's checks, the tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from finger_rl.agents.generalist_step import DISTURBANCE_GAIN
from finger_rl.control.demonstrator import BRAKE_BETA, OFFSET
from finger_rl.deploy import residual
from finger_rl.deploy.cliteral import float_literal
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE, observation_space

RAW_DIM = 8  # w_s, w_l, theta1-3, theta_dot1-3: the env's observation
INPUTS = 28  # finger_rl.agents.generalist.INPUTS (a first-generation actor reads the first 25)
STATUS = {"OK": 0, "BAD_INPUT": 1, "EPISODE_OVER": 2}
# the caller-owned state, in this order (the C struct and ControllerState are both written from it)
STATE_FIELDS = (
    ("scale", "float", 1, "the finger's size s, set by finger_controller_reset"),
    ("step", "int", 1, "control steps since the reset: the policy's clock is step x 1 ms"),
    ("previous_action", "float", 3, "the last action in [-1, 1] (torque / 0.1 N m), zeros at the start"),
    (
        "previous_obs",
        "float",
        RAW_DIM,
        "the last raw observation, clipped to the env's bounds (unused at step 0)",
    ),
    ("disturbance", "float", 3, "the disturbance estimate (action units), zeros at the start"),
)
LOG1P_TERMS = 9  # 2 atanh(u) = 2 (u + u^3/3 + ... + u^17/17), u <= 1/3: the rest is below 1e-9 relative
# per step besides finger_policy's arithmetic, counted by hand: clip 16, selector and clock 11,
# reference 3 x 95 (warp 21, path 37, soft clip 36 with ctrl_log1p), disturbance 51, torque 3; then
# the disturbance's nominal_chain, counted by its trace (residual.CHAIN_FLOPS)
STEP_FLOPS = 366 + residual.CHAIN_FLOPS
# cosf per step besides finger_policy's (6 in the reference, the rest in the disturbance's
# nominal_chain); and 3 expf
STEP_TRIG = 6 + residual.CHAIN_TRIG


@dataclass(frozen=True)
class ControllerParameters:
    """What the C step bakes in, from the policy file and finger_rl's constants."""

    launch_s: tuple  # the launch warp's time per joint
    edge_rad: tuple  # the reference's soft clip: the upper joint limits less the margins
    offset: tuple  # rad / (pi / 2) of each joint's path at rest
    beta: float  # 1/rad, the soft clip's sharpness
    gain: float  # the disturbance estimate's low-pass per step
    low: tuple  # the env's observation bounds (the policy clips its input to them)
    high: tuple
    scale_range: tuple  # the sizes finger_controller_reset accepts
    rate_hz: float  # 1 / the control period
    episode_steps: int
    torque_scale: float

    def constants(self):
        """(C name, value, note) of every `static const float` the step uses: a tuple is an array."""
        return [
            ("CTRL_LOW", self.low, "the env's observation bounds: raw is clipped to them"),
            ("CTRL_HIGH", self.high, ""),
            ("CTRL_LAUNCH", self.launch_s, "s, the launch warp per joint"),
            (
                "CTRL_EDGE",
                self.edge_rad,
                "rad, where the reference's soft clip sits (upper limit less margin)",
            ),
            ("CTRL_OFFSET", self.offset, "rad / (pi / 2) of each joint's path at rest"),
            ("CTRL_BETA", self.beta, "1/rad"),
            ("CTRL_RATE", self.rate_hz, "1/s: one step is 1 / CTRL_RATE"),
            ("CTRL_GAIN", self.gain, "the disturbance estimate's low-pass per step"),
            ("CTRL_SCALE_RANGE", self.scale_range, "the sizes finger_controller_reset accepts"),
            ("CTRL_LOG1P", tuple(1.0 / (2 * k + 1) for k in range(LOG1P_TERMS)), "ctrl_log1p's series"),
        ]

    def const_floats(self) -> int:
        return sum(len(v) if isinstance(v, tuple) else 1 for _, v, _ in self.constants())


def parameters(policy) -> ControllerParameters:
    """The controller of a GeneralistPolicy: its reference (launch, margin) and finger_rl's constants."""
    launch, margin = policy.reference
    margin = np.broadcast_to(np.asarray(margin, float), 3)
    space = observation_space(observe_scale=False)
    return ControllerParameters(
        tuple(float(t) for t in launch),
        tuple((fg.JOINT_UPPER - margin).tolist()),
        tuple(float(o) for o in OFFSET),
        float(BRAKE_BETA),
        float(DISTURBANCE_GAIN),
        tuple(space.low.tolist()),
        tuple(space.high.tolist()),
        (float(fg.SCALE_MIN), float(fg.SCALE_MAX)),
        1.0 / tr.CONTROL_DT,
        int(tr.EPISODE_STEPS),
        float(TORQUE_SCALE),
    )


def header_comment(p: ControllerParameters) -> str:
    """The controller's part of finger_policy.h's comment: its interface, state and contract."""
    fields = "\n".join(
        f" *     {kind} {name}{f'[{n}]' if n > 1 else ''};  {note}" for name, kind, n, note in STATE_FIELDS
    )
    return f"""
 * The whole per-step controller (finger_rl.deploy.ccontroller), for a prosthesis that measures only
 * the selector, the joint angles and velocities each 1 ms:
 *   int finger_controller_reset(finger_controller_state *s, float scale);   start an episode (cycle) at size scale
 *   int finger_controller_step(finger_controller_state *s, const float raw[8], float torque_Nm[3]);
 *   int finger_controller_inputs(const finger_controller_state *s, const float raw[8], float x[28]);  x, no commit
 * raw = w_s, w_l, theta1, theta2, theta3 (rad), theta_dot1-3 (rad/s): obs[0..7] above, as measured now.
 * The step builds the network input obs[0..{INPUTS - 1}] as finger_rl.agents.generalist.GeneralistPolicy does (raw clipped to the
 * env's bounds; the clock step / {p.rate_hz:g} s; the reference at (step + 0.5) / {p.rate_hz:g} s from the selector now and one
 * step before; the disturbance estimate updated with gain {p.gain:g} from the nominal chain at size s), computes the torque
 * as finger_policy does, and commits the step into *s. The state is the caller's (no malloc, no static state):
 *   typedef struct {{
{fields}
 *   }} finger_controller_state;
 * Returns FINGER_CONTROLLER_OK (0); FINGER_CONTROLLER_BAD_INPUT (1) for a raw number that is not finite, or a scale
 * outside [{p.scale_range[0]:g}, {p.scale_range[1]:g}] (from reset, or in a state never reset); FINGER_CONTROLLER_EPISODE_OVER (2) after {p.episode_steps} steps:
 * then torque_Nm is zero and *s unchanged, and the caller holds the finger (finger-rl serve: its safe hold).
 * Float32 throughout; libm's cosf and expf besides tanhf (log1p by its own series). Per step besides finger_policy:
 * about {STEP_FLOPS} FLOPs, {STEP_TRIG} cosf and 3 expf (counted by hand and by the chain's trace). It agrees with the Python policy (float64 inputs,
 * torch actor) to float32: each step from the policy's state on the same readings, and each driving its own finger,
 * within 1e-5 N m per step over whole episodes with float32 weights (tests/deploy/test_ccontroller.py; the export's own
 * check); with int8 weights the network's own error (about 8e-3 N m) dominates. Kept on
 * another run's readings with its own state, its disturbance estimate integrates the float32 differences: up to ~5e-5 N m."""  # noqa: E501 (C source, emitted line for line)


def header_declarations() -> str:
    """The controller's #defines, struct and prototypes in finger_policy.h."""
    kinds = {"float": "float", "int": "int"}
    fields = "\n".join(
        f"    {kinds[kind]} {name}{f'[{n}]' if n > 1 else ''}; /* {note} */"
        for name, kind, n, note in STATE_FIELDS
    )
    codes = "\n".join(f"#define FINGER_CONTROLLER_{name} {code}" for name, code in STATUS.items())
    return f"""#define FINGER_CONTROLLER_RAW_DIM {RAW_DIM}
#define FINGER_CONTROLLER_INPUTS {INPUTS}
{codes}

typedef struct finger_controller_state {{
{fields}
}} finger_controller_state;

int finger_controller_reset(finger_controller_state *s, float scale);
int finger_controller_inputs(const finger_controller_state *s, const float raw[FINGER_CONTROLLER_RAW_DIM], float x[FINGER_CONTROLLER_INPUTS]);
int finger_controller_step(finger_controller_state *s, const float raw[FINGER_CONTROLLER_RAW_DIM], float torque_Nm[3]);
"""  # noqa: E501 (C source, emitted line for line)


def c_source(p: ControllerParameters) -> str:
    """The controller's C (after policy_action and nominal_chain in finger_policy.c)."""
    consts = []
    for name, value, note in p.constants():
        if isinstance(value, tuple):
            decl = (
                f"static const float {name}[{len(value)}] = "
                f"{{{', '.join(float_literal(np.float32(v)) for v in value)}}};"
            )
        else:
            decl = f"static const float {name} = {float_literal(np.float32(value))};"
        consts.append(decl + (f" /* {note} */" if note else ""))
    torque = float_literal(np.float32(p.torque_scale))
    return (
        "/* ---- the generalist's controller: its network input "
        "built here (finger_rl.deploy.ccontroller) ---- */\n"
        + "\n".join(consts)
        + f"""

/* log(1 + z) for z in [0, 1] to float32 precision: 2 atanh(u), u = z / (2 + z) <= 1/3, by its series (no logf) */
static float ctrl_log1p(float z)
{{
    const float u = z / (2.0f + z), u2 = u * u;
    float sum = CTRL_LOG1P[{LOG1P_TERMS - 1}];
    int k;
    for (k = {LOG1P_TERMS - 2}; k >= 0; --k) sum = sum * u2 + CTRL_LOG1P[k];
    return 2.0f * u * sum;
}}

/* joint j's reference (theta, theta_dot, theta_ddot) at time t for the weights w and their rates dw:
 * finger_rl.control.demonstrator.warped_reference_1 (launch warp, path, soft clip below CTRL_EDGE) */
static void ctrl_reference(int j, const float w[2], const float dw[2], float t, float ref[3])
{{
    const float T = CTRL_LAUNCH[j] > 1e-12f ? CTRL_LAUNCH[j] : 1e-12f, h = BASE_HALF_PI;
    float te = t, d1 = 1.0f, d2 = 0.0f;
    if (t < T) {{
        const float x = t / T;
        te = T * x * x * (3.0f - 3.0f * x + x * x);
        d1 = x * (6.0f - 9.0f * x + 4.0f * x * x);
        d2 = (6.0f - 18.0f * x + 12.0f * x * x) / T;
    }}
    {{
        const float us = cosf(h * te - h), dus = h * cosf(h * te), ddus = -h * h * us; /* sin as cos(x - pi/2): see nominal_chain */
        const float q = h * (CTRL_OFFSET[j] * (w[0] + w[1]) + w[0] * us + w[1] * te);
        const float v = h * (CTRL_OFFSET[j] * (dw[0] + dw[1]) + dw[0] * us + dw[1] * te + (w[0] * dus + w[1]) * d1);
        const float a = h * (2.0f * (dw[0] * dus + dw[1]) * d1 + w[0] * (ddus * d1 * d1 + dus * d2) + w[1] * d2);
        /* the soft clip q -> edge - softplus(edge - q), v and a by its slope, from z = exp(-|beta (edge - q)|) */
        const float y = CTRL_BETA * (CTRL_EDGE[j] - q), z = expf(y > 0.0f ? -y : y), lift = ctrl_log1p(z) / CTRL_BETA;
        const float slope = y > 0.0f ? 1.0f / (1.0f + z) : z / (1.0f + z), curve = z / ((1.0f + z) * (1.0f + z));
        ref[0] = y > 0.0f ? q - lift : CTRL_EDGE[j] - lift;
        ref[1] = slope * v;
        ref[2] = slope * a - CTRL_BETA * curve * v * v;
    }}
}}

/* the disturbance estimate after observing o (finger_rl.agents.generalist.disturbance_update): the last action less what the nominal
 * chain needs for the observed motion, M (v - v_prev) / dt + C v + g at the interval's midpoint, low-passed */
static void ctrl_disturbance(const finger_controller_state *s, const float o[8], float d[3])
{{
    const float *p = s->previous_obs;
    float q[3], v[3], acc[3], m[6], bias[3], needed[3];
    int j;
    for (j = 0; j < 3; ++j) {{
        q[j] = 0.5f * (o[2 + j] + p[2 + j]);
        v[j] = 0.5f * (o[5 + j] + p[5 + j]);
        acc[j] = (o[5 + j] - p[5 + j]) * CTRL_RATE;
    }}
    nominal_chain(s->scale, q, v, m, bias);
    needed[0] = m[0] * acc[0] + m[1] * acc[1] + m[2] * acc[2] + bias[0];
    needed[1] = m[1] * acc[0] + m[3] * acc[1] + m[4] * acc[2] + bias[1];
    needed[2] = m[2] * acc[0] + m[4] * acc[1] + m[5] * acc[2] + bias[2];
    for (j = 0; j < 3; ++j)
        d[j] = s->disturbance[j] + CTRL_GAIN * ((s->previous_action[j] - needed[j] * BASE_INV_TORQUE_SCALE) - s->disturbance[j]);
}}

/* the step's clipped observation o and network input x (finger_rl.agents.generalist.network_input), or a status */
static int ctrl_inputs(const finger_controller_state *s, const float raw[8], float o[8], float x[FINGER_CONTROLLER_INPUTS])
{{
    const float *p = s->step > 0 ? s->previous_obs : o;
    float w[2], dw[2];
    int j;
    if (s->step < 0 || s->step >= {p.episode_steps}) return FINGER_CONTROLLER_EPISODE_OVER;
    /* a state never reset (zeroed, or stack garbage) has no size in range: refuse it */
    if (!(s->scale >= CTRL_SCALE_RANGE[0] && s->scale <= CTRL_SCALE_RANGE[1])) return FINGER_CONTROLLER_BAD_INPUT;
    for (j = 0; j < 8; ++j) {{
        if (!isfinite(raw[j])) return FINGER_CONTROLLER_BAD_INPUT;
        o[j] = raw[j] < CTRL_LOW[j] ? CTRL_LOW[j] : (raw[j] > CTRL_HIGH[j] ? CTRL_HIGH[j] : raw[j]);
    }}
    for (j = 0; j < 2; ++j) {{ /* the selector mid-step and its rate (none at the start) */
        w[j] = s->step > 0 ? 0.5f * (p[j] + o[j]) : o[j];
        dw[j] = s->step > 0 ? (o[j] - p[j]) * CTRL_RATE : 0.0f;
    }}
    for (j = 0; j < 8; ++j) x[j] = o[j];
    x[8] = s->scale;
    x[9] = (float)s->step / CTRL_RATE;
    for (j = 0; j < 3; ++j) {{
        float ref[3];
        ctrl_reference(j, w, dw, ((float)s->step + 0.5f) / CTRL_RATE, ref);
        x[10 + j] = s->previous_action[j];
        x[13 + j] = ref[0];
        x[16 + j] = ref[1];
        x[19 + j] = ref[2];
        x[22 + j] = p[5 + j];
        x[25 + j] = 0.0f;
    }}
    if (s->step > 0) ctrl_disturbance(s, o, x + 25);
    return FINGER_CONTROLLER_OK;
}}

int finger_controller_reset(finger_controller_state *s, float scale)
{{
    int j;
    if (!(scale >= CTRL_SCALE_RANGE[0] && scale <= CTRL_SCALE_RANGE[1])) return FINGER_CONTROLLER_BAD_INPUT;
    s->scale = scale;
    s->step = 0;
    for (j = 0; j < 3; ++j) s->previous_action[j] = s->disturbance[j] = 0.0f;
    for (j = 0; j < 8; ++j) s->previous_obs[j] = 0.0f;
    return FINGER_CONTROLLER_OK;
}}

int finger_controller_inputs(const finger_controller_state *s, const float raw[FINGER_CONTROLLER_RAW_DIM], float x[FINGER_CONTROLLER_INPUTS])
{{
    float o[8];
    return ctrl_inputs(s, raw, o, x);
}}

int finger_controller_step(finger_controller_state *s, const float raw[FINGER_CONTROLLER_RAW_DIM], float torque_Nm[3])
{{
    float o[8], x[FINGER_CONTROLLER_INPUTS], action[3];
    int j;
    const int status = ctrl_inputs(s, raw, o, x);
    if (status != FINGER_CONTROLLER_OK) {{
        for (j = 0; j < 3; ++j) torque_Nm[j] = 0.0f;
        return status;
    }}
    policy_action(x, action);
    for (j = 0; j < 3; ++j) {{
        s->previous_action[j] = action[j];
        s->disturbance[j] = x[25 + j];
        torque_Nm[j] = {torque} * action[j];
    }}
    for (j = 0; j < 8; ++j) s->previous_obs[j] = o[j];
    s->step += 1;
    return FINGER_CONTROLLER_OK;
}}
"""  # noqa: E501 (C source, emitted line for line)
    )
