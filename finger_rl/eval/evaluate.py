"""Deterministic rollouts and the paper's metrics (SPEC §8), plus the report against the paper.

The primary error is at the 25 waypoint instants (40, 80, ..., 1000 ms) against the desired
fingertip at that instant; the dense error over all steps against the continuous path is
reported beside it (SPEC §8, a choice the paper leaves open). Errors are in mm, torques N mm.
"""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import numpy as np

from finger_rl.io import atomic_write_text, strict_json
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

# SPEC §8, for the report.
PAPER_ERRORS_MM = {  # scale: {selector: (mean, std)}
    1.0: {"sinusoidal": (3.984, 2.899), "linear": (3.220, 1.419)},
    0.9: {"sinusoidal": (3.495, 2.612), "linear": (2.760, 1.208)},
    1.1: {"sinusoidal": (4.069, 2.963), "linear": (3.417, 1.752)},
    1.25: {"sinusoidal": (4.635, 3.401), "linear": (3.915, 2.028)},
}
PAPER_FINAL_POINT_MM = {"sinusoidal": ((-25.249, -27.611), 4.883), "linear": ((-25.503, -26.405), 4.772)}
PAPER_MAX_MIN_MM = {"sinusoidal": (16.241, 0.081), "linear": (10.563, 0.225)}
PAPER_PEAK_TORQUE_J1_NMM = {"sinusoidal": 97.512, "linear": 80.898}
PAPER_TABLE2_MM = {
    "M2575": {"own": (4.952, 2.467), "linear": (4.428, 2.146), "sinusoidal": (22.53, 10.91)},
    "M5050": {"own": (5.976, 2.973), "linear": (17.92, 9.607), "sinusoidal": (8.178, 4.096)},
    "M7525": {"own": (5.001, 3.100), "linear": (22.40, 12.43), "sinusoidal": (4.330, 2.429)},
}
MIXTURES = tuple(PAPER_TABLE2_MM)  # Table 2's blends, the one definition (figures use it too)
# the paper's two trajectories, the default selectors of every report
PAPER_SELECTORS = tuple(PAPER_MAX_MIN_MM)


def selector_label(selector) -> str:
    """The name a selector goes by in logs and results: its own name, or its weights'."""
    return selector if isinstance(selector, str) else tr.selector_name(tr.selector_weights(selector))


def rollout(policy, selector=PAPER_SELECTORS[0], scale=1.0, **env_kwargs):
    """Run one noiseless episode; returns per-step arrays (time, q, v, torque, fingertip, target,
    reward) and the totals. `policy` maps an observation (8,) to an action (3,). rollouts with
    one episode: the same code as many fingers at once."""
    return rollouts(policy, [(selector, scale)], **env_kwargs)[0]


def rollouts(policy, episodes, threads=1, **env_kwargs) -> list:
    """Noiseless episodes, one per (selector, scale) of `episodes`, as the fingers of one
    FingerTrajectoryVectorEnv (one episode: FingerTrajectoryEnv, _OneFinger) with one policy
    call per step for all of them (batch_form); a list of rollout dicts (see rollout) in their
    order. The physics is the same to 1e-12 whatever the batch; a float32 actor's action may
    differ in its last bits (about 1e-7 relative: the matrix product's blocking depends on the
    number of rows), a float64 policy's not at all (tests/eval/test_rollouts.py). env_kwargs
    (inertia, finger, damping, stiffness, ...) describe every finger."""
    episodes = [(sel, float(fg.validate_scale(s))) for sel, s in episodes]
    if not episodes:
        return []
    act = batch_form(policy, [s for _, s in episodes], env_kwargs)
    if act is None:  # per-episode state and no batch form of its own: one finger at a time
        return [_roll(_one_finger(policy, sel, s), [(sel, s)], threads, env_kwargs)[0] for sel, s in episodes]
    return _roll(act, episodes, threads, env_kwargs)


