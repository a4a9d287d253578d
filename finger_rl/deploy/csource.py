"""The C99 text of an exported policy: finger_policy.h and finger_policy.c.

The source holds the weights as `static const` arrays, each layer's stored transposed,
[input][output], and one small function per layer with its sizes as literals: the inner loop
runs over contiguous outputs with independent accumulators and a constant trip count, so it
vectorises at -O2 without -ffast-math, and each output's sum is taken in input order. No malloc
(the activations live in stack buffers), no libm beyond tanhf (and cosf in a residual
generalist's base), no memcpy (the concatenation is written in place), nothing else.
A residual generalist's base (finger_rl.deploy.residual) is a function after the network, its
constants `static const float`; its action is the network's plus the base, clipped.
policy_action computes the clipped action; finger_policy is 0.1 N m times it. A generalist's
export also holds its whole per-step controller after it (finger_rl.deploy.ccontroller: the
network input built in C, finger_controller_reset/step with a caller-owned state; expf besides).

The header's comment states the observation layout, the sizes (FLOPs per call, bytes of
weights) and an estimate by count of the time per call on a Cortex-M7 at 600 MHz, with the
assumptions of M7_ASSUMPTIONS written out beside it.
"""

from __future__ import annotations

import textwrap

import numpy as np

from finger_rl.deploy import ccontroller, residual
from finger_rl.deploy.cliteral import float_literal
from finger_rl.deploy.network import INT8_MIN_WEIGHTS, ActorNetwork

HEADER, SOURCE = "finger_policy.h", "finger_policy.c"
FUNCTION = "finger_policy"
PER_LINE = 8

# Cortex-M7 (FPv5 single-precision FPU) at 600 MHz, e.g. NXP i.MX RT1062 (Teensy 4.x), counted:
M7_CLOCK_HZ = 600e6
M7_CYCLES_PER_MAC = {"float32": 2.0, "int8": 3.0}  # float32: VLDR + VFMA.F32; int8: LDRSB + VCVT + VFMA
M7_CYCLES_PER_ACTIVATION = 3.0  # LeakyReLU: compare, multiply, select; also each bias load/store
M7_CYCLES_PER_TANHF = 100.0  # a libm tanhf (one expf plus a division), assumed
M7_ASSUMPTIONS = (
    "cycles per multiply-accumulate: 2 for float32 weights (one VLDR of the weight and one VFMA.F32,\n"
    " *   not dual-issued, weights in zero-wait TCM: the "
    "paper's net's 413 KiB need most of a 512 KB FlexRAM;\n"
    " *   streamed from QSPI flash through the 32 KB D-cache, expect 2-4x more), 3 for int8 weights\n"
    " *   (LDRSB, VCVT.F32.S32, VFMA.F32; 115 KiB, which fit a 128 KB DTCM); 3 cycles per layer output for\n"
    " *   the bias and LeakyReLU; 100 cycles per tanhf; loop overhead taken as amortised by unrolling.\n"
    " *   Not measured on hardware: a count, good to about a factor of 2"
)


def flops(net: ActorNetwork) -> int:
    """Floating-point operations per call: 2 per MAC (multiply, add), 2 per normalised input
    (subtract, divide), 2 per LeakyReLU output (compare, multiply), 1 per int8 row rescale,
    and per action 1 tanh, 2 multiplies and 2 comparisons of the clip."""
    total = 2 * net.macs() + (2 * net.obs_dim if net.center is not None else 0)
    for d in net.layers:
        total += (2 * d.n_out if d.slope is not None else 0) + (d.n_out if d.quant is not None else 0)
    return total + 5 * 3 + (residual.BASE_FLOPS + 3 if net.base is not None else 0)


def m7_cycles(net: ActorNetwork) -> float:
    outputs = sum(d.n_out for d in net.layers)
    base = (
        residual.BASE_FLOPS + residual.BASE_TRIG * M7_CYCLES_PER_TANHF if net.base is not None else 0.0
    )  # 1 cycle a FLOP, a cosf as a tanhf
    return (
        net.macs() * M7_CYCLES_PER_MAC[net.weights]
        + outputs * M7_CYCLES_PER_ACTIVATION
        + 3 * M7_CYCLES_PER_TANHF
        + base
    )


def m7_time_us(net: ActorNetwork) -> float:
    """Estimated microseconds per call on a Cortex-M7 at 600 MHz (the count of M7_ASSUMPTIONS)."""
    return m7_cycles(net) / M7_CLOCK_HZ * 1e6


