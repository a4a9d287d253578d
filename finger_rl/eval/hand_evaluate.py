"""Deterministic rollouts of the hand and its metrics per digit (SPEC §8's, for each fingertip).

The primary figure, as for the finger, is the error at the 25 waypoint instants (40, ..., 1000 ms)
against each digit's desired fingertip at that instant, in mm.
"""

from __future__ import annotations

import math

import numpy as np

from finger_rl.eval import evaluate as ev
from finger_rl.model import hand as an
from finger_rl.sim.hand_dynamics import fingertips
from finger_rl.tasks import hand_task as task
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.hand_env import HandTrajectoryEnv, HandTrajectoryVectorEnv

# the hand scales of the goal, as the finger's sweep
EVAL_SCALES = (0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.25)
HELD_OUT_SCALES = (0.925, 0.975, 1.025, 1.075, 1.125, 1.175, 1.225)
EVAL_SELECTORS = ("sinusoidal", "linear")


def rollout(
    policy,
    selector="sinusoidal",
    scale=1.0,
    finger_scales=None,
    env: HandTrajectoryEnv | None = None,
    **env_kwargs,
):
    """One noiseless hand episode: per-step arrays (time, q, v, torque, fingertips, rewards) and totals."""
    env = env or HandTrajectoryEnv(selector, scale, finger_scales, **env_kwargs)
    obs, _ = env.reset(options={"selector": selector, "scale": scale, "finger_scales": finger_scales or {}})
    if hasattr(policy, "reset"):
        policy.reset(selector=selector, scale=scale, finger_scales=finger_scales or {})
    rec = {k: [] for k in ("time", "q", "v", "torque", "fingertips", "rewards")}
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        rec["time"].append(info["time"])
        rec["q"].append(obs[11 : 11 + an.NQ])
        rec["v"].append(obs[11 + an.NQ :])
        rec["torque"].append(info["torque"])
        rec["fingertips"].append(info["fingertips"])
        rec["rewards"].append(info["rewards"])
        if terminated or truncated:
            break
    out = {k: np.array(v) for k, v in rec.items()}
    out.update(
        selectors=env.selectors,
        hand=env.hand,
        bases=env.dynamics.bases.copy(),
        lengths=env.dynamics.lengths.copy(),
        steps=len(out["time"]),
        failure=bool(info["failure"]),
        failed_digits=info["failed_digits"].copy(),
        ret=float(out["rewards"].sum()),
    )
    return out


def batched_rollouts(act, hands, selectors, inertia=None):
    """Noiseless episodes of N hands at once through HandTrajectoryVectorEnv: `act(obs (N, 43),
    digit_scales (N, 5))` gives the actions (N, 16). Returns one rollout dict per hand, as
    rollout() does (the same numbers: the batched step equals the single one)."""
    n = len(hands)
    env = HandTrajectoryVectorEnv(
        n,
        selectors=list(selectors),
        scales=[h.scale for h in hands],
        finger_scales=[h.finger_scales for h in hands],
        inertia=inertia,
    )
    obs, _ = env.reset()
    digit_scales = np.array([[h.finger_scales[d] for d in an.DIGITS] for h in hands])
    alive = np.ones(n, bool)
    steps, failed = np.zeros(n, int), np.zeros((n, len(an.DIGITS)), bool)
    rec = {k: [] for k in ("q", "v", "torque", "fingertips", "rewards")}
    for _ in range(tr.EPISODE_STEPS):
        obs, reward, terminated, truncated, info = env.step(
            np.where(alive[:, None], act(obs, digit_scales), 0.0)
        )
        for key, value in (
            ("q", obs[:, 11 : 11 + an.NQ]),
            ("v", obs[:, 11 + an.NQ :]),
            ("torque", info["torque"]),
            ("fingertips", info["fingertips"]),
            ("rewards", info["rewards"]),
        ):
            rec[key].append(value.copy())
        steps += alive
        failed[alive] = info["failed_digits"][alive]
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    arrays = {k: np.array(v) for k, v in rec.items()}
    out = []
    for i, h in enumerate(hands):
        ro = {k: v[: steps[i], i] for k, v in arrays.items()}
        ro.update(
            time=np.arange(1, steps[i] + 1) * tr.CONTROL_DT,
            selectors=env.selectors[i],
            hand=h,
            bases=env.dynamics.bases[i].copy(),
            lengths=env.dynamics.lengths[i].copy(),
            steps=int(steps[i]),
            failure=bool(failed[i].any()),
            failed_digits=failed[i].copy(),
            ret=float(arrays["rewards"][: steps[i], i].sum()),
        )
        out.append(ro)
    return out


def grid_check(act, scales=EVAL_SCALES, selectors=EVAL_SELECTORS, inertia=None) -> dict:
    """Every selector at every hand scale, in one batched run. Returns the rows for table(),
    the number completed, and the worst mean waypoint error (mm) of the long fingers and of the
    thumb over the completed episodes."""
    pairs = [(sel, s) for s in scales for sel in selectors]
    ros = batched_rollouts(act, [an.Hand(s) for _, s in pairs], [sel for sel, _ in pairs], inertia)
    rows = [(sel, s, metrics(ro)) for (sel, s), ro in zip(pairs, ros, strict=True)]
    done = [m for _, _, m in rows if m["completed"]]
    worst_long = max((m["digits"][d]["mean_mm"] for m in done for d in an.LONG_FINGERS), default=math.inf)
    worst_thumb = max((m["digits"]["thumb"]["mean_mm"] for m in done), default=math.inf)
    return {
        "rows": rows,
        "completed": len(done),
        "episodes": len(rows),
        "worst_long_mm": worst_long,
        "worst_thumb_mm": worst_thumb,
    }


def waypoint_errors_mm(ro) -> np.ndarray:
    """(waypoints reached, 5): each digit's fingertip error at the waypoint instants, mm."""
    reached = tr.WAYPOINT_STEPS[tr.WAYPOINT_STEPS <= ro["steps"]]
    desired = fingertips(
        task.desired_joints(ro["selectors"], reached * tr.CONTROL_DT)[0], ro["bases"], ro["lengths"]
    )
    return np.linalg.norm(ro["fingertips"][reached - 1] - desired, axis=-1) * 1e3


def metrics(ro) -> dict:
    """Per digit: mean, std and max waypoint error (mm), the return, whether it completed."""
    e = waypoint_errors_mm(ro)
    completed = ro["steps"] == tr.EPISODE_STEPS and not ro["failure"]
    per = {}
    for i, d in enumerate(an.DIGITS):
        stats = ev.error_stats(e[:, i])
        per[d] = {
            "mean_mm": stats["mean"],
            "std_mm": stats["std"],
            "max_mm": stats["max"],
            "return": float(ro["rewards"][:, i].sum()),
            "failed": bool(ro["failed_digits"][i]),
        }
    return {"steps": ro["steps"], "completed": completed, "return": ro["ret"], "digits": per}


def table(rows) -> str:
    """rows: (selector name, scale, metrics); one line per rollout, each digit's mean waypoint error."""
    head = f"{'selector':<11} {'scale':>5} {'steps':>5} {'return':>8} " + " ".join(
        f"{d + ' mm':>10}" for d in an.DIGITS
    )
    lines = [head]
    for sel, scale, m in rows:
        lines.append(
            f"{sel:<11} {scale:5.3g} {m['steps']:5d} {m['return']:8.1f} "
            + " ".join(f"{m['digits'][d]['mean_mm']:10.3f}" for d in an.DIGITS)
        )
    return "\n".join(lines)
