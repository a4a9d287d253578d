"""The robustness table: scales x blends x streams x mismatch x damping x noise x delay.

    rows = robustness_table(policy)          # every case, for the policy and the model-based reference
    print(format_table(rows))                # or to_json(rows), strict JSON (null for NaN)

One factor at a time around the nominal finger, combined rows, and held-out cases the training
never drew: scales between the sweep's, blends and streams not in its families, and mismatch
factors drawn afresh from a fixed seed. Each row gives completed or the failure step, the mean
+- std waypoint error (mm, the 25 waypoints, SPEC §8) and the final-point error (mm), for the
policy and for the computed-torque reference with the nominal Table 1 model
(finger_rl.control.controllers.ComputedTorqueController, which knows the finger's size, not its masses).
Each row is one finger of the registered vector env, its case given as that env's options
(a selector and finger_rl.sim.variations' per-finger options: finger_rl.tasks.fleet); all rows
run side by side in one `gymnasium.make_vec(...)` env, so the whole table takes seconds.

Goals: nominal finger, any scale 0.9-1.25, blend or stream: mean <= 0.5 mm and final
<= 1.0 mm; mass mismatch within +-20 %, physiological damping, 1 mrad noise, 1-step delay: both
<= 1.0 mm; the paper's own rows no worse than the paper (SPEC §8, finger_rl.eval.evaluate).

A selector that jumps (the step streams) makes the desired angles jump: theta_d(t) is the blend
in force at t, so at the step of "step" the target moves by the difference of the two paths
within 1 ms (0.33 rad per joint at t = 0.5 s). No finger within 0.1 N m follows that: at scale
1.25 the MCP torque of every controller measured (the computed-torque reference, the robust
teacher, the generalist) is saturated for the whole 20 ms to the next waypoint, which all of
them miss by 28-38 mm. The goal's mean for such a row therefore skips the waypoints within
SETTLE_MS after a jump (one waypoint period; the mean over all 25 is still shown, and the
final-point goal is unchanged); the row is marked `*` and its settled mean printed below the
table. A jump is a weight change over JUMP in one step; the smooth streams move at most 0.013
per step (swing@0.25), so only the step streams have one.
"""

from __future__ import annotations

import io as _io
import json
import math

import numpy as np

from finger_rl.control.demonstrator import nominal_reference
from finger_rl.eval.evaluate import PAPER_ERRORS_MM, PAPER_TABLE2_MM, batch_form
from finger_rl.io import atomic_write_bytes
from finger_rl.model import finger as fg
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr

PHYS = fg.PASSIVE_PRESETS["physiological"]
NOISE = dict(angle_noise=1e-3, velocity_noise=0.02)  # "about 1 mrad"; velocities 0.02 rad/s
HELD_OUT_SEED = 15
NOMINAL_GOAL_MM, MISMATCH_GOAL_MM = (0.5, 1.0), (1.0, 1.0)  # (mean, final)
JUMP = 0.05  # a selector weight change larger than this in one step is a jump of the desired path
SETTLE_MS = 40  # the goal's mean skips the waypoints within this long after a jump (module docstring)


def settling_waypoints(stream) -> np.ndarray:
    """Indices (into the 25 waypoints) that lie within SETTLE_MS after a jump of the selector.
    stream[i] is in force at step i + 1, so a jump between rows i - 1 and i lands at t = i ms."""
    jumps_ms = (
        (np.flatnonzero(np.abs(np.diff(np.asarray(stream, float), axis=0)).max(axis=1) > JUMP) + 1)
        * tr.CONTROL_DT
        * 1e3
    )
    t_ms = tr.WAYPOINT_STEPS * tr.CONTROL_DT * 1e3
    return np.flatnonzero([np.any((t > jumps_ms) & (t <= jumps_ms + SETTLE_MS)) for t in t_ms])


def goal_mean(r, skip) -> float:
    """The mean waypoint error (mm) the goal judges: without the waypoints `skip`."""
    e = np.delete(np.asarray(r["waypoint_errors_mm"], float), skip)
    return float(e.mean()) if r["completed"] else float("nan")


def _chirp():
    t = np.arange(1, tr.EPISODE_STEPS + 1) * tr.CONTROL_DT
    ws = 0.5 + 0.45 * np.sin(2 * np.pi * (0.5 * t + 1.5 * t * t))
    return np.stack([ws, 1 - ws], 1)


def _row(group, name, goal, held_out=False, **finger):
    """A row; `finger` the vector env's options for its finger (finger_rl.tasks.fleet)."""
    return {"group": group, "case": name, "goal": goal, "held_out": held_out, "spec": finger}