def batch_form(policy, scales, env_kwargs=None):
    """`policy` as one call per step for N fresh episodes of fingers of sizes `scales`: a
    callable (N, 8) -> (N, 3). A policy with a `batched(scales)` method gives its own
    (finger_rl.learn.policy.Policy, finger_rl.agents.generalist.GeneralistPolicy), a hardware policy
    (told_hardware) told the observation_delay and action_lag of `env_kwargs`; a plain callable (no
    reset) is called row by row; None for one that keeps per-episode state (it has reset) and
    has no batch form, which rollouts then drives one finger at a time."""
    if getattr(policy, "told_hardware", False):
        told = env_kwargs or {}
        scales = np.asarray(scales, float)
        return policy.batched(scales, told.get("observation_delay", 0), told.get("action_lag", 0.0))
    if hasattr(policy, "batched"):
        return policy.batched(np.asarray(scales, float))
    if hasattr(policy, "reset"):
        return None
    return lambda obs: np.array([policy(o) for o in obs], float)


def _one_finger(policy, selector, scale):
    """A stateful policy without a batch form, reset for one episode, as a batch of one."""
    policy.reset(selector=selector, scale=scale) if _takes_kwargs(policy.reset) else policy.reset()
    return lambda obs: np.asarray(policy(obs[0]), float)[None]


class _OneFinger:
    """FingerTrajectoryEnv as a batch of one, in the vector env's arrays: for one finger its step
    is several times faster than the vector env's (scripts/bench_env.py), with the same numbers to
    1e-12 (tests/tasks/test_env.py)."""

    def __init__(self, selector, scale, **env_kwargs):
        self.env = FingerTrajectoryEnv(selector=selector, scale=scale, **env_kwargs)
        self.lengths = self.env.dynamics.lengths[None]

    def reset(self):
        return self.env.reset()[0][None]

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action[0])
        return (
            obs[None],
            np.array([reward]),
            np.array([terminated]),
            np.array([truncated]),
            {k: np.asarray(info[k])[None] for k in ("time", "torque", "fingertip", "target")},
        )


def _env(episodes, threads, env_kwargs):
    """The env of `episodes`, reset, and its observations: the vector env, or for one episode _OneFinger."""
    if len(episodes) == 1:
        env = _OneFinger(*episodes[0], **env_kwargs)
        return env, env.lengths, env.reset()
    env = FingerTrajectoryVectorEnv(
        len(episodes),
        selectors=[sel for sel, _ in episodes],
        scales=[s for _, s in episodes],
        threads=threads,
        **env_kwargs,
    )
    return env, env.dynamics.lengths, env.reset()[0]


def _roll(act, episodes, threads, env_kwargs) -> list:
    n = len(episodes)
    env, lengths, obs = _env(episodes, threads, env_kwargs)
    rec = {
        k: np.zeros((n, tr.EPISODE_STEPS, width))
        for k, width in (("q", 3), ("v", 3), ("torque", 3), ("fingertip", 2), ("target", 2))
    }
    rec.update(time=np.zeros((n, tr.EPISODE_STEPS)), reward=np.zeros((n, tr.EPISODE_STEPS)))
    alive, failed = np.ones(n, bool), np.zeros(n, bool)
    steps, ret = np.zeros(n, int), np.zeros(n)
    for k in range(tr.EPISODE_STEPS):
        # a finished finger's action is never used
        action = np.where(alive[:, None], np.asarray(act(obs), float), 0.0)
        obs, reward, terminated, truncated, info = env.step(action)
        for key, value in (
            ("time", info["time"]),
            ("q", obs[:, 2:5]),
            ("v", obs[:, 5:8]),
            ("torque", info["torque"]),
            ("fingertip", info["fingertip"]),
            ("target", info["target"]),
            ("reward", reward),
        ):
            rec[key][:, k] = value  # a finished finger's rows are cut off below
        ret[alive] += reward[alive]
        steps[alive] += 1
        failed |= terminated & alive
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    return [
        {
            **{key: value[i, : steps[i]] for key, value in rec.items()},
            "selector": tr.selector_weights(sel),
            "scale": s,
            "lengths": lengths[i],
            "steps": int(steps[i]),
            "failure": bool(failed[i]),
            "ret": float(ret[i]),
        }
        for i, (sel, s) in enumerate(episodes)
    ]


def _takes_kwargs(fn):
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    return "selector" in params


def error_stats(errors_mm):
    """mean, std, max, min (nan for no errors) and n of a set of errors in mm."""
    e = np.asarray(errors_mm, float)
    if e.size == 0:
        return {"mean": math.nan, "std": math.nan, "max": math.nan, "min": math.nan, "n": 0}
    return {
        "mean": float(e.mean()),
        "std": float(e.std()),
        "max": float(e.max()),
        "min": float(e.min()),
        "n": int(e.size),
    }


