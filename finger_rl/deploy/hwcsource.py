"""The hardware policy's whole 1 kHz step as C99: finger_policy.h and finger_policy.c of a
HardwarePolicy file (finger_rl.agents.hardware_policy; `finger-rl export --format c`).

    int finger_hardware_reset(finger_hardware_state *s, double scale, int delay, double lag_ms);
    int finger_hardware_step(finger_hardware_state *s, const double raw[8], double torque_Nm[3]);
    int finger_hardware_features(const finger_hardware_state *s, const double raw[8], float x[39]);

raw is the env's observation (w_s, w_l, theta1-3, theta_dot1-3) as measured now, delay the
encoder's lateness d (whole 1 ms steps, 0-10) and lag_ms the actuator's time constant tau (0-30 ms),
what HardwarePolicy.reset(scale=, observation_delay=, action_lag=) is told. This module writes the
default base's step (base "computed-torque-hw-unguarded") and the pieces every base's C shares;
finger_rl.deploy.hwcpredicted writes base "computed-torque-predicted"'s from the same pieces, with
the same interface. The C mirrors the Python step function by function, so a change to the
policy's math is a change to one function here:

    HardwareMemory.features  -> hw_features (its steps 1-4: hw_disturbance, hw_predict, hw_reference
                                with hw_fade and hw_desired, hw_saturated for the base; the edge
                                flags (hw_near_edges); the 39 features)
    residual_of              -> hw_residual (ResidualNet: its standardisation, float32 weights, tanhf,
                                and hw_gate for residual_gate)
    HardwareMemory.command   -> hw_command (step 5's edge rule, hw_edge_ruled, and
                                hw_reachable_fraction for reachable_fraction, step 6's lag inversion)
    HardwareMemory.commit    -> hw_commit (the lag filter), hw_command's end (the history ring, the clock)

The nominal chain's pieces (M(q), C(q, v) v + g(q), the solve by cofactors) are generated from
finger_rl.sim.equations by finger_rl.deploy.ctrace; hw_model_step is ChainBatch.step's RK4 around
them. The model-based part is C double, the network float32 (as torch runs it): the base's
arithmetic amplifies rounding (22500 s^-2 on angle differences, the disturbance estimate's
velocity difference over 1 ms, the lag inversion's 1 / (1 - exp(-1 ms / tau)), about 20 at 20 ms),
so float32 there would leave the Python policy by more than 1e-5 N m. The state is the caller's
struct (no malloc, no static state); libm's cos, exp, expm1, log1p, pow, tanh and tanhf, and
libc's memmove (and at -O3 memcpy and memset), into which the compiler turns some copy and zeroing
loops.
"""

from __future__ import annotations

import math

import numpy as np

from finger_rl.agents import hardware_policy as hp
from finger_rl.control.demonstrator import BRAKE_BETA, OFFSET
from finger_rl.control.hardware import CATCH_UP_S
from finger_rl.deploy.cliteral import double_literal, float_literal
from finger_rl.deploy.ctrace import HALF_PI, CTrace
from finger_rl.model import finger as fg
from finger_rl.sim import equations as eq
from finger_rl.sim.chain import SUBSTEPS, chain_parameters
from finger_rl.sim.variations import LAG_MAX_MS, OBSERVATION_DELAY_MAX
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE, input_bounds

HEADER, SOURCE = "finger_policy.h", "finger_policy.c"  # the names of every C export (cbuild builds them)
RAW_DIM = 8
FEATURES = hp.N_FEATURES
HISTORY = OBSERVATION_DELAY_MAX + 1  # the ring's slots; a delay d uses d + 1 of them
STATUS = {"OK": 0, "BAD_INPUT": 1}
CHAIN_NAMES = tuple(f"HW_{name.upper()}" for name in eq.CONSTANT_NAMES)
# the told values and the lag's gain: every base's state starts with them (reset_text stores them)
TOLD_FIELDS = (
    ("scale", "double", 1, "the finger's size s told at reset"),
    ("delay", "int", 1, "the observation delay d told at reset (steps)"),
    ("lag_ms", "double", 1, "the actuator lag tau told at reset (ms)"),
    ("alpha", "double", 1, "the lag's step gain 1 - exp(-1 ms / tau) (1: no lag)"),
)
# the caller-owned state, in this order (the C struct and hwcstep.HardwareState are both written from it)
STATE_FIELDS = (
    *TOLD_FIELDS,
    ("gain", "double", 1, "the disturbance estimate's gain (0.3; 0.1 with delay or lag)"),
    ("fade_s", "double", 1, "the catch-up reference's fade-in, 30 ms + tau"),
    ("step", "int", 1, "control steps since the reset: the clock is step x 1 ms"),
    ("newest", "int", 1, "the history ring's newest slot, in 0..d"),
    ("applied", "double", 3, "N m: the lag filter's state after the last command (from the commands)"),
    ("history", "double", 3 * HISTORY, "N m: the last d + 1 applied torques, a ring of slots 0..d"),
    ("disturbance", "double", 3, "N m: the disturbance estimate"),
    ("start", "double", 3, "rad: the first observation's angles (the catch-up's start)"),
    ("previous_obs", "double", RAW_DIM, "the last observation, clipped to the env's bounds"),
    ("previous_weights", "double", 2, "the last observation's selector (the reference's rate)"),
)


def _dense_layers(module) -> list:
    """(weight (out, in), bias (out,), tanh after it) of the Linear layers of a ResidualNet or a
    StatePredictor (their `body`: Linear, Tanh, ..., Linear)."""
    linears = [m for m in module.body if hasattr(m, "weight")]
    return [
        (
            m.weight.detach().numpy().astype(np.float32),
            m.bias.detach().numpy().astype(np.float32),
            i + 1 < len(linears),
        )
        for i, m in enumerate(linears)
    ]