def cases() -> list:
    """The table's rows: group, case name, which goal applies, held out or not, and the finger
    ("spec": its selector and variation options, as finger_rl.tasks.fleet takes them)."""
    rows = []
    for s in (0.9, 1.0, 1.1, 1.25):
        for sel in ("sinusoidal", "linear"):
            rows.append(_row("paper", f"{sel} @ {s:g}", "nominal", selector=sel, scale=s))
    for sel in ("M2575", "M5050", "M7525"):
        rows.append(_row("paper", f"{sel} @ 1", "nominal", selector=sel))
    for s in (0.95, 1.05, 1.17, 1.22):
        rows.append(_row("scale", f"M5050 @ {s:g}", "nominal", True, selector="M5050", scale=s))
    for ws in (0.1, 0.37, 0.63, 0.9):
        rows.append(_row("blend", f"w_s={ws:g} @ 1.25", "nominal", True, selector=(ws, 1 - ws), scale=1.25))
    for sel in ("ramp", "swing", "step", "ramp:linear->sinusoidal", "swing@0.25"):
        for s in (0.9, 1.25):
            rows.append(_row("stream", f"{sel} @ {s:g}", "nominal", selector=sel, scale=s))
    for name, sel in (
        ("swing:M2575->M7525@0.8", "swing:M2575->M7525@0.8"),
        ("step:M7525->M2575@0.3", "step:M7525->M2575@0.3"),
        ("chirp", _chirp()),
    ):
        rows.append(_row("stream", name, "nominal", True, selector=sel, scale=1.1))
    for f in (
        (1, 1, 1.2),
        (1, 1, 0.8),
        (1.2, 1, 1),
        (0.8, 1.2, 1.2),
        (1.2, 0.8, 1.2),
        (1.2, 1.2, 1.2),
        (0.8, 0.8, 0.8),
    ):
        for sel in ("sinusoidal", "linear"):
            rows.append(
                _row("mass", f"{sel} m,I x{f}", "mismatch", selector=sel, mass_factors=f, inertia_factors=f)
            )
    for what, kw in (
        ("damping+stiffness", dict(damping="physiological", stiffness="physiological")),
        ("damping", dict(damping="physiological")),
        ("stiffness", dict(stiffness="physiological")),
    ):
        for sel in ("sinusoidal", "linear"):
            rows.append(_row("passive", f"{sel} physiological {what}", "mismatch", selector=sel, **kw))
    for sel in ("sinusoidal", "linear", "swing"):
        rows.append(_row("noise", f"{sel} 1 mrad, 0.02 rad/s", "mismatch", selector=sel, **NOISE))
        rows.append(_row("delay", f"{sel} 1-step delay", "mismatch", selector=sel, observation_delay=1))
    every = dict(damping="physiological", stiffness="physiological", observation_delay=1, **NOISE)
    for sel, s, f in (
        ("sinusoidal", 1.25, (1.2, 0.8, 1.2)),
        ("linear", 0.9, (0.8, 1.2, 1.2)),
        ("swing", 1.1, (1.2, 1.2, 1.2)),
        ("step", 1.0, (0.8, 0.8, 1.2)),
        ("M5050", 1.25, (1.2, 1.2, 0.8)),
    ):
        rows.append(
            _row(
                "combined",
                f"{sel} @ {s:g} m,I x{f} + all",
                "mismatch",
                selector=sel,
                scale=s,
                mass_factors=f,
                inertia_factors=f,
                **every,
            )
        )
    rng = np.random.default_rng(HELD_OUT_SEED)
    for i in range(8):
        ws = float(rng.uniform(0, 1))
        sel = (ws, 1 - ws) if i % 2 else "swing:sinusoidal->M5050@0.4"
        rows.append(
            _row(
                "held-out draw",
                f"draw {i}: {f'w_s={ws:.2f}' if i % 2 else 'swing S->M5050'}",
                "mismatch",
                True,
                selector=sel,
                scale=float(rng.uniform(0.9, 1.25)),
                mass_factors=tuple(rng.uniform(0.8, 1.2, 3)),
                inertia_factors=tuple(rng.uniform(0.8, 1.2, 3)),
                damping=tuple(rng.uniform() * np.array(PHYS["damping"])),
                stiffness=tuple(rng.uniform() * np.array(PHYS["stiffness"])),
                observation_delay=int(rng.integers(0, 2)),
                **NOISE,
            )
        )
    return rows