def waypoint_errors_mm(ro, against=None):
    """Fingertip error (mm) at the waypoint instants reached, against the desired path of
    `against` (default the rollout's own selector) at that instant."""
    against = ro["selector"] if against is None else against
    reached = tr.WAYPOINT_STEPS[tr.WAYPOINT_STEPS <= ro["steps"]]
    desired = tr.desired_fingertip(against, reached * tr.CONTROL_DT, ro["lengths"])
    return np.linalg.norm(ro["fingertip"][reached - 1] - desired, axis=1) * 1e3


def dense_errors_mm(ro, against=None):
    against = ro["selector"] if against is None else against
    desired = tr.desired_fingertip(against, ro["time"], ro["lengths"])
    return np.linalg.norm(ro["fingertip"] - desired, axis=1) * 1e3


def metrics(ro) -> dict:
    """SPEC §8 metrics of one rollout."""
    final_desired = tr.desired_fingertip(ro["selector"], tr.DURATION, ro["lengths"]) * 1e3
    final = ro["fingertip"][-1] * 1e3
    torque_nmm = ro["torque"] * 1e3
    return {
        "selector": tr.selector_name(ro["selector"]),
        "scale": ro["scale"],
        "steps": ro["steps"],
        "completed": ro["steps"] == tr.EPISODE_STEPS and not ro["failure"],
        "failure": ro["failure"],
        "return": ro["ret"],
        "waypoint_error_mm": error_stats(waypoint_errors_mm(ro)),
        "dense_error_mm": error_stats(dense_errors_mm(ro)),
        "final_point_mm": final.tolist(),
        "final_error_mm": float(np.linalg.norm(final - final_desired))
        if ro["steps"] == tr.EPISODE_STEPS
        else math.nan,
        "peak_torque_nmm": np.abs(torque_nmm).max(axis=0).tolist(),
        "first_step_torque_nmm": torque_nmm[0].tolist(),
    }


def noiseless_check(policy, scale=1.0, selectors=PAPER_SELECTORS, **env_kwargs) -> dict:
    """The check training runs at each evaluation: one noiseless episode per selector,
    {selector: {return, steps, completed, waypoint_mm}} (waypoint_mm: mean over the waypoints
    reached, nan if none)."""
    ros = rollouts(policy, [(sel, scale) for sel in selectors], **env_kwargs)
    return {selector_label(sel): _check_entry(ro) for sel, ro in zip(selectors, ros, strict=True)}


def _check_entry(ro) -> dict:
    """One episode's entry in a check, from its rollout (or the same keys of a batched one)."""
    err = waypoint_errors_mm(ro)
    return {
        "return": float(ro["ret"]),
        "steps": int(ro["steps"]),
        "completed": bool(ro["steps"] == tr.EPISODE_STEPS and not ro["failure"]),
        "waypoint_mm": float(err.mean()) if err.size else float("nan"),
    }


def batched_check(policy, scales, selectors=PAPER_SELECTORS, threads=1, **env_kwargs) -> dict:
    """noiseless_check at several finger scales at once, through the batched env.

    Every (selector, scale) episode runs as one finger of a FingerTrajectoryVectorEnv, and
    `policy(obs, scales)` maps the (N, 8) observations and the (N,) finger scales to (N, 3)
    actions each step. Each selector's entry is its worst over the scales (lowest return, fewest
    steps, completed only if every scale completed, largest waypoint error), so passes() and
    rank_key() read it as they read noiseless_check's; `by_scale` holds each scale's own entry.
    """
    pairs = [(sel, float(s)) for sel in selectors for s in scales]
    ros = rollouts(_ScaledCalls(policy), pairs, threads, **env_kwargs)
    res = {}
    for sel in selectors:
        by_scale = {
            f"{s:g}": _check_entry(ro) for (psel, s), ro in zip(pairs, ros, strict=True) if psel == sel
        }
        rows = list(by_scale.values())
        res[selector_label(sel)] = {
            "return": min(r["return"] for r in rows),
            "steps": min(r["steps"] for r in rows),
            "completed": all(r["completed"] for r in rows),
            "waypoint_mm": _worst(r["waypoint_mm"] for r in rows),
            "by_scale": by_scale,
        }
    return res


