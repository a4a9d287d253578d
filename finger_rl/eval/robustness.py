"""The robustness table: scales x blends x streams x mismatch x damping x noise x delay, and hardware.

    rows = robustness_table(policy, base=finger_rl.load_policy("generalist", residual=False))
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
These are the original rows (original_cases(), 71).

The hardware group (hardware_cases()) adds a real prosthesis's flaws, each alone (observation
delay 1-5 ms, actuator lag 5-20 ms, Coulomb friction 1-5 mN m, masses and inertias +-30 %,
gravity turned 90, 180, -90 deg, twice the physiological stiffness) and combined (3 ms delay,
10 ms lag, 3 mN m friction, masses +-20 %, physiological damping and stiffness, on moving
selectors at sizes 0.9-1.25); goal: completes, mean <= 1 mm and final <= 1 mm. With `base` (the
policy with its learned residual off) every row also gets the base alone's column, and the
summary the hardware-set statistic (hardware_set: the policy's mean error over the hardware
rows, a failed episode counting FAILURE_MM, against its base's; the goal a ratio <= 0.5) and
the rows where the policy is worse than its base by more than 10 % and 0.05 mm at once
(worse_than_base). hw_reference=True adds computed-torque-hw (finger_rl.control.hardware,
told each finger's delay, lag and passive joints) as a further column.

A selector that jumps (the step streams) makes the desired angles jump: theta_d(t) is the blend
in force at t, so at the step of "step" the target moves by the difference of the two paths
within 1 ms (0.33 rad per joint at t = 0.5 s). No finger within 0.1 N m follows that: at scale
1.25 the MCP torque of every controller measured (the computed-torque reference, the robust
teacher, the generalist) is saturated for the whole 20 ms to the next waypoint, which all of
them miss by 28-38 mm. The goal's mean for such a row therefore skips the waypoints within
SETTLE_MS after a jump (one waypoint period; the mean over all 25 is still shown, and the
final-point goal is unchanged); the row is marked `*` and its settled mean printed below the
table. A jump is a weight change over trajectory.JUMP in one step; the smooth streams move at most 0.013
per step (swing@0.25), so only the step streams have one.
"""

from __future__ import annotations

import io as _io
import json
import math

import numpy as np

from finger_rl.control.demonstrator import nominal_reference
from finger_rl.control.hardware import HardwareComputedTorqueController
from finger_rl.eval.evaluate import PAPER_ERRORS_MM, PAPER_TABLE2_MM, batch_form
from finger_rl.io import atomic_write_bytes
from finger_rl.model import finger as fg
from finger_rl.tasks import fleet
from finger_rl.tasks import trajectory as tr

PHYS = fg.PASSIVE_PRESETS["physiological"]
NOISE = dict(angle_noise=1e-3, velocity_noise=0.02)  # "about 1 mrad"; velocities 0.02 rad/s
HELD_OUT_SEED = 15
NOMINAL_GOAL_MM, MISMATCH_GOAL_MM = (0.5, 1.0), (1.0, 1.0)  # (mean, final)
HARDWARE_GOAL_MM = (1.0, 1.0)  # (mean, final): the hardware group's goal
HARDWARE_GROUP = "hardware"
# the hardware-set statistic: a failed episode counts as this error (mm); the full policy's mean over
# the hardware rows is to be at most HARDWARE_RATIO_GOAL of its base's
FAILURE_MM, HARDWARE_RATIO_GOAL = 10.0, 0.5
# a row on which the policy is worse than its base by more than both of these at once
WORSE_FRACTION, WORSE_MM = 0.10, 0.05
SETTLE_MS = 40  # the goal's mean skips the waypoints within this long after a jump (module docstring)