class PerScale:
    """A batch controller for a stateless policy that takes one scale at a time and has no batch
    form: each step, reset(scale=s) then the call, per group of equal scale."""

    def __init__(self, policy):
        self.policy = policy

    def start(self, batch):
        scales = batch.scales
        self.groups = [(s, np.flatnonzero(scales == s)) for s in np.unique(scales)]

    def act(self, batch, obs):
        out = np.zeros((len(obs), 3))
        for s, idx in self.groups:
            self.policy.reset(scale=float(s))
            out[idx] = self.policy(obs[idx])
        return out


class Batched:
    """A batch controller for a policy with a batch form (finger_rl.eval.evaluate.batch_form: the
    generalist, the specialists): one policy call per step for every finger of the batch."""

    def __init__(self, policy):
        self.policy = policy

    def start(self, batch):
        self.call = batch_form(self.policy, batch.scales)

    def act(self, batch, obs):
        return self.call(obs)


def batch_controller(policy):
    """The batch form of a policy: its own (Batched) or, for one without, PerScale."""
    return Batched(policy) if hasattr(policy, "batched") else PerScale(policy)


def _paper(row):
    name = row["case"].split(" @ ")[0]
    scale = row["spec"].get("scale", 1.0)
    if name in PAPER_TABLE2_MM:
        return PAPER_TABLE2_MM[name]["own"][0]
    return PAPER_ERRORS_MM.get(scale, {}).get(name, (None,))[0]


def _meets(r, row, skip):
    """Whether result r meets its row's goal; its mean leaves out the waypoints `skip`
    (settling_waypoints)."""
    if not r["completed"]:
        return False
    mean_goal, final_goal = NOMINAL_GOAL_MM if row["goal"] == "nominal" else MISMATCH_GOAL_MM
    ok = goal_mean(r, skip) <= mean_goal and r["final_mm"] <= final_goal
    paper = _paper(row) if row["group"] == "paper" else None
    return ok and (paper is None or r["mean_mm"] <= paper)


def _result(r):
    return {
        "completed": r["completed"],
        "failure_step": r["failure_step"],
        "mean_mm": r["mean_mm"],
        "std_mm": r["std_mm"],
        "final_mm": r["final_mm"],
    }


def robustness_table(policy, reference=True, rows=None, seed=0) -> list:
    """Every row of cases() (or `rows`) for the policy and, beside it, the nominal-model reference."""
    rows = cases() if rows is None else rows
    specs = [r["spec"] for r in rows]
    mine = fleet.run(specs, batch_controller(policy), seed=seed)
    ref = fleet.run(specs, nominal_reference(), seed=seed) if reference else [None] * len(rows)
    out = []
    for row, r, c in zip(rows, mine, ref, strict=True):
        skip = settling_waypoints(tr.selector_stream(row["spec"]["selector"]))
        settle = (
            None
            if skip.size == 0
            else {
                "skipped_waypoints_ms": [int(tr.WAYPOINT_STEPS[i]) for i in skip],
                "policy_mean_mm": goal_mean(r, skip),
                "reference_mean_mm": None if c is None else goal_mean(c, skip),
            }
        )
        out.append(
            {
                "group": row["group"],
                "case": row["case"],
                "held_out": row["held_out"],
                "goal": row["goal"],
                "policy": _result(r),
                "meets_goal": _meets(r, row, skip),
                "paper_mean_mm": _paper(row) if row["group"] == "paper" else None,
                "reference": None if c is None else _result(c),
                "settling": settle,
            }
        )
    return out


def beside_specialist(table, specialist, seed=0) -> list:
    """The paper's own rows with the specialist (e.g. finger_rl.learn.policy.load_policy of the
    scale-1 policy) beside the generalist: adds row["specialist"] to the rows of group "paper"."""
    rows = [r for r in cases() if r["group"] == "paper"]
    got = {
        row["case"]: _result(r)
        for row, r in zip(
            rows, fleet.run([r["spec"] for r in rows], batch_controller(specialist), seed=seed), strict=True
        )
    }
    for r in table:
        if r["group"] == "paper" and r["case"] in got:
            r["specialist"] = got[r["case"]]
    return table


def format_paper_rows(table) -> str:
    """The paper's rows: paper mean, generalist, and the specialist where beside_specialist ran."""
    lines = [f"{'paper row':<18}{'paper mm':>9} | {'generalist':>29} | {'specialist':>29}"]
    for r in table:
        if r["group"] == "paper":
            lines.append(
                f"{r['case']:<18}{r['paper_mean_mm']:9.3f} | "
                f"{_cell(r['policy'])} | {_cell(r.get('specialist'))}"
            )
    return "\n".join(lines)