class _ScaledCalls:
    """A batch policy given as policy(obs (N, 8), scales (N,)) -> (N, 3), in batch_form's terms."""

    def __init__(self, policy):
        self.policy = policy

    def batched(self, scales):
        return lambda obs: self.policy(obs, scales)


def _worst(errors_mm) -> float:
    """The largest error, nan (no waypoint reached) counting as the worst."""
    errors = list(errors_mm)
    return math.nan if any(math.isnan(e) for e in errors) else max(errors)


def passes(check: dict, threshold: float) -> bool:
    """The paper's stop: every episode of a noiseless_check completed with return above threshold."""
    return all(r["completed"] and r["return"] > threshold for r in check.values())


def rank_key(check: dict) -> list:
    """How a noiseless_check ranks for the best policy (larger is better): most episodes
    completed, then most steps survived, then the lowest worst-case waypoint error, so a best
    policy exists from the first check on."""
    error = _worst(r["waypoint_mm"] for r in check.values())
    return [
        sum(r["completed"] for r in check.values()),
        sum(r["steps"] for r in check.values()),
        -error if math.isfinite(error) else -math.inf,
    ]


def table2(policy, scale=1.0, mixture_rollouts=None) -> dict:
    """Each mixture's fingertip path against its own mix and against each of the paper's paths
    (mixture_rollouts: the mixtures' rollouts by name, else rolled out here, all at once)."""
    ros = mixture_rollouts or dict(
        zip(MIXTURES, rollouts(policy, [(mix, scale) for mix in MIXTURES]), strict=True)
    )
    out = {}
    for mix in MIXTURES:
        ro = ros[mix]
        out[mix] = {
            "own": error_stats(waypoint_errors_mm(ro)),
            **{sel: error_stats(waypoint_errors_mm(ro, sel)) for sel in PAPER_SELECTORS},
            "steps": ro["steps"],
        }
    return out


def _recorded(value):
    """An env option as results.json keeps it: a name, numbers, or a finger's name and lengths."""
    if isinstance(value, str):
        return value
    if isinstance(value, fg.Finger):
        return {"name": value.name, "lengths_mm": [round(p.length * 1000, 6) for p in value.phalanges]}
    if np.ndim(value) == 0:  # a delay, a lag, one friction value, an angle
        return float(value)
    return list(map(float, value))


def evaluate_policy(
    policy, scales=fg.PAPER_SCALES, selectors=PAPER_SELECTORS, mixtures=True, **env_kwargs
) -> dict:
    """Everything the report needs: per scale and selector, and Table 2 at scale 1. env_kwargs
    (inertia, damping, stiffness) describe the finger; by default the paper's."""
    results = {
        "scales": {},
        "table2": None,
        "finger": {k: _recorded(v) for k, v in env_kwargs.items() if v is not None},
    }
    episodes = [(sel, s) for s in scales for sel in selectors] + (
        [(mix, 1.0) for mix in MIXTURES] if mixtures else []
    )
    ros = iter(rollouts(policy, episodes, **env_kwargs))  # every episode at once, in this order
    for s in scales:
        results["scales"][f"{s:g}"] = {
            tr.selector_name(tr.selector_weights(sel)): metrics(next(ros)) for sel in selectors
        }
    if mixtures:
        results["table2"] = table2(policy, 1.0, {mix: next(ros) for mix in MIXTURES})
    return results


def summary_table(results: dict) -> str:
    """A terminal table of the waypoint errors by scale and selector, beside the paper's."""
    lines = [
        f"{'scale':>5} {'selector':<11} {'steps':>5} {'return':>8} "
        f"{'waypoint error (mm)':>20} {'paper (mm)':>16}"
    ]
    for s, per in results["scales"].items():
        for sel, m in per.items():
            paper = PAPER_ERRORS_MM.get(float(s), {}).get(sel)
            paper_txt = f"{paper[0]:.3f} ± {paper[1]:.3f}" if paper else "-"
            lines.append(
                f"{s:>5} {sel:<11} {m['steps']:5d} {m['return']:8.1f} "
                f"{_pm(m['waypoint_error_mm']):>20} {paper_txt:>16}"
            )
    for mix, row in (results.get("table2") or {}).items():
        p = PAPER_TABLE2_MM[mix]["own"]
        lines.append(
            f"{'1':>5} {mix:<11} {row['steps']:5d} {'':>8} "
            f"{_pm(row['own']):>20} {p[0]:.3f} ± {p[1]:.3f}".rstrip()
        )
    return "\n".join(lines)