def settling_waypoints(stream) -> np.ndarray:
    """Indices (into the 25 waypoints) that lie within SETTLE_MS after a jump of the selector.
    stream[i] is in force at step i + 1, so a jump between rows i - 1 and i lands at t = i ms."""
    jumps_ms = (
        (np.flatnonzero(np.abs(np.diff(np.asarray(stream, float), axis=0)).max(axis=1) > tr.JUMP) + 1)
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
    return rows + hardware_cases()


def hardware_cases() -> list:
    """The hardware group: a finger with a real prosthesis's flaws (the env's observation_delay,
    action_lag, joint_friction, gravity_angle, mass/inertia and passive-joint options), each axis
    alone at a few values and combined on moving selectors at sizes 0.9-1.25; goal "hardware":
    completes, mean <= 1 mm and final <= 1 mm. Gravity is not in the combined rows: gravity turned
    90 deg with a lag of 8 ms or more cannot be followed within the torque limit, and is left out."""
    rows = []

    def add(name, sel, **finger):
        rows.append(_row(HARDWARE_GROUP, f"{sel} {name}", "hardware", selector=sel, **finger))

    for d, sel in ((1, "sinusoidal"), (2, "linear"), (3, "M5050"), (5, "sinusoidal"), (5, "linear")):
        add(f"delay {d} ms", sel, observation_delay=d)
    for lag, sel in ((5, "sinusoidal"), (10, "linear"), (20, "sinusoidal"), (20, "linear")):
        add(f"lag {lag} ms", sel, action_lag=float(lag))
    for f, sel in ((1, "sinusoidal"), (3, "linear"), (5, "sinusoidal"), (5, "linear")):
        add(f"friction {f} mN m", sel, joint_friction=f * 1e-3)
    for f, sel in (
        ((1.3, 0.7, 1.3), "sinusoidal"),
        ((0.7, 1.3, 0.7), "linear"),
        ((1.3, 1.3, 1.3), "M5050"),
        ((0.7, 0.7, 0.7), "sinusoidal"),
    ):
        add(f"m,I x{f}", sel, mass_factors=f, inertia_factors=f)
    for deg, sel in ((90, "sinusoidal"), (180, "linear"), (-90, "M5050")):
        add(f"gravity {deg} deg", sel, gravity_angle=math.radians(deg))
    for sel in ("sinusoidal", "linear"):
        add("stiffness 2x physiological", sel, stiffness=tuple(2 * np.array(PHYS["stiffness"])))
    combined = dict(
        observation_delay=3,
        action_lag=10.0,
        joint_friction=3e-3,
        damping="physiological",
        stiffness="physiological",
    )
    for sel, s, f in (
        ("swing", 0.9, (1.2, 0.8, 1.2)),
        ("ramp", 1.0, (0.8, 1.2, 0.8)),
        ("swing@0.25", 1.1, (1.2, 1.2, 0.8)),
        ("swing", 1.25, (0.8, 1.2, 0.8)),
        ("ramp", 1.25, (1.2, 0.8, 1.2)),
    ):
        add(
            f"@ {s:g} m,I x{f} + hw",
            sel,
            scale=s,
            mass_factors=f,
            inertia_factors=f,
            **combined,
        )
    return rows


def original_cases() -> list:
    """The rows of cases() outside the hardware group (the table's rows before it)."""
    return [r for r in cases() if r["group"] != HARDWARE_GROUP]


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


class Told(Batched):
    """Batched for a policy told each finger's observation delay and actuator lag (a hardware
    policy, told_hardware: what a device's data sheet gives), never its masses, friction or gravity."""

    def start(self, batch):
        self.call = self.policy.batched(*batch.told())


def batch_controller(policy):
    """The batch form of a policy: Told for a hardware policy, its own (Batched) or, for one
    without, PerScale."""
    if getattr(policy, "told_hardware", False):
        return Told(policy)
    return Batched(policy) if hasattr(policy, "batched") else PerScale(policy)


class HardwareReference:
    """A batch controller of computed-torque-hw (finger_rl.control.hardware), one per finger, each
    told what its data sheet gives of its episode (batch.variations: the observation delay, the
    actuator lag, the passive joints; its size and selector stream), not the masses, the
    friction or gravity. Slow: its edge guard solves linear programmes."""

    def start(self, batch):
        self.fingers = []
        for i, v in enumerate(batch.variations):
            c = HardwareComputedTorqueController(
                selector=batch.streams[i],
                scale=float(batch.scales[i]),
                observation_delay=int(v.observation_delay),
                action_lag=float(v.action_lag),
                damping=tuple(v.damping),
                stiffness=tuple(v.stiffness),
            )
            self.fingers.append(c)

    def act(self, batch, obs):
        out = np.zeros((len(obs), 3))
        for i in np.flatnonzero(batch.alive):
            out[i] = self.fingers[i](obs[i])
        return out


def _paper(row):
    name = row["case"].split(" @ ")[0]
    scale = row["spec"].get("scale", 1.0)
    if name in PAPER_TABLE2_MM:
        return PAPER_TABLE2_MM[name]["own"][0]
    return PAPER_ERRORS_MM.get(scale, {}).get(name, (None,))[0]


GOALS_MM = {"nominal": NOMINAL_GOAL_MM, "mismatch": MISMATCH_GOAL_MM, "hardware": HARDWARE_GOAL_MM}


def _meets(r, row, skip):
    """Whether result r meets its row's goal; its mean leaves out the waypoints `skip`
    (settling_waypoints)."""
    if not r["completed"]:
        return False
    mean_goal, final_goal = GOALS_MM[row["goal"]]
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
        "command_change": r["command_change"],
    }