def _traced_chain() -> tuple[CTrace, tuple, tuple]:
    """(trace, M's entries, bias) of hw_chain: finger_rl.sim.equations on a C double tracer."""
    trace = CTrace(ctype="double")
    k = eq.scaled(eq.ChainConstants(*map(trace.symbol, CHAIN_NAMES)), trace.symbol("s"))
    q, v = ([trace.symbol(f"{x}[{j}]") for j in range(3)] for x in ("q", "v"))
    return trace, eq.mass_entries(k, q, trace), eq.bias_entries(k, q, v, trace)


def _traced_solve() -> tuple[CTrace, tuple]:
    """(trace, x) of hw_solve: equations.solve (D x = r by D's cofactors) on a C double tracer."""
    trace = CTrace(ctype="double")
    d = [trace.symbol(f"m[{j}]") for j in range(6)]
    r = [trace.symbol(f"r[{j}]") for j in range(3)]
    return trace, eq.solve(d, r)


def _d(v) -> str:
    return double_literal(v)


def darray(name, values, note="") -> str:
    """`static const double name[n] = {...};`, each value read back exactly."""
    values = np.ravel(np.asarray(values, float))
    body = ", ".join(_d(v) for v in values)
    return f"static const double {name}[{values.size}] = {{{body}}};" + (f" /* {note} */" if note else "")


def farray(name, values) -> str:
    """`static const float name[n] = {...};` of float32 values, 8 a line."""
    values = np.ravel(np.asarray(values, np.float32))
    items = [float_literal(v) for v in values]
    lines = [", ".join(items[i : i + 8]) for i in range(0, len(items), 8)]
    return f"static const float {name}[{values.size}] = {{\n    " + ",\n    ".join(lines) + "\n};"


def dconst(name, value, note="") -> str:
    """`static const double name = value;`."""
    return f"static const double {name} = {_d(value)};" + (f" /* {note} */" if note else "")


def constants_text(*own) -> str:
    """The `static const` numbers every base's step uses, from finger_rl's own constants, then the
    base's `own` lines."""
    low, high = input_bounds(RAW_DIM)
    chain = chain_parameters(1.0).constants()
    notes = {"HW_A": "kg m^2, at size 1 (x s^5)", "HW_G1": "N m, at size 1 (x s^4)"}
    lines = [dconst(name, v, notes.get(name, "")) for name, v in zip(CHAIN_NAMES, chain, strict=True)]
    lines += [
        dconst(HALF_PI, math.pi / 2),
        dconst("HW_DT", tr.CONTROL_DT, "s, one control step"),
        dconst("HW_TORQUE_SCALE", TORQUE_SCALE, "N m per unit command"),
        dconst("HW_BETA", BRAKE_BETA, "1/rad, the reference's soft clips"),
        dconst("HW_EDGE_ZONE", hp.EDGE_ZONE, "rad: the residual's edge rule"),
        dconst("HW_EDGE_LOOKAHEAD", hp.EDGE_LOOKAHEAD_S, "s, plus the lag"),
        dconst("HW_LAG_MAX", LAG_MAX_MS, "ms"),
        f"static const float HW_CATCH_UP_F = {float_literal(CATCH_UP_S)}; /* s, the gate's window, + lag */",
        f"static const float HW_GATE_RAMP_F = {float_literal(hp.GATE_RAMP_S)}; /* s, the gate's fade-out */",
        darray("HW_SCALE_RANGE", (fg.SCALE_MIN, fg.SCALE_MAX), "the sizes finger_hardware_reset accepts"),
        darray("HW_LOW", low, "the env's observation bounds: raw is clipped to them"),
        darray("HW_HIGH", high),
        darray("HW_LOWER", fg.JOINT_LOWER, "rad, the joint ranges"),
        darray("HW_UPPER", fg.JOINT_UPPER),
        darray("HW_OFFSET", OFFSET, "rad / (pi / 2) of each joint's path at rest"),
        *own,
    ]
    return "\n".join(lines) + "\n"