def _floats(values) -> str:
    return _wrap([float_literal(v) for v in np.asarray(values, np.float32).ravel()])


def _ints(values) -> str:
    return _wrap([str(int(v)) for v in np.asarray(values).ravel()])


def _wrap(items) -> str:
    lines = [", ".join(items[i : i + PER_LINE]) for i in range(0, len(items), PER_LINE)]
    return "    " + ",\n    ".join(lines)


def _array(ctype, name, values, fmt) -> str:
    n = np.asarray(values).size
    return f"static const {ctype} {name}[{n}] = {{\n{fmt(values)}\n}};\n"


def header_text(net: ActorNetwork, provenance: dict, checked: str) -> str:
    """finger_policy.h. `provenance`: source, algo, config; `checked`: what the export measured."""
    obs_lines = "\n".join(f" *   obs[{i}]  {name}" for i, name in enumerate(net.observation_names()))
    kind = {
        "sac-mean": "tanh(mean) of SAC's Gaussian head (its deterministic action)",
        "generalist": (
            "the generalist's (finger_rl.agents.generalist.Actor). "
            "Its input is the policy's network input, which\n"
            " * finger_rl.agents.generalist.network_input builds each "
            "step from the observation and the policy's own history"
        ),
    }.get(net.kind, "the DDPG/TD3 actor")
    sizes = " -> ".join(str(d.n_out) for d in net.selector)
    trunk = " -> ".join(str(d.n_out) for d in net.trunk)
    norm = "(obs - center) / spread inside" if net.center is not None else "none (raw inputs)"
    layout = (
        f"obs[0..{net.obs_dim - 1}] -> {sizes}"
        if net.selector_dim == net.obs_dim  # a generalist: no branch, its norm folded
        else f"selector obs[0..{net.selector_dim - 1}] -> {sizes}; "
        f"concat with obs[{net.selector_dim}..{net.obs_dim - 1}]"
    )
    if net.selector_dim == net.obs_dim and net.center is None:
        norm = "folded into the first layer's weights"
    output = f"{net.torque_scale:g} x clip(actor(obs), -1, 1)"
    trig = ""
    if net.base is not None:
        output = (
            f"{net.torque_scale:g} x clip(actor(obs) + base(obs), "
            "-1, 1), the residual generalist's whole torque, where\n"
            f" *   {_wrapped(net.base.formula())}.\n"
            f" *   kp = {net.base.kp:g}, kd = {net.base.kd:g}, limit = "
            f"({', '.join(f'{v:g}' for v in net.base.limit_nm)}) "
            f"N m, TORQUE_SCALE = {net.base.torque_scale:g} N m.\n"
            " *   The chain constants (BASE_* in the source) are the "
            "size-1 values, scaled by obs[8]^5 (M, C) and obs[8]^4 (g):\n"
            " *   Table 1 scales lengths by s, masses by s^3, inertias "
            "by s^5, so this is exact at every size; one export\n"
            " *   serves every finger size, and obs[8] must be the "
            "size of the finger it drives (0.9-1.25 in the paper).\n"
            " *   The base calls cosf (libm, as tanhf; its sines are cosf(x - pi/2), which "
            "GCC, unlike sinf and cosf of one angle, does not fuse into the non-C99 sincosf)"
        )
        trig = f" ({residual.BASE_FLOPS} FLOPs and {residual.BASE_TRIG} cosf in the base)"
    quant = (
        "int8 with one float32 scale per output in the layers "
        f"of >= {INT8_MIN_WEIGHTS} weights, float32 elsewhere"
        if net.weights == "int8"
        else "float32"
    )
    controller, declarations = "", ""
    if net.controller is not None:
        step = m7_cycles(net) + ccontroller.STEP_FLOPS + (ccontroller.STEP_TRIG + 3) * M7_CYCLES_PER_TANHF
        controller = (
            ccontroller.header_comment(net.controller)
            + "\n * Cortex-M7 @ 600 MHz by the same count, one finger_controller_step"
            " (finger_policy's and the input's;\n *   1 cycle a FLOP, 100 a cosf "
            f"or expf): {step:.0f} cycles = {step / M7_CLOCK_HZ * 1e6:.0f} us."
        )
        declarations = "\n" + ccontroller.header_declarations()
    return f"""/* {HEADER}: a trained finger_rl policy as dependency-free C99 (generated; do not edit).
 *
 *   void {FUNCTION}(const float obs[FINGER_POLICY_OBS_DIM], float torque_Nm[3]);
 *
 * Source: {provenance.get("source")} (algo {provenance.get("algo")}, config {provenance.get("config")}),
 * finger_rl {provenance.get("finger_rl_version")}. Actor: {kind}.
 *
 * Observation: FINGER_POLICY_OBS_DIM = {net.obs_dim} float32 numbers, exactly the input of the torch
 * actor (finger_rl.load_policy(...).actor), in raw units and this order:
{obs_lines}
 * Normalisation: {norm}.
 * Output: torque_Nm[0..2], the MCP, PIP and DIP joint torques in N m:
 *   torque = {output}; action_scale ({", ".join(f"{s:g}" for s in net.action_scale)}) inside.
 *
 * Network: {layout}
 *   -> {trunk}; LeakyReLU({net.selector[0].slope:g}) on hidden layers, tanh on the output.
 * Weights: {quant};
 *   {net.parameters()} parameters, {net.weight_bytes()} bytes of const data.
 * Per call: {net.macs()} multiply-accumulates, {flops(net)} FLOPs, 3 tanhf{trig}; stack {_stack_bytes(net)} bytes; no malloc.
 * Cortex-M7 @ 600 MHz, estimated by count: {m7_cycles(net):.0f} cycles = {m7_time_us(net):.0f} us per call. Assumed:
 *   {M7_ASSUMPTIONS}.{controller}
 * Checked at export: {checked}.
 */
#ifndef FINGER_POLICY_H
#define FINGER_POLICY_H

#define FINGER_POLICY_OBS_DIM {net.obs_dim}
#define FINGER_POLICY_ACTION_DIM 3

#ifdef __cplusplus
extern "C" {{
#endif

void {FUNCTION}(const float obs[FINGER_POLICY_OBS_DIM], float torque_Nm[3]);
{declarations}
#ifdef __cplusplus
}}
#endif

#endif /* FINGER_POLICY_H */
"""  # noqa: E501 (C source, emitted line for line)