def _pm(stats):
    return f"{stats['mean']:.3f} ± {stats['std']:.3f}" if stats["n"] else "n/a"


def report_markdown(results: dict, title: str, source: str, figures=(), sections=()) -> str:
    """The report: the paper's metrics, then `sections` (markdown blocks, e.g. the main job's
    robustness table), then the figures."""
    lines = [
        f"# {title}",
        "",
        f"Policy: `{source}`. Deterministic rollouts; errors in mm at the 25 waypoint instants "
        "(40, 80, ..., 1000 ms) against the desired fingertip "
        "there (SPEC §8). Paper values from Rubio et al. 2025.",
        "",
    ]
    lines += [
        "## Waypoint error by finger scale",
        "",
        "| scale | selector | steps | return | waypoint error (mm) | paper (mm) | dense error (mm) "
        "| max / min (mm) | final point (mm) | final error (mm) | peak torque J1, J2, J3 (N mm) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s, per in results["scales"].items():
        for sel, m in per.items():
            paper = PAPER_ERRORS_MM.get(float(s), {}).get(sel)
            paper_txt = f"{paper[0]:.3f} ± {paper[1]:.3f}" if paper else "-"
            w = m["waypoint_error_mm"]
            lines.append(
                f"| {s} | {sel} | {m['steps']} | {m['return']:.1f} | "
                f"{_pm(w)} | {paper_txt} | {_pm(m['dense_error_mm'])} | "
                f"{w['max']:.3f} / {w['min']:.3f} | ({m['final_point_mm'][0]:.3f}, "
                f"{m['final_point_mm'][1]:.3f}) | {m['final_error_mm']:.3f} | "
                + ", ".join(f"{t:.2f}" for t in m["peak_torque_nmm"])
                + " |"
            )
    one = results["scales"].get("1")
    if one:
        lines += [
            "",
            "## Scale 1.0 against the paper's other figures",
            "",
            "| selector | figure | ours | paper |",
            "|---|---|---|---|",
        ]
        for sel in PAPER_FINAL_POINT_MM:
            if sel not in one:
                continue
            m = one[sel]
            (px, py), perr = PAPER_FINAL_POINT_MM[sel]
            pmax, pmin = PAPER_MAX_MIN_MM[sel]
            lines.append(
                f"| {sel} | final point (mm) | ({m['final_point_mm'][0]:.3f}, "
                f"{m['final_point_mm'][1]:.3f}) | ({px}, {py}) |"
            )
            lines.append(f"| {sel} | final-point error (mm) | {m['final_error_mm']:.3f} | {perr} |")
            lines.append(
                f"| {sel} | max / min waypoint error (mm) | {m['waypoint_error_mm']['max']:.3f} "
                f"/ {m['waypoint_error_mm']['min']:.3f} | {pmax} / {pmin} |"
            )
            lines.append(
                f"| {sel} | joint-1 torque at step 1 (N mm) | "
                f"{m['first_step_torque_nmm'][0]:.3f} | {PAPER_PEAK_TORQUE_J1_NMM[sel]} |"
            )
    if results.get("table2"):
        # the paper's column order
        against = ("own",) + tuple(k for k in PAPER_TABLE2_MM[MIXTURES[0]] if k != "own")
        lines += [
            "",
            "## Table 2: mixtures (scale 1.0)",
            "",
            "| input | steps | "
            + " | ".join(f"vs {'its own mix' if a == 'own' else a} | paper" for a in against)
            + " |",
            "|---|---|" + "---|---|" * len(against),
        ]
        for mix, row in results["table2"].items():
            p = PAPER_TABLE2_MM[mix]
            lines.append(
                f"| {mix} | {row['steps']} | "
                + " | ".join(f"{_pm(row[a])} | {p[a][0]} ± {p[a][1]}" for a in against)
                + " |"
            )
    for section in sections:
        lines += ["", section]
    if figures:
        lines += ["", "## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    return "\n".join(lines) + "\n"


def write_results(results: dict, out_dir, title: str, source: str, figures=(), sections=()):
    out_dir = Path(out_dir)
    atomic_write_text(out_dir / "results.json", strict_json(results, indent=2))  # NaN as null
    atomic_write_text(out_dir / "report.md", report_markdown(results, title, source, figures, sections))
    return out_dir / "results.json", out_dir / "report.md"
