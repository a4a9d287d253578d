"""Base "computed-torque-predicted"'s whole 1 kHz step as C99: finger_policy.h and finger_policy.c
of a HardwarePolicy on that base (finger_rl.agents.hardware_policy.PredictedMemory, the shipped
`finger_rl.load_policy("predictor")`; `finger-rl export --format c`).

The interface is the default base's (finger_rl.deploy.hwcsource, whose pieces this C is made of):
finger_hardware_reset(s, scale, delay, lag_ms), finger_hardware_step(s, raw, torque_Nm) and
finger_hardware_features(s, raw, x[60]); only the state struct and the network's input differ. The
C mirrors the Python step function by function:

    PredictedMemory.features   -> hw_features, its steps 1-3: hw_estimate (disturbance_update
                                  on the observations, with the torque applied d steps back),
                                  VelocityChanges.see, hw_prior (smith_roll, by hwcsource's
                                  hw_model_step, each torque less the estimate), hw_predicted
                                  (predictor_inputs, its MLP hw_predictor, the low-passed correction
                                  and state_predictor.corrected); then ComputedTorqueMemory.features
                                  on the predicted state with that estimate: the reference
                                  (hw_desired: the demonstrator's launch warp and margins), computed
                                  torque (hw_saturated within LABEL_LIMIT) plus the estimate, the
                                  edge flags and the 60 CT_FEATURES
    residual_of                -> hw_residual (the ResidualNet, gated on CT_FEATURES' time and lag)
    PredictedMemory.command    -> hw_command, steps 4-6: the wanted torque's change scaled into the
                                  lag's reach and the residual held to the edge rule and scaled into
                                  it (hw_reachable_fraction, hw_edge_ruled), the lag's exact inversion
    PredictedMemory.commit     -> hw_commit (the lag filter) and hw_command's end: the command and
                                  applied-torque histories, the estimate, the correction, the last
                                  observation, the clock

The model-based part is C double, as the default base's (its reasons hold here: computed torque's
62500 s^-2 on angle errors, the estimate's velocity difference over 1 ms, the lag inversion), the
prior and the correction's low-pass too; the two networks are float32, as torch runs them. A policy
without its learned parts (residual=False) has neither network in its C, and runs the base on the
observed state, or on the prior alone where its memory does (HardwarePolicy(..., prior=True): parts).
"""

from __future__ import annotations

from finger_rl.agents import hardware_policy as hp
from finger_rl.agents import state_predictor as sp
from finger_rl.agents.generalist_step import DISTURBANCE_GAIN
from finger_rl.control.demonstrator import LABEL_LIMIT, LAUNCH_S, OMEGA_N, UPPER_MARGIN_RAD
from finger_rl.control.hardware import CATCH_UP_S
from finger_rl.deploy import hwcsource as hs
from finger_rl.sim.variations import LAG_MAX_MS, OBSERVATION_DELAY_MAX