def _wrapped(text: str, width: int = 100) -> str:
    """text broken into comment lines of at most `width` characters (words kept whole)."""
    return "\n *   ".join(textwrap.wrap(text, width, break_long_words=False, break_on_hyphens=False))


def _widest(net: ActorNetwork) -> int:
    return max(d.n_out for d in net.layers)


def _layer_function(i: int, d) -> str:
    """static void layer_i(x, y): y = act(W x + b), written with this layer's sizes as literals so
    the loops have constant trip counts (GCC vectorises them at -O2), W stored [in][out]."""
    n_in, n_out = d.n_in, d.n_out
    lines = [
        f"/* layer {i}: {n_in} -> {n_out}" + (", LeakyReLU" if d.slope is not None else "") + " */",
        f"static void layer_{i}(const float x[restrict {n_in}], float y[restrict {n_out}])",
        "{",
        "    int i, j;",
    ]
    # the first input's term initialises y: a plain copy or zeroing loop would become a call to
    # memcpy/memset at -O3, a dependency this file must not have
    if d.quant is not None:  # int8: accumulate q x in float, rescale once per output
        lines += [
            f"    for (j = 0; j < {n_out}; ++j) y[j] = (float)L{i}_Q[j] * x[0];",
            f"    for (i = 1; i < {n_in}; ++i) {{",
            "        const float xi = x[i];",
            f"        for (j = 0; j < {n_out}; ++j) y[j] += (float)L{i}_Q[i * {n_out} + j] * xi;",
            "    }",
            f"    for (j = 0; j < {n_out}; ++j) y[j] = y[j] * L{i}_SCALE[j] + L{i}_B[j];",
        ]
    else:
        lines += [
            f"    for (j = 0; j < {n_out}; ++j) y[j] = L{i}_B[j] + L{i}_W[j] * x[0];",
            f"    for (i = 1; i < {n_in}; ++i) {{",
            "        const float xi = x[i];",
            f"        for (j = 0; j < {n_out}; ++j) y[j] += L{i}_W[i * {n_out} + j] * xi;",
            "    }",
        ]
    if d.slope is not None:
        lines.append(
            f"    for (j = 0; j < {n_out}; ++j) y[j] = y[j] > 0.0f ? y[j] : y[j] * {float_literal(d.slope)};"
        )
    return "\n".join(lines + ["}", ""])