def summary(table) -> dict:
    return {
        "rows": len(table),
        "completed": sum(r["policy"]["completed"] for r in table),
        "meet_goal": sum(r["meets_goal"] for r in table),
        "all_goals_met": all(r["meets_goal"] for r in table),
        "reference_completed": sum(bool(r["reference"] and r["reference"]["completed"]) for r in table),
    }


def _cell(r):
    if r is None:
        return f"{'':>29}"
    status = "ok" if r["completed"] else f"fail@{r['failure_step']}"
    if not math.isfinite(r["mean_mm"]):
        return f"{status:>9} {'-':>11} {'-':>7}"
    final = f"{r['final_mm']:7.3f}" if math.isfinite(r["final_mm"]) else f"{'-':>7}"
    return f"{status:>9} {r['mean_mm']:5.3f}+-{r['std_mm']:5.3f} {final}"


def format_table(table) -> str:
    head = (
        f"{'group':<14}{'case':<44}{'goal':>5} | {'policy: status':>9} {'mean+-std mm':>11} {'final':>7} "
        f"| {'CT nominal':>9} {'mean+-std mm':>11} {'final':>7}"
    )
    lines = [head, "-" * len(head)]
    for r in table:
        name = r["case"] + (" (held out)" if r["held_out"] else "")
        paper = f" [paper {r['paper_mean_mm']:.2f}]" if r["paper_mean_mm"] is not None else ""
        mark = ("met" if r["meets_goal"] else "NO") + ("*" if r.get("settling") else "")
        lines.append(
            f"{r['group']:<14}{(name + paper)[:43]:<44}{mark:>5} "
            f"| {_cell(r['policy'])} | {_cell(r['reference'])}"
        )
    for r in table:
        if r.get("settling"):
            st = r["settling"]
            ref_mm = st["reference_mean_mm"]
            ref = (
                ""
                if ref_mm is None
                else (
                    ", CT nominal left the range"
                    if not math.isfinite(ref_mm)
                    else f", CT nominal {ref_mm:.3f} mm"
                )
            )
            lines.append(
                f"* {r['case']}: the selector jumps; mean without "
                f"the waypoint(s) at {st['skipped_waypoints_ms']} ms "
                f"(within {SETTLE_MS} ms after it): policy {st['policy_mean_mm']:.3f} mm{ref}"
            )
    s = summary(table)
    lines.append(
        f"{s['completed']}/{s['rows']} completed, {s['meet_goal']}/{s['rows']} meet their goal; "
        f"computed-torque reference (nominal model) completes {s['reference_completed']}/{s['rows']}"
    )
    return "\n".join(lines)


def _strict(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_strict(v) for v in x]
    return x


def to_json(table) -> str:
    """Strict JSON (NaN -> null) of the table and its summary."""
    return json.dumps({"summary": summary(table), "rows": _strict(table)}, indent=1, allow_nan=False)


def stream_figure(policy, path, selector="swing", scale=1.0):
    """A PNG of one stream: the selector over time (top), the desired and achieved fingertip x, y."""
    # a heavy dependency, imported only where it is used
    from matplotlib.figure import Figure

    batch = fleet.episodes([{"selector": selector, "scale": scale}])
    ctl = batch_controller(policy)
    ctl.start(batch)
    while not batch.done:
        batch.step(ctl.act(batch, batch.obs))
    tips = batch.tips[0] * 1e3
    t = np.arange(1, tr.EPISODE_STEPS + 1) * tr.CONTROL_DT
    stream = batch.streams[0]
    desired = tr.desired_fingertip(stream, t, batch.env.dynamics.lengths[0]) * 1e3
    fig = Figure(figsize=(7, 6))
    ax = fig.subplots(3, 1, sharex=True)
    ax[0].plot(t, stream[:, 0], label="w_s")
    ax[0].plot(t, stream[:, 1], label="w_l")
    ax[0].set_ylabel("selector")
    ax[0].legend(loc="upper right")
    for i, axis in enumerate("xy"):
        ax[i + 1].plot(t, desired[:, i], "--", label="desired")
        ax[i + 1].plot(t, tips[:, i], label="achieved")
        ax[i + 1].set_ylabel(f"fingertip {axis} (mm)")
        ax[i + 1].legend(loc="best")
    ax[2].set_xlabel("time (s)")
    ax[0].set_title(
        f"stream {tr.selector_name(stream) if isinstance(selector, np.ndarray) else selector}, "
        f"scale {scale:g}"
    )

    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return atomic_write_bytes(path, buf.getvalue())