HEADER, SOURCE, RAW_DIM, STATUS = hs.HEADER, hs.SOURCE, hs.RAW_DIM, hs.STATUS
FEATURES = len(hp.CT_FEATURES)
# the predictor's inputs (state_predictor.predictor_inputs), where each group starts
_P_RECENT = 6
_P_DELAY = _P_RECENT + 3 * sp.PENDING
_P_SCALE, _P_ESTIMATE = _P_DELAY + 1, _P_DELAY + 2
_P_CLOCK = _P_ESTIMATE + 3
_P_CHANGES = _P_CLOCK + 1
_P_PRIOR = _P_CHANGES + 3 * sp.CHANGES
assert _P_PRIOR + 6 == sp.N_INPUTS
# the groups of three of CT_FEATURES that hw_features writes joint by joint (by name: "applied" is applied1-3)
_GROUPS = ("theta", "theta_dot", "command1_", "applied", "base", "disturbance", "err_theta", "err_theta_dot")
# the caller-owned state, in this order (the C struct and hwcstep.PredictedState are both written from it)
STATE_FIELDS = (
    *hs.TOLD_FIELDS,
    ("step", "int", 1, "control steps since the reset: the clock is step x 1 ms"),
    ("applied", "double", 3, "N m: the lag filter's state after the last command (from the commands)"),
    (
        "history",
        "double",
        3 * hp.CT_HISTORY,
        "N m: the last 11 applied torques, newest first (the estimate's, the prior's, the predictor's)",
    ),
    (
        "commands",
        "double",
        3 * hp.CT_HISTORY,
        "the last 11 commands in [-1, 1], newest first (the residual's)",
    ),
    ("estimate", "double", 3, "the disturbance estimate, in units of 0.1 N m (the base adds it)"),
    ("correction", "double", 6, "the predictor's low-passed correction of the prior, scaled as its output"),
    ("previous_obs", "double", RAW_DIM, "the last observation, clipped to the env's bounds"),
    ("changes", "double", 3 * sp.CHANGES, "rad/s: the observed velocities' last 3 changes, newest first"),
)


def parts(policy) -> tuple[bool, bool]:
    """(the Smith prior, the state predictor): which of the two a policy's memory runs
    (hardware_policy.memory_for: both, neither with its learned parts off, or the prior alone)."""
    memory = hp.memory_for(policy.net, [1.0], [0], [0.0], policy.residual, policy.prior)
    return memory.use_prior, memory.predictor is not None


def predictor_text(predictor) -> str:
    """The state predictor as float32 C (hw_predictor: StatePredictor's forward, as torch runs it)
    and hw_predicted: its inputs (predictor_inputs), its correction low-passed and added to the
    prior in w->p (only called with a delay: where d = 0 the correction is 0)."""
    arrays, lines = hs.mlp_text("HW_P", predictor, sp.N_INPUTS)
    arrays.append(hs.farray("HW_P_Y_SCALE", predictor.y_scale.detach().numpy()))
    arrays.append(hs.dconst("HW_ANGLE_SCALE", sp.ANGLE_SCALE, "the predictor's angle output per rad"))
    arrays.append(hs.dconst("HW_VELOCITY_SCALE", sp.VELOCITY_SCALE, "its velocity output per rad/s"))
    arrays.append(hs.dconst("HW_CORRECTION_GAIN", sp.CORRECTION_GAIN, "the correction's low-pass per step"))
    return (
        "\n".join(arrays)
        + f"""

/* the state predictor (finger_rl.agents.state_predictor.StatePredictor): x -> body((x - shift) / scale)
 * x y_scale, the current state's scaled difference from the prior; float32, as torch runs it */
static void hw_predictor(const float x[{sp.N_INPUTS}], float y[6])
{{
"""
        + "\n".join(lines)
        + f"""
    for (j = 0; j < 6; ++j) y[j] = out[j] * HW_P_Y_SCALE[j];
}}

/* state_predictor.predictor_inputs from the clipped observation w->o, the state, this step's estimate and
 * velocity changes and the prior in w->p; its correction low-passed into w->correction (PredictedMemory's
 * CORRECTION_GAIN) and added to w->p (state_predictor.corrected) */
static void hw_predicted(const finger_hardware_state *s, hw_work *w)
{{
    float x[{sp.N_INPUTS}], y[6];
    int i, j;
    for (j = 0; j < 3; ++j) {{
        x[j] = (float)(w->o[2 + j] - (HW_LOWER[j] + HW_UPPER[j]) / 2.0);
        x[3 + j] = (float)(w->o[5 + j] / 10.0);
        for (i = 0; i < {sp.PENDING}; ++i) x[{_P_RECENT} + 3 * i + j] = (float)(s->history[3 * i + j] / HW_TORQUE_SCALE);
        x[{_P_ESTIMATE} + j] = (float)w->estimate[j];
        for (i = 0; i < {sp.CHANGES}; ++i) x[{_P_CHANGES} + 3 * i + j] = (float)(w->changes[3 * i + j] / 0.2);
        x[{_P_PRIOR} + j] = (float)((w->p[2 + j] - w->o[2 + j]) * HW_ANGLE_SCALE);
        x[{_P_PRIOR + 3} + j] = (float)((w->p[5 + j] - w->o[5 + j]) * HW_VELOCITY_SCALE);
    }}
    x[{_P_DELAY}] = (float)((double)s->delay / 5.0);
    x[{_P_SCALE}] = (float)(s->scale - 1.0);
    x[{_P_CLOCK}] = (float)((double)(s->step < {sp.CLOCK_STEPS} ? s->step : {sp.CLOCK_STEPS}) / {sp.CLOCK_STEPS}.0);
    hw_predictor(x, y);
    for (j = 0; j < 6; ++j) w->correction[j] = s->correction[j] + HW_CORRECTION_GAIN * ((double)y[j] - s->correction[j]);
    for (j = 0; j < 3; ++j) {{
        w->p[2 + j] += w->correction[j] / HW_ANGLE_SCALE;
        w->p[5 + j] += w->correction[3 + j] / HW_VELOCITY_SCALE;
    }}
}}
"""  # noqa: E501 (C source, emitted line for line)
    )