def source_text(net: ActorNetwork) -> str:
    """finger_policy.c."""
    parts = [
        f"/* {SOURCE}: generated by finger_rl; see {HEADER} for the interface and the sizes. */\n",
        f'#include "{HEADER}"\n#include <math.h>\n',
    ]
    if net.center is not None:
        parts.append(_array("float", "NORM_CENTER", net.center, _floats))
        parts.append(_array("float", "NORM_SPREAD", net.spread, _floats))
    parts.append(_array("float", "ACTION_SCALE", net.action_scale, _floats))
    for i, d in enumerate(net.layers):
        if d.quant is not None:
            parts.append(_array("signed char", f"L{i}_Q", d.quant.T, _ints))
            parts.append(_array("float", f"L{i}_SCALE", d.quant_scale, _floats))
        else:
            parts.append(_array("float", f"L{i}_W", d.weight.T, _floats))
        parts.append(_array("float", f"L{i}_B", d.bias, _floats))
    chain = net.base or (residual.base_parameters("computed-torque") if net.controller is not None else None)
    if chain is not None:  # the nominal chain: the base's, and the controller's disturbance estimate's
        parts.append(residual.c_chain_constants(chain))
    if net.base is not None:
        parts.append(residual.c_base_constants(net.base))
    parts += [_layer_function(i, d) for i, d in enumerate(net.layers)]
    if chain is not None:
        parts.append(residual.c_chain())
    if net.base is not None:
        parts.append(residual.c_function(net.base))
    parts.append(_body(net))
    if net.controller is not None:
        parts.append(ccontroller.c_source(net.controller))
    return "\n".join(parts)


def _plan(net: ActorNetwork):
    """(buffers, calls, output): the stack buffers policy_action declares (name -> floats; only
    those it uses: -Wall -Werror refuses an unused one), its layer calls and its output buffer.
    Without normalisation the first layer reads obs itself."""
    k, h = net.selector_dim, net.selector[-1].n_out
    width, n = _widest(net), len(net.selector)
    x = "selector_in" if net.center is not None else "obs"
    buffers, calls = {}, []
    if x == "selector_in":
        buffers["selector_in"] = k
    for i in range(len(net.layers)):
        y = "trunk_in" if i == n - 1 else ("a" if x != "a" else "b")
        buffers[y] = h + net.obs_dim - k if y == "trunk_in" else width
        calls.append(f"    layer_{i}({x}, {y});")
        x = y
    return buffers, calls, x


def _stack_bytes(net: ActorNetwork) -> int:
    return 4 * sum(_plan(net)[0].values())


def _body(net: ActorNetwork) -> str:
    """policy_action (the clipped action) and finger_policy (0.1 N m x it)."""
    k, h = net.selector_dim, net.selector[-1].n_out
    rest = net.obs_dim - k
    buffers, calls, out = _plan(net)
    lines = [
        "/* the policy's action in [-1, 1] for its input obs */",
        "static void policy_action(const float obs[FINGER_POLICY_OBS_DIM], float action[3])",
        "{",
        "    float " + ", ".join(f"{name}[{size}]" for name, size in buffers.items()) + ";",
    ]
    if net.base is not None:
        lines.append("    float base[3];")
    lines.append("    int j;")
    if net.center is not None:
        lines.append(
            "    /* normalised: the selector into selector_in, the rest "
            "straight into the trunk's input, after the branch's output */"
        )
        lines.append(
            f"    for (j = 0; j < {k}; ++j) selector_in[j] = (obs[j] - NORM_CENTER[j]) / NORM_SPREAD[j];"
        )
    if rest:
        norm = (
            f"(obs[{k} + j] - NORM_CENTER[{k} + j]) / NORM_SPREAD[{k} + j]"
            if net.center is not None
            else f"obs[{k} + j]"
        )
        lines.append(f"    for (j = 0; j < {rest}; ++j) trunk_in[{h} + j] = {norm};")
    lines += calls
    plus = ""
    if net.base is not None:  # the residual's base, added to the network's action
        lines.append("    base_action(obs, base);")
        plus = " + base[j]"
    lines += [
        "    for (j = 0; j < 3; ++j) {",
        f"        const float raw = tanhf({out}[j]) * ACTION_SCALE[j]{plus};",
        "        action[j] = raw > 1.0f ? 1.0f : (raw < -1.0f ? -1.0f : raw);",
        "    }",
        "}",
        "",
        f"void {FUNCTION}(const float obs[FINGER_POLICY_OBS_DIM], float torque_Nm[3])",
        "{",
        "    float action[3];",
        "    int j;",
        "    policy_action(obs, action);",
        f"    for (j = 0; j < 3; ++j) torque_Nm[j] = {float_literal(net.torque_scale)} * action[j];",
        "}",
        "",
    ]
    return "\n".join(lines)