def chain_text(model_step: bool = True) -> str:
    """hw_chain, hw_solve (generated), hw_mul; with model_step hw_accel and hw_model_step
    (ChainBatch.accel and .step) too."""
    trace, m, bias = _traced_chain()
    chain = (
        "/* the nominal Table 1 chain at size s, generated from finger_rl.sim.equations: M(q)'s entries\n"
        " * 11, 12, 13, 22, 23, 33 into m, C(q, v) v + g(q) into bias (N m); sin x as cos(x - pi/2) */\n"
        "static void hw_chain(double s, const double q[3], const double v[3], double m[6], "
        "double bias[3])\n{\n"
        + trace.body()
        + "".join(f"    m[{j}] = {d};\n" for j, d in enumerate(m))
        + "".join(f"    bias[{j}] = {h};\n" for j, h in enumerate(bias))
        + "}\n"
    )
    trace, x = _traced_solve()
    solve = (
        "/* x with D x = r, D given by its entries m (finger_rl.sim.equations.solve, generated) */\n"
        "static void hw_solve(const double m[6], const double r[3], double x[3])\n{\n"
        + trace.body()
        + "".join(f"    x[{j}] = {e};\n" for j, e in enumerate(x))
        + "}\n"
    )
    mul = """
/* y = M x, M given by its entries m */
static void hw_mul(const double m[6], const double x[3], double y[3])
{
    y[0] = m[0] * x[0] + m[1] * x[1] + m[2] * x[2];
    y[1] = m[1] * x[0] + m[3] * x[1] + m[4] * x[2];
    y[2] = m[2] * x[0] + m[4] * x[1] + m[5] * x[2];
}
"""
    if not model_step:
        return chain + "\n" + solve + mul
    return (
        chain
        + "\n"
        + solve
        + f"""
/* D(q)^-1 (tau - bias(q, v)): ChainBatch.accel of the nominal chain */
static void hw_accel(double s, const double q[3], const double v[3], const double tau[3], double acc[3])
{{
    double m[6], bias[3], r[3];
    int j;
    hw_chain(s, q, v, m, bias);
    for (j = 0; j < 3; ++j) r[j] = tau[j] - bias[j];
    hw_solve(m, r, acc);
}}

/* tau held for one 1 ms step: ChainBatch.step's RK4, {SUBSTEPS} substeps */
static void hw_model_step(double s, const double q0[3], const double v0[3], const double tau[3],
                          double qo[3], double vo[3])
{{
    const double h = HW_DT / {SUBSTEPS}.0;
    double q[3], v[3], q2[3], v2[3], q3[3], v3[3], q4[3], v4[3], a1[3], a2[3], a3[3], a4[3];
    int i, j;
    for (j = 0; j < 3; ++j) {{ q[j] = q0[j]; v[j] = v0[j]; }}
    for (i = 0; i < {SUBSTEPS}; ++i) {{
        hw_accel(s, q, v, tau, a1);
        for (j = 0; j < 3; ++j) {{ q2[j] = q[j] + 0.5 * h * v[j]; v2[j] = v[j] + 0.5 * h * a1[j]; }}
        hw_accel(s, q2, v2, tau, a2);
        for (j = 0; j < 3; ++j) {{ q3[j] = q[j] + 0.5 * h * v2[j]; v3[j] = v[j] + 0.5 * h * a2[j]; }}
        hw_accel(s, q3, v3, tau, a3);
        for (j = 0; j < 3; ++j) {{ q4[j] = q[j] + h * v3[j]; v4[j] = v[j] + h * a3[j]; }}
        hw_accel(s, q4, v4, tau, a4);
        for (j = 0; j < 3; ++j) {{
            q[j] = q[j] + h / 6.0 * (v[j] + 2.0 * (v2[j] + v3[j]) + v4[j]);
            v[j] = v[j] + h / 6.0 * (a1[j] + 2.0 * (a2[j] + a3[j]) + a4[j]);
        }}
    }}
    for (j = 0; j < 3; ++j) {{ qo[j] = q[j]; vo[j] = v[j]; }}
}}
"""
        + mul
    )


def mlp_text(prefix: str, module, n_in: int) -> tuple[list, list]:
    """A standardised tanh MLP (a ResidualNet's or a StatePredictor's `body`) as float32 C, as torch
    runs it: (its arrays: {prefix}_X_SHIFT, _X_SCALE, each layer's weights [in][out] _L{i}_W and
    bias _L{i}_B; the lines of a function body reading x[n_in] that leave the last layer's
    output, before any final activation, in `out`: z = (x - shift) / scale, then each layer,
    tanhf between them)."""
    layers = _dense_layers(module)
    arrays = [farray(f"{prefix}_X_SHIFT", module.x_shift.detach().numpy())]
    arrays.append(farray(f"{prefix}_X_SCALE", module.x_scale.detach().numpy()))
    for i, (w, b, _) in enumerate(layers):
        arrays += [farray(f"{prefix}_L{i}_W", w.T), farray(f"{prefix}_L{i}_B", b)]
    width = max(w.shape[0] for w, _, _ in layers)
    body = [
        f"    float z[{n_in}], a[{width}], b[{width}];",
        "    const float *in = z;",
        "    float *out = a;",
        "    int i, j;",
        f"    for (i = 0; i < {n_in}; ++i) z[i] = (x[i] - {prefix}_X_SHIFT[i]) / {prefix}_X_SCALE[i];",
    ]
    for i, (w, _, act) in enumerate(layers):
        n_out, n_layer_in = w.shape
        body += [
            f"    for (j = 0; j < {n_out}; ++j) out[j] = {prefix}_L{i}_B[j] + {prefix}_L{i}_W[j] * in[0];",
            f"    for (i = 1; i < {n_layer_in}; ++i) {{",
            f"        for (j = 0; j < {n_out}; ++j) out[j] += {prefix}_L{i}_W[i * {n_out} + j] * in[i];",
            "    }",
        ]
        if act:
            body.append(f"    for (j = 0; j < {n_out}; ++j) out[j] = tanhf(out[j]);")
        if i + 1 < len(layers):
            body.append("    in = out;")
            body.append("    out = out == a ? b : a;")
    return arrays, body


def net_text(net) -> str:
    """The ResidualNet as float32 C: its standardisation, weights [in][out] and hw_residual (x -> the
    residual, units of 0.1 N m), residual_of's arithmetic, with hw_gate (residual_gate) on the
    time and lag of its base's features (hardware_policy.features_of)."""
    names = hp.features_of(net.base)
    n, time, lag = len(names), names.index("time"), names.index("lag")
    arrays, lines = mlp_text("HW", net, n)
    arrays.append(farray("HW_RESIDUAL_SCALE", net.action_scale.detach().numpy()))
    gate = [
        "/* the residual's gate at time t (s) for a lag of lag_ms, float32 as torch runs it: 1 in the",
        " * start window (HW_CATCH_UP + lag), then 1 - (3 x^2 - 2 x^3) of x = (t - window) / HW_GATE_RAMP",
        " * clamped to [0, 1]: finger_rl.agents.hardware_policy.residual_gate */",
        "static float hw_gate(float t, float lag_ms)",
        "{",
        "    float x = (t - (HW_CATCH_UP_F + lag_ms / 1000.0f)) / HW_GATE_RAMP_F;",
        "    x = x < 0.0f ? 0.0f : (x > 1.0f ? 1.0f : x);",
        "    return 1.0f - x * x * (3.0f - 2.0f * x);",
        "}",
    ]
    body = [
        "/* the residual network (finger_rl.agents.hardware_policy.ResidualNet):",
        " * x -> tanh(body((x - shift) / scale)) x action scale x hw_gate of x's raw time and lag (the lag",
        " * feature is lag / 20 ms), units of 0.1 N m per joint; float32, as torch runs it */",
        f"static void hw_residual(const float x[{n}], double residual[3])",
        "{",
        f"    const float gate = hw_gate(x[{time}], x[{lag}] * 20.0f);",
        *lines,
        "    for (j = 0; j < 3; ++j) residual[j] = (double)(tanhf(out[j]) * HW_RESIDUAL_SCALE[j] * gate);",
        "}",
    ]
    return "\n".join(arrays) + "\n\n" + "\n".join(gate) + "\n\n" + "\n".join(body) + "\n"