def work_text() -> str:
    """hw_work: what hw_features computes for hw_command (before hw_predicted, which fills it)."""
    return f"""
/* what hw_features computes for hw_command, uncommitted */
typedef struct {{
    double o[8], p[8], changes[{3 * sp.CHANGES}], estimate[3], correction[6], m[6], base[3];
    int near_lower[3], near_upper[3];
    float x[{FEATURES}];
}} hw_work;
"""


def prior_text() -> str:
    """hw_prior: the Smith prior (hardware_policy.smith_roll; after chain_text's hw_model_step)."""
    return """
/* hardware_policy.smith_roll into w->p: the nominal chain rolled from the observed state over the last
 * min(d, k) applied torques, oldest first, each less the estimate */
static void hw_prior(const finger_hardware_state *s, hw_work *w)
{
    const int unseen = s->delay < s->step ? s->delay : s->step;
    double *q = w->p + 2, *v = w->p + 5;
    int i, j;
    for (i = unseen - 1; i >= 0; --i) {
        double tau[3];
        for (j = 0; j < 3; ++j) tau[j] = s->history[3 * i + j] - w->estimate[j] * HW_TORQUE_SCALE;
        hw_model_step(s->scale, q, v, tau, q, v);
    }
}
"""


def step_text(prior: bool, predicts: bool) -> str:
    """hw_estimate, hw_features (with hw_prior where `prior`, hw_predicted where `predicts`; with
    neither, the base on the observed state) and hw_command (PredictedMemory), then the reset."""
    at = {name: hp.CT_FEATURES.index(f"{name}1") for name in _GROUPS}  # where each group starts
    rolls = "    hw_prior(s, w); /* step 2 (d = 0: the observation) */\n"
    predict = "    if (s->delay > 0) hw_predicted(s, w); /* step 3 (d = 0: no correction) */\n"
    return (
        f"""
/* generalist_step.disturbance_update into w->estimate, from the clipped observation w->o against the last
 * step's: the torque applied between them, d steps back (units), less what the nominal chain needs for
 * the motion at the interval's midpoint, low-passed; held until the observation shows a state the policy's
 * torques moved (k - d >= 1) */
static void hw_estimate(const finger_hardware_state *s, hw_work *w)
{{
    const double *o = w->o, *p = s->previous_obs, *then = s->history + 3 * s->delay;
    double q[3], v[3], acc[3], m[6], bias[3], needed[3];
    int j;
    for (j = 0; j < 3; ++j) w->estimate[j] = s->estimate[j];
    if (s->step - s->delay < 1) return;
    for (j = 0; j < 3; ++j) {{
        q[j] = 0.5 * (o[2 + j] + p[2 + j]);
        v[j] = 0.5 * (o[5 + j] + p[5 + j]);
        acc[j] = (o[5 + j] - p[5 + j]) / HW_DT;
    }}
    hw_chain(s->scale, q, v, m, bias);
    hw_mul(m, acc, needed);
    for (j = 0; j < 3; ++j) {{
        const double residual = then[j] / HW_TORQUE_SCALE - (needed[j] + bias[j]) / HW_TORQUE_SCALE;
        w->estimate[j] = s->estimate[j] + HW_GAIN * (residual - s->estimate[j]);
    }}
}}

/* PredictedMemory.features: the estimate, the predicted state, the base on it and the network's input, or
 * a status (nothing changed) */
static int hw_features(const finger_hardware_state *s, const double raw[8], hw_work *w)
{{
    const int k = s->step;
    const double *q, *v;
    double wm[2], dw[2], ref[3][3], a_ref[3], bias[3], push[3], lo[3], tau[3];
    int i, j;
    const int status = hw_observed(s, raw, w->o);
    if (status != FINGER_HARDWARE_OK) return status;
    hw_estimate(s, w); /* step 1 */
    for (j = 0; j < {3 * sp.CHANGES}; ++j) w->changes[j] = s->changes[j];
    if (k > 0) {{ /* VelocityChanges.see: the observed velocity's change, newest first */
        for (j = {3 * sp.CHANGES - 1}; j >= 3; --j) w->changes[j] = s->changes[j - 3];
        for (j = 0; j < 3; ++j) w->changes[j] = w->o[5 + j] - s->previous_obs[5 + j];
    }}
    for (j = 0; j < 6; ++j) w->correction[j] = s->correction[j];
    for (j = 0; j < 8; ++j) w->p[j] = w->o[j];
{rolls if prior else ""}{predict if predicts else ""}    q = w->p + 2;
    v = w->p + 5;
    for (j = 0; j < 2; ++j) {{ /* step 4: the base on that state (generalist_step.EpisodeMemory.inputs) */
        wm[j] = k == 0 ? w->p[j] : 0.5 * (s->previous_obs[j] + w->p[j]); /* the selector mid-step, its rate */
        dw[j] = k == 0 ? 0.0 : (w->p[j] - s->previous_obs[j]) / HW_DT;
    }}
    for (j = 0; j < 3; ++j) hw_desired(j, wm, dw, ((double)k + 0.5) * HW_DT, ref[j]);
    hw_chain(s->scale, q, v, w->m, bias);
    for (j = 0; j < 3; ++j) {{
        a_ref[j] = ref[j][2] + HW_KD * (ref[j][1] - v[j]) + HW_KP * (ref[j][0] - q[j]);
        lo[j] = -HW_LIMIT[j];
    }}
    hw_mul(w->m, a_ref, push);
    hw_saturated(bias, push, lo, HW_LIMIT, tau); /* demonstrator.computed_torque, plus the estimate */
    for (j = 0; j < 3; ++j) w->base[j] = tau[j] / HW_TORQUE_SCALE + w->estimate[j];
    hw_near_edges(q, v, s->lag_ms, w->near_lower, w->near_upper); /* the edge rule's, on that state */
    w->x[{hp.CT_FEATURES.index("w_s")}] = (float)w->p[0]; /* ComputedTorqueMemory.features */
    w->x[{hp.CT_FEATURES.index("w_l")}] = (float)w->p[1];
    for (j = 0; j < 3; ++j) {{
        w->x[{at["theta"]} + j] = (float)(q[j] - (HW_LOWER[j] + HW_UPPER[j]) / 2.0);
        w->x[{at["theta_dot"]} + j] = (float)(v[j] / 10.0);
        for (i = 0; i < {hp.CT_HISTORY}; ++i) w->x[{at["command1_"]} + 3 * i + j] = (float)s->commands[3 * i + j];
        w->x[{at["applied"]} + j] = (float)(s->applied[j] / HW_TORQUE_SCALE);
        w->x[{at["base"]} + j] = (float)w->base[j];
        w->x[{at["disturbance"]} + j] = (float)w->estimate[j];
        w->x[{at["err_theta"]} + j] = (float)(100.0 * (ref[j][0] - q[j]));
        w->x[{at["err_theta_dot"]} + j] = (float)((ref[j][1] - v[j]) / 2.0);
    }}
    w->x[{hp.CT_FEATURES.index("delay")}] = (float)((double)s->delay / 5.0);
    w->x[{hp.CT_FEATURES.index("lag")}] = (float)(s->lag_ms / 20.0);
    w->x[{hp.CT_FEATURES.index("scale")}] = (float)(s->scale - 1.0);
    w->x[{hp.CT_FEATURES.index("time")}] = (float)((double)k * HW_DT < HW_CLOCK ? (double)k * HW_DT : HW_CLOCK);
    return FINGER_HARDWARE_OK;
}}

/* PredictedMemory.command and commit: the torque wanted and the residual within the lag's reach, the lag
 * inverted; commits the step */
static void hw_command(finger_hardware_state *s, const hw_work *w, const double residual[3], double torque_Nm[3])
{{
    double lo[3], hi[3], change[3], target[3], extra[3], c[3];
    int j;
    hw_reach(s, lo, hi);
    for (j = 0; j < 3; ++j) change[j] = hw_clip(w->base[j], -1.0, 1.0) * HW_TORQUE_SCALE - s->applied[j];
    hw_reachable_fraction(s->applied, change, lo, hi); /* step 4: the wanted torque's change, into the reach */
    for (j = 0; j < 3; ++j) {{
        target[j] = hw_clip(s->applied[j] + change[j], lo[j], hi[j]);
        extra[j] = residual[j] * HW_TORQUE_SCALE;
    }}
    hw_edge_ruled(w->m, w->near_lower, w->near_upper, extra); /* step 5, on the predicted state */
    hw_reachable_fraction(target, extra, lo, hi);
    for (j = 0; j < 3; ++j) {{
        const double t = hw_clip(target[j] + extra[j], lo[j], hi[j]);
        /* step 6: the lag inverted, the command whose filtered torque is t */
        const double inverted = s->alpha < 1.0 ? s->applied[j] + (t - s->applied[j]) / s->alpha : t;
        c[j] = hw_clip(inverted / HW_TORQUE_SCALE, -1.0, 1.0);
    }}
    for (j = {3 * hp.CT_HISTORY - 1}; j >= 3; --j) {{
        s->commands[j] = s->commands[j - 3];
        s->history[j] = s->history[j - 3];
    }}
    for (j = 0; j < 3; ++j) {{
        c[j] = hw_commit(s, j, c[j]);
        torque_Nm[j] = c[j] * HW_TORQUE_SCALE;
        s->commands[j] = c[j];
        s->history[j] = s->applied[j];
        s->estimate[j] = w->estimate[j];
    }}
    for (j = 0; j < 6; ++j) s->correction[j] = w->correction[j];
    for (j = 0; j < 8; ++j) s->previous_obs[j] = w->o[j];
    for (j = 0; j < {3 * sp.CHANGES}; ++j) s->changes[j] = w->changes[j];
    s->step += 1;
}}
"""  # noqa: E501 (C source, emitted line for line)
        + "\n"
        + hs.reset_text(STATE_FIELDS)
    )