def robustness_table(policy, reference=True, rows=None, seed=0, base=None, hw_reference=False) -> list:
    """Every row of cases() (or `rows`) for the policy and, beside it, the nominal-model reference;
    base: the same policy with its learned residual off (finger_rl.load_policy(name,
    residual=False)), run on every row as its own column; hw_reference: also computed-torque-hw
    (HardwareReference; slow)."""
    rows = cases() if rows is None else rows
    specs = [r["spec"] for r in rows]
    none = [None] * len(rows)
    mine = fleet.run(specs, batch_controller(policy), seed=seed)
    alone = none if base is None else fleet.run(specs, batch_controller(base), seed=seed)
    ref = fleet.run(specs, nominal_reference(), seed=seed) if reference else none
    hw = fleet.run(specs, HardwareReference(), seed=seed) if hw_reference else none
    out = []
    for row, r, b, c, h in zip(rows, mine, alone, ref, hw, strict=True):
        skip = settling_waypoints(tr.selector_stream(row["spec"]["selector"]))
        settle = None
        if skip.size:
            settle = {
                "skipped_waypoints_ms": [int(tr.WAYPOINT_STEPS[i]) for i in skip],
                "policy_mean_mm": goal_mean(r, skip),
                "reference_mean_mm": None if c is None else goal_mean(c, skip),
            }
            if b is not None:
                settle["base_mean_mm"] = goal_mean(b, skip)
            if h is not None:
                settle["hw_reference_mean_mm"] = goal_mean(h, skip)
        entry = {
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
        if b is not None:
            entry["base"] = _result(b)
            entry["base_meets_goal"] = _meets(b, row, skip)
        if h is not None:
            entry["hw_reference"] = _result(h)
            entry["hw_reference_meets_goal"] = _meets(h, row, skip)
        out.append(entry)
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


def scored_mm(r, who="policy") -> float:
    """A row's error for the hardware statistic and the base comparison: the goal's mean (the
    settled mean on a row whose selector jumps) of column `who` ("policy", "base"), FAILURE_MM
    for an episode that failed."""
    res = r[who]
    if not res["completed"]:
        return FAILURE_MM
    st = r.get("settling")
    if st and st.get(f"{who}_mean_mm") is not None:
        return float(st[f"{who}_mean_mm"])
    return float(res["mean_mm"])


def worse_than_base(r) -> bool:
    """Whether the policy is worse than its base on row r by more than WORSE_FRACTION and
    WORSE_MM at once (scored_mm: a failure counts FAILURE_MM)."""
    p, b = scored_mm(r, "policy"), scored_mm(r, "base")
    return p > b * (1 + WORSE_FRACTION) and p - b > WORSE_MM


def hardware_set(table) -> dict | None:
    """Over the hardware rows: the full policy's mean error (scored_mm) against its base's and
    their ratio (the goal: at most HARDWARE_RATIO_GOAL); None without hardware rows or base column."""
    hw = [r for r in table if r["group"] == HARDWARE_GROUP]
    if not hw or any(r.get("base") is None for r in hw):
        return None
    policy = float(np.mean([scored_mm(r, "policy") for r in hw]))
    base = float(np.mean([scored_mm(r, "base") for r in hw]))
    ratio = policy / base if base > 0 else float("inf")
    return {
        "rows": len(hw),
        "failure_mm": FAILURE_MM,
        "policy_mean_mm": policy,
        "base_mean_mm": base,
        "ratio": ratio,
        "ratio_goal": HARDWARE_RATIO_GOAL,
        "met": ratio <= HARDWARE_RATIO_GOAL,
    }


def _group_count(rows, key="meets_goal") -> dict:
    return {"rows": len(rows), "met": sum(bool(r.get(key)) for r in rows)}


def summary(table) -> dict:
    """The counts; "original" and "hardware": rows met in each group; "command_change": the
    policy's command change per step over the completed hardware rows (mean, largest); with a base
    column, the base's count, the hardware-set statistic and the rows where the policy is worse
    than its base."""
    original = [r for r in table if r["group"] != HARDWARE_GROUP]
    hardware = [r for r in table if r["group"] == HARDWARE_GROUP]
    out = {
        "rows": len(table),
        "completed": sum(r["policy"]["completed"] for r in table),
        "meet_goal": sum(r["meets_goal"] for r in table),
        "all_goals_met": all(r["meets_goal"] for r in table),
        "reference_completed": sum(bool(r["reference"] and r["reference"]["completed"]) for r in table),
        "original": _group_count(original),
        "hardware": _group_count(hardware),
        "command_change": _command_change(hardware),
    }
    with_base = [r for r in table if r.get("base") is not None]
    if with_base:
        out["base"] = {
            "completed": sum(r["base"]["completed"] for r in with_base),
            "original": _group_count([r for r in original if "base" in r], "base_meets_goal"),
            "hardware": _group_count([r for r in hardware if "base" in r], "base_meets_goal"),
        }
        worse = [r["case"] for r in with_base if worse_than_base(r)]
        out["worse_than_base"] = {
            "rows": len(worse),
            "cases": worse,
            "fraction": WORSE_FRACTION,
            "mm": WORSE_MM,
        }
        out["hardware_set"] = hardware_set(table)
    with_hw = [r for r in table if r.get("hw_reference") is not None]
    if with_hw:
        out["hw_reference"] = {
            "completed": sum(r["hw_reference"]["completed"] for r in with_hw),
            "original": _group_count([r for r in original if "hw_reference" in r], "hw_reference_meets_goal"),
            "hardware": _group_count([r for r in hardware if "hw_reference" in r], "hw_reference_meets_goal"),
        }
    return out


def _command_change(rows) -> dict:
    """The policy's command change per step (fleet's command_change) over the completed rows: mean
    and largest (None without such rows)."""
    changes = [r["policy"]["command_change"] for r in rows if r["policy"]["completed"]]
    if not changes:
        return {"mean": None, "largest": None}
    return {"mean": float(np.mean(changes)), "largest": float(np.max(changes))}


def _cell(r):
    if r is None:
        return f"{'':>29}"
    status = "ok" if r["completed"] else f"fail@{r['failure_step']}"
    if not math.isfinite(r["mean_mm"]):
        return f"{status:>9} {'-':>11} {'-':>7}"
    final = f"{r['final_mm']:7.3f}" if math.isfinite(r["final_mm"]) else f"{'-':>7}"
    return f"{status:>9} {r['mean_mm']:5.3f}+-{r['std_mm']:5.3f} {final}"


def _mark(met, settling):
    return ("met" if met else "NO") + ("*" if settling else "")


def format_table(table) -> str:
    """The table as text: per row the policy's cell and goal mark, the base alone's (where the
    table has a base column), the nominal-model reference's and computed-torque-hw's (where run);
    the settled means of the jumping rows; the summary lines."""
    has_base = any(r.get("base") is not None for r in table)
    has_hw = any(r.get("hw_reference") is not None for r in table)
    cols = f" {'mean+-std mm':>11} {'final':>7}"
    head = f"{'group':<14}{'case':<44}{'goal':>5} | {'policy: status':>9}{cols}"
    if has_base:
        head += f" | {'base':>4} {'base alone':>9}{cols}"
    head += f" | {'CT nominal':>9}{cols}"
    if has_hw:
        head += f" | {'hw':>4} {'CT-hw':>9}{cols}"
    lines = [head, "-" * len(head)]
    for r in table:
        name = r["case"] + (" (held out)" if r["held_out"] else "")
        paper = f" [paper {r['paper_mean_mm']:.2f}]" if r["paper_mean_mm"] is not None else ""
        line = f"{r['group']:<14}{(name + paper)[:43]:<44}{_mark(r['meets_goal'], r.get('settling')):>5} "
        line += f"| {_cell(r['policy'])}"
        if has_base:
            base = r.get("base")
            mark = "" if base is None else _mark(r["base_meets_goal"], r.get("settling"))
            line += f" | {mark:>4} {_cell(base)}"
        line += f" | {_cell(r['reference'])}"
        if has_hw:
            hw = r.get("hw_reference")
            mark = "" if hw is None else _mark(r["hw_reference_meets_goal"], r.get("settling"))
            line += f" | {mark:>4} {_cell(hw)}"
        lines.append(line)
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
            extra = "".join(
                f", {label} {_mm(st[key])}"
                for key, label in (("base_mean_mm", "base alone"), ("hw_reference_mean_mm", "CT-hw"))
                if key in st
            )
            lines.append(
                f"* {r['case']}: the selector jumps; mean without "
                f"the waypoint(s) at {st['skipped_waypoints_ms']} ms "
                f"(within {SETTLE_MS} ms after it): policy {st['policy_mean_mm']:.3f} mm{extra}{ref}"
            )
    lines += summary_lines(summary(table))
    return "\n".join(lines)


def _mm(x):
    return "left the range" if x is None or not math.isfinite(x) else f"{x:.3f} mm"


def _groups(s):
    o, h = s["original"], s["hardware"]
    return f"{o['met']}/{o['rows']} original rows met" + (
        f"; hardware rows {h['met']}/{h['rows']} met" if h["rows"] else ""
    )


def summary_lines(s) -> list:
    """The summary under the table (summary(table)'s numbers in words)."""
    lines = [
        f"policy: {s['completed']}/{s['rows']} completed, {s['meet_goal']}/{s['rows']} meet their goal "
        f"({_groups(s)}); computed-torque reference (nominal model) completes "
        f"{s['reference_completed']}/{s['rows']}"
    ]
    if "base" in s:
        b = s["base"]
        lines.append(
            f"base alone (the policy with its learned residual off): {b['completed']}/{s['rows']} completed "
            f"({_groups(b)})"
        )
        w = s["worse_than_base"]
        lines.append(
            f"rows where the policy is worse than its base by > {w['fraction']:.0%} and > {w['mm']:g} mm at "
            f"once (a failure counts {FAILURE_MM:g} mm): {w['rows']}/{s['rows']}"
            + (f" ({', '.join(w['cases'])})" if w["cases"] else "")
        )
        hs = s["hardware_set"]
        if hs is not None:
            lines.append(
                f"hardware set ({hs['rows']} rows, a failure = {hs['failure_mm']:g} mm): policy mean "
                f"{hs['policy_mean_mm']:.3f} mm, base alone {hs['base_mean_mm']:.3f} mm, ratio "
                f"{hs['ratio']:.3f} (goal <= {hs['ratio_goal']:g}: {'met' if hs['met'] else 'NOT met'})"
            )
    if "hw_reference" in s:
        h = s["hw_reference"]
        lines.append(f"computed-torque-hw: {h['completed']}/{s['rows']} completed ({_groups(h)})")
    return lines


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