def reference_text(launch, margin, lower_margin=None) -> str:
    """The desired path in C double: hw_desired, demonstrator.warped_reference of one joint with the
    launch warp `launch` (s per joint; 0: none), softly clipped `margin` (rad, one or per joint)
    below the upper edge and, unless lower_margin is None, that far above the lower one; with
    hw_brake (controllers.brake) and hw_logaddexp0, and the constants HW_LAUNCH and HW_BRAKE_*."""
    per_joint = lambda m: np.broadcast_to(np.asarray(m, float), (3,))  # noqa: E731
    consts = [
        darray("HW_LAUNCH", np.maximum(np.asarray(launch, float), 1e-12), "s, the launch warp per joint"),
        darray("HW_BRAKE_UPPER", fg.JOINT_UPPER - per_joint(margin), "rad, the upper soft clip per joint"),
    ]
    brakes = ["    hw_brake(r, HW_BRAKE_UPPER[j], 1.0);"]
    if lower_margin is not None:
        consts.append(darray("HW_BRAKE_LOWER", fg.JOINT_LOWER + per_joint(lower_margin), "the lower one"))
        brakes.append("    hw_brake(r, HW_BRAKE_LOWER[j], -1.0);")
    return (
        "\n".join(consts)
        + """

/* log(1 + e^y), numpy's logaddexp(0, y) branch for branch (controllers.softplus_1 times beta) */
static double hw_logaddexp0(double y)
{
    if (y == 0.0) return 0.69314718055994531;
    return y < 0.0 ? log1p(exp(y)) : y + log1p(exp(-y));
}

/* (q, v, a) softly clipped at edge: controllers.brake (sign 1 below an upper edge, -1 above a lower) */
static void hw_brake(double r[3], double edge, double sign)
{
    const double gap = sign * (edge - r[0]);
    const double s = 0.5 * (1.0 + tanh(0.5 * (HW_BETA * gap)));
    r[0] = edge - sign * (hw_logaddexp0(HW_BETA * gap) / HW_BETA);
    r[2] = s * r[2] - HW_BETA * s * (1.0 - s) * r[1] * r[1] * sign;
    r[1] = s * r[1];
}

/* joint j's desired (q, v, a) at t for the weights w and rates dw: demonstrator.warped_reference with
 * the launch warp HW_LAUNCH, softly clipped at HW_BRAKE_UPPER (and HW_BRAKE_LOWER where it has one) */
static void hw_desired(int j, const double w[2], const double dw[2], double t, double r[3])
{
    const double T = HW_LAUNCH[j], h = BASE_HALF_PI;
    const double x = t / T < 1.0 ? t / T : 1.0;
    const int inside = t < T;
    const double te = inside ? T * (3.0 * x * x - 3.0 * pow(x, 3) + pow(x, 4)) : t;
    const double d1 = inside ? 6.0 * x - 9.0 * x * x + 4.0 * pow(x, 3) : 1.0;
    const double d2 = inside ? (6.0 - 18.0 * x + 12.0 * x * x) / T : 0.0;
    const double us = cos(h * te - BASE_HALF_PI), dus = h * cos(h * te), ddus = -h * h * us;
    r[0] = h * (HW_OFFSET[j] * (w[0] + w[1]) + w[0] * us + w[1] * te);
    r[1] = h * (HW_OFFSET[j] * (dw[0] + dw[1]) + dw[0] * us + dw[1] * te + (w[0] * dus + w[1] * 1.0) * d1);
    r[2] = h * (2.0 * (dw[0] * dus + dw[1] * 1.0) * d1 + w[0] * (ddus * (d1 * d1) + dus * d2) + w[1] * (0.0 * (d1 * d1) + 1.0 * d2));
"""  # noqa: E501 (C source, emitted line for line)
        + "\n".join(brakes)
        + "\n}\n"
    )