def own_constants() -> tuple:
    """This base's `static const` numbers: computed torque's gains and limit (the demonstrator's),
    the estimate's gain, the residual's clock saturation."""
    return (
        hs.dconst("HW_KP", OMEGA_N**2, "1/s^2, computed torque's (the demonstrator's omega_n 250 rad/s)"),
        hs.dconst("HW_KD", 2.0 * OMEGA_N, "1/s"),
        hs.darray("HW_LIMIT", LABEL_LIMIT, "N m, computed torque's limit per joint"),
        hs.dconst("HW_GAIN", DISTURBANCE_GAIN, "the disturbance estimate's low-pass per step"),
        hs.dconst("HW_CLOCK", hp.CT_CLOCK_S, "s: the residual's clock input saturates here"),
    )


def header_text(policy, provenance: dict, checked: str) -> str:
    """finger_policy.h of a hardware policy on base computed-torque-predicted."""
    sizes = " -> ".join([str(FEATURES), *(str(h) for h in policy.net.hidden), "3"])
    scale = ", ".join(f"{v:g}" for v in policy.net.action_scale.tolist())
    prior, predicts = parts(policy)
    if predicts:
        hidden = " -> ".join(str(h) for h in policy.net.predictor.hidden)
        window, ramp = 1000 * CATCH_UP_S, 1000 * hp.GATE_RAMP_S
        learned = f"""The prior: the nominal chain rolled from the observed state over the last d applied torques,
 * each less the estimate (a Smith predictor); a learned state predictor ({sp.N_INPUTS} -> {hidden} -> 6, tanh) corrects
 * it, its correction low-passed by {sp.CORRECTION_GAIN:g} per step (d = 0: the observation as it is), and the base runs
 * on that state; a residual network ({sizes}, tanh, on standardised inputs; its output x ({scale}) x 0.1 N m
 * x the gate: 1 for the first {window:g} ms + tau, faded to 0 over {ramp:g} ms, then 0) is added to the torque
 * wanted, held to the edge rule on the predicted state and scaled into the torque the lag can reach."""  # noqa: E501 (C source)
    elif prior:
        learned = """Its learned parts off (no state predictor, no residual): the base on the prior, the
 * nominal chain rolled from the observed state over the last d applied torques, each less the estimate."""
    else:
        learned = "Its learned parts off (no state predictor, no residual): the base on the observed state."
    what = f"""The policy of finger_rl.agents.hardware_policy (docs/hardware.md), base computed-torque-predicted,
 * told the encoder's delay d (whole 1 ms steps, 0-{OBSERVATION_DELAY_MAX}) and the actuator's lag tau (0-{LAG_MAX_MS:g} ms): the
 * shipped generalist's base (computed torque with the demonstrator's reference and gains, plus a disturbance
 * estimate from the observations and the torques the lag applied d steps back), the wanted torque's change
 * scaled into what the lag can reach and the lag's exact inversion.
 * {learned}"""  # noqa: E501 (C source, emitted line for line)
    return hs.header_frame(what, STATE_FIELDS, hp.CT_FEATURES, provenance, checked)


def source_text(policy) -> str:
    """finger_policy.c of a hardware policy on base computed-torque-predicted (its residual net and
    state predictor on the Smith prior; a policy without its learned parts has neither net, its
    residual zero, and runs the prior where its memory does: parts)."""
    prior, predicts = parts(policy)
    net = policy.net if policy.residual else hp.ResidualNet(base=hp.PREDICTED_BASE)
    return "\n".join(
        [
            f"/* {SOURCE}: generated by finger_rl; see {HEADER} for the interface. */\n",
            f'#include "{HEADER}"\n#include <math.h>\n',
            hs.constants_text(*own_constants()),
            hs.reference_text(LAUNCH_S, UPPER_MARGIN_RAD),
            hs.net_text(net),
            hs.chain_text(model_step=prior),
            hs.tools_text(),
            work_text(),
            *([prior_text()] if prior else []),
            *([predictor_text(policy.net.predictor)] if predicts else []),
            step_text(prior, predicts),
            hs.interface_text(),
        ]
    )