def tools_text() -> str:
    """The C every base's step shares: the told values' check (hw_told) and the lag's gain, the
    reading's check and clip (hw_observed), hw_clip, the lag filter's reach (hw_reach) and step
    (hw_commit), the edge rule (hw_near_edges, hw_edge_ruled), hw_reachable_fraction and computed
    torque's saturation by it (hw_saturated). After chain_text (hw_solve, hw_mul)."""
    return f"""
/* whether finger_hardware_reset accepts the told values: a scale in HW_SCALE_RANGE, a delay of
 * 0-{OBSERVATION_DELAY_MAX} steps, a lag in [0, HW_LAG_MAX] ms (NaN refused) */
static int hw_told(double scale, int delay, double lag_ms)
{{
    return scale >= HW_SCALE_RANGE[0] && scale <= HW_SCALE_RANGE[1] && delay >= 0 && delay <= {OBSERVATION_DELAY_MAX}
        && lag_ms >= 0.0 && lag_ms <= HW_LAG_MAX;
}}

/* the lag's step gain 1 - exp(-1 ms / tau), 1 without lag: finger_rl.sim.actuator.lag_gain */
static double hw_lag_gain(double lag_ms)
{{
    return lag_ms == 0.0 ? 1.0 : -expm1(-HW_DT * 1000.0 / lag_ms);
}}

/* raw clipped to the env's bounds into o, or FINGER_HARDWARE_BAD_INPUT for a raw number that is not
 * finite or a state never reset (zeroed, or stack garbage: its told values out of range) */
static int hw_observed(const finger_hardware_state *s, const double raw[8], double o[8])
{{
    int j;
    if (!(s->scale >= HW_SCALE_RANGE[0] && s->scale <= HW_SCALE_RANGE[1])
        || s->delay < 0 || s->delay > {OBSERVATION_DELAY_MAX} || !(s->alpha > 0.0 && s->alpha <= 1.0) || s->step < 0)
        return FINGER_HARDWARE_BAD_INPUT;
    for (j = 0; j < 8; ++j) {{
        const double r = raw[j];
        if (!isfinite(r)) return FINGER_HARDWARE_BAD_INPUT;
        o[j] = r < HW_LOW[j] ? HW_LOW[j] : (r > HW_HIGH[j] ? HW_HIGH[j] : r);
    }}
    return FINGER_HARDWARE_OK;
}}

/* x clipped to [lo, hi] (np.clip) */
static double hw_clip(double x, double lo, double hi)
{{
    return x < lo ? lo : (x > hi ? hi : x);
}}

/* the torques (N m) the told lag filter can apply this step, those of commands -1 and +1: ToldMemory.reach */
static void hw_reach(const finger_hardware_state *s, double lo[3], double hi[3])
{{
    int j;
    for (j = 0; j < 3; ++j) {{
        lo[j] = (1.0 - s->alpha) * s->applied[j] - s->alpha * HW_TORQUE_SCALE;
        hi[j] = (1.0 - s->alpha) * s->applied[j] + s->alpha * HW_TORQUE_SCALE;
    }}
}}

/* the lag filter's step for joint j's command (units, clipped to [-1, 1]), which it returns: the applied
 * torque it leaves (ToldMemory.lagged) */
static double hw_commit(finger_hardware_state *s, int j, double command)
{{
    const double c = command < -1.0 ? -1.0 : (command > 1.0 ? 1.0 : command), u = c * HW_TORQUE_SCALE;
    s->applied[j] = s->alpha < 1.0 ? s->applied[j] + s->alpha * (u - s->applied[j]) : u;
    return c;
}}

/* the edge rule's flags for the state (q, v): the joints whose angle, run ahead at its velocity for
 * HW_EDGE_LOOKAHEAD plus the lag, is within HW_EDGE_ZONE of the lower or the upper edge */
static void hw_near_edges(const double q[3], const double v[3], double lag_ms, int near_lower[3], int near_upper[3])
{{
    int j;
    for (j = 0; j < 3; ++j) {{
        const double ahead = q[j] + (HW_EDGE_LOOKAHEAD + lag_ms / 1000.0) * v[j];
        near_lower[j] = ahead - HW_LOWER[j] < HW_EDGE_ZONE;
        near_upper[j] = HW_UPPER[j] - ahead < HW_EDGE_ZONE;
    }}
}}

/* a torque held to the edge rule, in place: its acceleration through M (entries m) may only point inward
 * on the joints flagged near an edge (ComputedTorqueMemory.edge_ruled, HardwareMemory.command) */
static void hw_edge_ruled(const double m[6], const int near_lower[3], const int near_upper[3], double torque[3])
{{
    double push[3];
    int j;
    hw_solve(m, torque, push);
    for (j = 0; j < 3; ++j) {{
        if (near_lower[j] && push[j] < 0.0) push[j] = 0.0;
        if (near_upper[j] && push[j] > 0.0) push[j] = 0.0;
    }}
    hw_mul(m, push, torque);
}}

/* reachable_fraction: the residual torque scaled in place by the largest factor in [0, 1] that keeps
 * base + it inside [lo, hi] on every joint (its direction kept) */
static void hw_reachable_fraction(const double base[3], double torque[3], const double lo[3], const double hi[3])
{{
    double f = INFINITY;
    int j;
    for (j = 0; j < 3; ++j) {{
        double room = INFINITY;
        if (torque[j] > 0.0) room = (hi[j] - base[j]) / torque[j];
        else if (torque[j] < 0.0) room = (lo[j] - base[j]) / torque[j];
        if (room < f) f = room;
    }}
    f = f < 0.0 ? 0.0 : (f > 1.0 ? 1.0 : f);
    for (j = 0; j < 3; ++j) torque[j] = f * torque[j];
}}

/* computed torque's saturation in acceleration space into out: bias + sat push, sat the largest in
 * [0, 1] that keeps every joint within [lo, hi] (hw_reachable_fraction's), clipped to it
 * (demonstrator.computed_torque) */
static void hw_saturated(const double bias[3], const double push[3], const double lo[3], const double hi[3],
                         double out[3])
{{
    double scaled[3];
    int j;
    for (j = 0; j < 3; ++j) scaled[j] = push[j];
    hw_reachable_fraction(bias, scaled, lo, hi);
    for (j = 0; j < 3; ++j) out[j] = hw_clip(bias[j] + scaled[j], lo[j], hi[j]);
}}
"""  # noqa: E501 (C source, emitted line for line)


def reset_text(fields, derived=()) -> str:
    """finger_hardware_reset for a state of `fields` (a STATE_FIELDS): the told values checked
    (hw_told), stored with the lag's gain (TOLD_FIELDS), then the `derived` lines, every other
    field zeroed."""
    told = [name for name, *_ in TOLD_FIELDS]
    zeroed = []
    for name, kind, n, _ in fields:
        if name in told or any(line.lstrip().startswith(f"s->{name} ") for line in derived):
            continue
        zero = "0" if kind == "int" else "0.0"
        zeroed.append(
            f"    s->{name} = {zero};" if n == 1 else f"    for (j = 0; j < {n}; ++j) s->{name}[j] = {zero};"
        )
    loops = any("for (j" in line for line in zeroed)
    lines = [
        "int finger_hardware_reset(finger_hardware_state *s, double scale, int delay, double lag_ms)",
        "{",
        *(["    int j;"] if loops else []),
        "    if (!hw_told(scale, delay, lag_ms)) return FINGER_HARDWARE_BAD_INPUT;",
        "    s->scale = scale;",
        "    s->delay = delay;",
        "    s->lag_ms = lag_ms;",
        "    s->alpha = hw_lag_gain(lag_ms);",
        *derived,
        *zeroed,
        "    return FINGER_HARDWARE_OK;",
        "}",
    ]
    return "\n".join(lines) + "\n"


def interface_text() -> str:
    """finger_hardware_features and finger_hardware_step, on the base's hw_work, hw_features,
    hw_residual and hw_command (every base's C defines them)."""
    return """
int finger_hardware_features(const finger_hardware_state *s, const double raw[FINGER_HARDWARE_RAW_DIM], float x[FINGER_HARDWARE_FEATURES])
{
    hw_work w;
    int j;
    const int status = hw_features(s, raw, &w);
    for (j = 0; j < FINGER_HARDWARE_FEATURES; ++j) x[j] = status == FINGER_HARDWARE_OK ? w.x[j] : 0.0f;
    return status;
}

int finger_hardware_step(finger_hardware_state *s, const double raw[FINGER_HARDWARE_RAW_DIM], double torque_Nm[3])
{
    hw_work w;
    double residual[3];
    int j;
    const int status = hw_features(s, raw, &w);
    if (status != FINGER_HARDWARE_OK) {
        for (j = 0; j < 3; ++j) torque_Nm[j] = 0.0;
        return status;
    }
    hw_residual(w.x, residual);
    hw_command(s, &w, residual, torque_Nm);
    return FINGER_HARDWARE_OK;
}
"""  # noqa: E501 (C source, emitted line for line)


def step_text() -> str:
    """The default base's reference, features and command (HardwareMemory), then its reset."""
    return (
        f"""
/* the catch-up's fade-in (s, s', s'') at time t over T: finger_rl.control.hardware.fade */
static void hw_fade(double t, double T, double f[3])
{{
    double x;
    if (t >= T) {{ f[0] = 1.0; f[1] = 0.0; f[2] = 0.0; return; }}
    x = (t > 0.0 ? t : 0.0) / T;
    f[0] = pow(x, 4) * (35.0 - 84.0 * x + 70.0 * pow(x, 2) - 20.0 * pow(x, 3));
    f[1] = 140.0 * pow(x, 3) * pow(1.0 - x, 3) / T;
    f[2] = 420.0 * pow(x, 2) * pow(1.0 - x, 2) * (1.0 - 2.0 * x) / pow(T, 2);
}}

/* HardwareMemory._reference: the faded, braked reference (qr, vr, ar) at t from the weights observed
 * now (o) and the previous step's, from the start angles */
static void hw_reference(const finger_hardware_state *s, const double o[8], const double start[3], double t, double ref[3][3])
{{
    double w[2], dw[2], f[3];
    int j;
    for (j = 0; j < 2; ++j) {{
        dw[j] = s->step == 0 ? 0.0 : (o[j] - s->previous_weights[j]) / HW_DT;
        w[j] = s->step == 0 ? o[j] : 0.5 * (o[j] + s->previous_weights[j]);
    }}
    hw_fade(t, s->fade_s, f);
    for (j = 0; j < 3; ++j) {{
        double r[3], gap;
        hw_desired(j, w, dw, t, r);
        gap = r[0] - start[j];
        ref[0][j] = start[j] + f[0] * gap;
        ref[1][j] = f[1] * gap + f[0] * r[1];
        ref[2][j] = f[2] * gap + 2.0 * f[1] * r[1] + f[0] * r[2];
    }}
}}

/* the applied torque j steps before the newest (0: the newest) in the history ring */
static const double *hw_applied_ago(const finger_hardware_state *s, int j)
{{
    return s->history + 3 * ((s->newest - j + s->delay + 1) % (s->delay + 1));
}}

/* what hw_features computes for hw_command, uncommitted */
typedef struct {{
    double o[8], disturbance[3], m[6], base[3], lo[3], hi[3];
    int near_lower[3], near_upper[3];
    float x[{FEATURES}];
}} hw_work;

/* HardwareMemory.features: steps 1-4 and the network's input, or a status (nothing changed) */
static int hw_features(const finger_hardware_state *s, const double raw[8], hw_work *w)
{{
    const int k = s->step, d = s->delay, unseen = d < k ? d : k;
    const double *q, *v, *start;
    double qh[3], vh[3], ref[3][3], ar[3][3], a_ref[3], bias[3], push[3];
    int i, j;
    const int status = hw_observed(s, raw, w->o);
    if (status != FINGER_HARDWARE_OK) return status;
    q = w->o + 2;
    v = w->o + 5;
    start = k == 0 ? q : s->start;
    for (j = 0; j < 3; ++j) w->disturbance[j] = s->disturbance[j];
    if (k > 0 && k - d >= 1) {{ /* step 1: the newest observation against the nominal step from the one before */
        const double *q0 = s->previous_obs + 2, *v0 = s->previous_obs + 5, *u = hw_applied_ago(s, d);
        double tau[3], qp[3], vp[3], m0[6], b0[3], dv[3], res[3];
        for (j = 0; j < 3; ++j) tau[j] = u[j] + s->disturbance[j];
        hw_model_step(s->scale, q0, v0, tau, qp, vp);
        hw_chain(s->scale, q0, v0, m0, b0);
        for (j = 0; j < 3; ++j) dv[j] = v[j] - vp[j];
        hw_mul(m0, dv, res);
        for (j = 0; j < 3; ++j) w->disturbance[j] = s->disturbance[j] + s->gain * (res[j] / HW_DT);
    }}
    for (j = 0; j < 3; ++j) {{ qh[j] = q[j]; vh[j] = v[j]; }}
    for (i = 0; i < unseen; ++i) {{ /* step 2: the Smith predictor over the torques applied since */
        const double *u = hw_applied_ago(s, unseen - 1 - i);
        double tau[3];
        for (j = 0; j < 3; ++j) tau[j] = u[j] + w->disturbance[j];
        hw_model_step(s->scale, qh, vh, tau, qh, vh);
    }}
    hw_reference(s, w->o, start, (double)k * HW_DT, ref); /* step 3 */
    hw_reference(s, w->o, start, ((double)k + 0.5) * HW_DT, ar);
    for (j = 0; j < 3; ++j) /* step 4 */
        a_ref[j] = ar[2][j] + 2.0 * HW_OMEGA_N * (ref[1][j] - vh[j]) + HW_OMEGA_N * HW_OMEGA_N * (ref[0][j] - qh[j]);
    hw_chain(s->scale, qh, vh, w->m, bias);
    for (j = 0; j < 3; ++j) bias[j] -= w->disturbance[j];
    hw_mul(w->m, a_ref, push);
    hw_reach(s, w->lo, w->hi);
    hw_saturated(bias, push, w->lo, w->hi, w->base);
    hw_near_edges(qh, vh, s->lag_ms, w->near_lower, w->near_upper); /* step 5's edge rule */
    w->x[0] = (float)w->o[0];
    w->x[1] = (float)w->o[1];
    for (j = 0; j < 3; ++j) {{
        const double center = (HW_LOWER[j] + HW_UPPER[j]) / 2.0;
        w->x[2 + j] = (float)(q[j] - center);
        w->x[5 + j] = (float)(v[j] / 10.0);
        w->x[8 + j] = (float)(qh[j] - center);
        w->x[11 + j] = (float)(vh[j] / 10.0);
        w->x[14 + j] = (float)(100.0 * (ref[0][j] - qh[j]));
        w->x[17 + j] = (float)((ref[1][j] - vh[j]) / 2.0);
        w->x[20 + j] = (float)(s->applied[j] / HW_TORQUE_SCALE);
        w->x[23 + j] = (float)(w->disturbance[j] / HW_TORQUE_SCALE);
        w->x[26 + j] = (float)(w->base[j] / HW_TORQUE_SCALE);
        w->x[29 + j] = (float)(10.0 * (qh[j] - HW_LOWER[j]));
        w->x[32 + j] = (float)(10.0 * (HW_UPPER[j] - qh[j]));
    }}
    w->x[35] = (float)((double)d / 5.0);
    w->x[36] = (float)(s->lag_ms / 20.0);
    w->x[37] = (float)(s->scale - 1.0);
    w->x[38] = (float)((double)k * HW_DT);
    return FINGER_HARDWARE_OK;
}}

/* HardwareMemory.command and commit: steps 5-6 for the features in w and the residual; commits the step */
static void hw_command(finger_hardware_state *s, const hw_work *w, const double residual[3], double torque_Nm[3])
{{
    double extra[3], c[3];
    int j;
    for (j = 0; j < 3; ++j) extra[j] = residual[j] * HW_TORQUE_SCALE;
    hw_edge_ruled(w->m, w->near_lower, w->near_upper, extra);
    hw_reachable_fraction(w->base, extra, w->lo, w->hi);
    for (j = 0; j < 3; ++j) {{
        const double t = hw_clip(w->base[j] + extra[j], w->lo[j], w->hi[j]); /* (rounding only) */
        const double command = s->applied[j] + (t - s->applied[j]) / s->alpha; /* step 6: the lag inverted */
        c[j] = hw_clip(command, -HW_TORQUE_SCALE, HW_TORQUE_SCALE) / HW_TORQUE_SCALE;
    }}
    for (j = 0; j < 3; ++j) {{
        c[j] = hw_commit(s, j, c[j]);
        torque_Nm[j] = c[j] * HW_TORQUE_SCALE;
    }}
    if (s->step == 0)
        for (j = 0; j < 3; ++j) s->start[j] = w->o[2 + j];
    s->newest = (s->newest + 1) % (s->delay + 1);
    for (j = 0; j < 3; ++j) {{
        s->history[3 * s->newest + j] = s->applied[j];
        s->disturbance[j] = w->disturbance[j];
    }}
    for (j = 0; j < 8; ++j) s->previous_obs[j] = w->o[j];
    for (j = 0; j < 2; ++j) s->previous_weights[j] = w->o[j];
    s->step += 1;
}}
"""  # noqa: E501 (C source, emitted line for line)
        + "\n"
        + reset_text(
            STATE_FIELDS,
            (
                "    s->gain = delay > 0 || lag_ms > 0.0 ? 0.1 : 0.3;",
                "    s->fade_s = HW_CATCH_UP + s->lag_ms / 1000.0;",
            ),
        )
    )


def header_text(policy, provenance: dict, checked: str) -> str:
    """finger_policy.h of a hardware policy on the default base. `checked`: what the export measured."""
    sizes = " -> ".join([str(FEATURES), *(str(h) for h in policy.net.hidden), "3"])
    scale = ", ".join(f"{v:g}" for v in policy.net.action_scale.tolist())
    window, ramp = 1000 * CATCH_UP_S, 1000 * hp.GATE_RAMP_S
    what = f"""The policy of finger_rl.agents.hardware_policy (docs/hardware.md), base computed-torque-hw-unguarded:
 * a model-based base told the encoder's delay d (whole 1 ms steps, 0-{OBSERVATION_DELAY_MAX}) and the actuator's lag tau
 * (0-{LAG_MAX_MS:g} ms) - disturbance estimate, Smith predictor over its own last d applied torques, catch-up reference,
 * computed torque within what the lag can reach - plus a residual network ({sizes}, tanh, on
 * standardised inputs; its output x ({scale}) x 0.1 N m x the gate: 1 for the first {window:g} ms + tau, faded
 * to 0 over {ramp:g} ms, then the base alone) with the edge rule and scaled into the torque the lag can reach,
 * and the lag's exact inversion."""  # noqa: E501 (C source, emitted line for line)
    return header_frame(what, STATE_FIELDS, hp.FEATURES, provenance, checked, {"HISTORY": HISTORY})


def header_frame(what: str, fields, features, provenance: dict, checked: str, defines=None) -> str:
    """finger_policy.h of a hardware policy: `what` (the comment's description of its step, lines
    after the first starting " * "), the interface, the state struct of `fields` (a STATE_FIELDS),
    the network's input names `features`, the status codes; `defines`: more FINGER_HARDWARE_ ones."""
    struct = "\n".join(
        f"    {kind} {name}{f'[{n}]' if n > 1 else ''}; /* {note} */" for name, kind, n, note in fields
    )
    codes = "\n".join(f"#define FINGER_HARDWARE_{name} {code}" for name, code in STATUS.items())
    extra = "".join(f"#define FINGER_HARDWARE_{name} {value}\n" for name, value in (defines or {}).items())
    names = "\n".join(" *   " + " ".join(features[i : i + 12]) for i in range(0, len(features), 12))
    n = len(features)
    return f"""/* {HEADER}: a finger_rl hardware policy's whole 1 kHz step as dependency-free C99 (generated; do not edit).
 *
 * Source: {provenance.get("source")}, finger_rl {provenance.get("finger_rl_version")}.
 * {what}
 *
 *   int finger_hardware_reset(finger_hardware_state *s, double scale, int delay, double lag_ms);  start an episode
 *   int finger_hardware_step(finger_hardware_state *s, const double raw[8], double torque_Nm[3]);
 *   int finger_hardware_features(const finger_hardware_state *s, const double raw[8], float x[{n}]);  no commit
 *
 * raw = w_s, w_l, theta1-3 (rad), theta_dot1-3 (rad/s), as the encoder reports them now (d steps late);
 * torque_Nm = the command to send (the actuator's first-order lag then acts on it), |torque| <= {TORQUE_SCALE:g} N m.
 * The network's input, x (finger_rl.agents.hardware_policy.features_of its base):
{names}
 * Returns FINGER_HARDWARE_OK (0), or FINGER_HARDWARE_BAD_INPUT (1) for a raw number that is not finite, a scale
 * outside [{fg.SCALE_MIN:g}, {fg.SCALE_MAX:g}], a delay outside 0-{OBSERVATION_DELAY_MAX} or a lag outside [0, {LAG_MAX_MS:g}] ms (from reset, or a state never reset): then
 * torque_Nm is zero and *s unchanged. The model-based part is double, the neural part float32 (as torch);
 * libm's cos, exp, expm1, log1p, pow, tanh and tanhf; libc's memmove (at -O3 also memcpy and memset), into which
 * the compiler turns some copy and zeroing loops.
 * Checked at export: {checked}.
 */
#ifndef FINGER_POLICY_H
#define FINGER_POLICY_H

#define FINGER_HARDWARE_RAW_DIM {RAW_DIM}
#define FINGER_HARDWARE_FEATURES {n}
{extra}{codes}

#ifdef __cplusplus
extern "C" {{
#endif

typedef struct finger_hardware_state {{
{struct}
}} finger_hardware_state;

int finger_hardware_reset(finger_hardware_state *s, double scale, int delay, double lag_ms);
int finger_hardware_features(const finger_hardware_state *s, const double raw[FINGER_HARDWARE_RAW_DIM], float x[FINGER_HARDWARE_FEATURES]);
int finger_hardware_step(finger_hardware_state *s, const double raw[FINGER_HARDWARE_RAW_DIM], double torque_Nm[3]);

#ifdef __cplusplus
}}
#endif

#endif /* FINGER_POLICY_H */
"""  # noqa: E501 (C source, emitted line for line)


def source_text(policy) -> str:
    """finger_policy.c of a hardware policy on the default base (its residual net; a base-only
    policy's net is zero)."""
    net = policy.net if policy.residual else hp.ResidualNet(hp.N_FEATURES, policy.net.hidden)
    own = (
        dconst("HW_OMEGA_N", hp.OMEGA_N, "rad/s, computed torque's bandwidth"),
        dconst("HW_CATCH_UP", CATCH_UP_S, "s, the fade-in, plus the lag"),
    )
    return "\n".join(
        [
            f"/* {SOURCE}: generated by finger_rl; see {HEADER} for the interface. */\n",
            f'#include "{HEADER}"\n#include <math.h>\n',
            constants_text(*own),
            reference_text((0.0, 0.0, 0.0), hp.UPPER_MARGIN, lower_margin=0.0),
            net_text(net),
            chain_text(),
            tools_text(),
            step_text(),
            interface_text(),
        ]
    )
