"""A sweep's tables and plots, from its trial directories (no Ray needed): sweep.csv (one row per
trial, sweep_fields), summary.md (mean ± std over seeds per algorithm and scale, beside the
paper) and the two plots. The per-trial figures are those of the trial's last noiseless
evaluation (as in evaluations.csv and the checkpoint); the columns follow the config's
evaluation selectors. summary.md's ± is the sample std over seeds, while the paper's ± is the
std over the 25 waypoints of its single policy.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from pathlib import Path

import numpy as np

from finger_rl.eval import evaluate as ev
from finger_rl.io import atomic_write_bytes, atomic_write_text
from finger_rl.learn.rundir import EVAL_LOG
from finger_rl.learn.sweep_spec import ERROR_FILE, TRIALS, SweepSpec, Trial, load_spec, trial_status

SWEEP_CSV = "sweep.csv"
SUMMARY = "summary.md"
CURVES_PNG = "learning_curves.png"
SCALE_PNG = "error_vs_scale.png"


def selectors(spec: SweepSpec) -> list[str]:
    return [ev.selector_label(s) for s in spec.config.evaluation_selectors]


def sweep_fields(selectors) -> list[str]:
    """sweep.csv's columns: per trial, and the last evaluation's figures per selector."""
    per = [f"{s}_{fig}" for fig in ("return", "steps") for s in selectors] + [
        f"{s}_waypoint_mm" for s in selectors
    ]
    return (
        [
            "trial",
            "algo",
            "scale",
            "seed",
            "status",
            "stop_reason",
            "env_steps",
            "iterations",
            "wall_s",
            "evaluations",
            "threshold_env_steps",
            "threshold_wall_s",
        ]
        + per
        + ["completed", "best_error_mm", "error"]
    )


def _csv_rows(path, limit=None) -> list[dict]:
    if not Path(path).is_file():
        return []
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return rows if limit is None else rows[:limit]


def _float(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def trial_record(trial: Trial, selectors) -> dict:
    """A trial's sweep.csv row, plus its evaluation rows under '_evaluations' (for the plots)."""
    status, loop, error = trial_status(trial)
    c = trial.config
    row = {k: "" for k in sweep_fields(selectors)}
    row.update(trial=trial.name, algo=c["algo"], scale=c["scale"], seed=c["seed"], status=status, error=error)
    evals = []
    if loop is not None:
        # rows the checkpoint knows
        evals = _csv_rows(Path(trial.dir) / EVAL_LOG, loop.get("log_rows", {}).get(EVAL_LOG))
        last = loop.get("last_eval") or {}
        row.update(
            stop_reason=loop.get("stop_reason", ""),
            env_steps=loop.get("env_steps", 0),
            iterations=loop.get("iteration", 0),
            wall_s=round(loop.get("elapsed_s", 0.0), 3),
            evaluations=len(evals),
            threshold_env_steps=_blank(loop.get("threshold_env_steps")),
            threshold_wall_s=_blank(loop.get("threshold_wall_s")),
            best_error_mm=_blank(loop.get("best_error_mm")),
        )
        if all(s in last for s in selectors):
            for s in selectors:
                row[f"{s}_return"] = last[s]["return"]
                row[f"{s}_steps"] = last[s]["steps"]
                row[f"{s}_waypoint_mm"] = last[s]["waypoint_mm"]
            row["completed"] = all(bool(last[s]["completed"]) for s in selectors)
    row["_evaluations"] = evals
    return row


def _blank(x):
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def mean_std(values) -> tuple[float, float, int]:
    """(mean, sample std, n) over the finite values; std is nan for fewer than two."""
    v = np.array([_float(x) for x in values], float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan, int(v.size)


def _pm(stats, digits=3) -> str:
    m, s, n = stats
    if n == 0:
        return "—"
    if n == 1:
        return f"{m:.{digits}f} (1 seed)"
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def group_stats(rows: list[dict], spec: SweepSpec) -> list[dict]:
    """Per (algo, scale): counts and mean ± std over the finished seeds of the last evaluation."""
    groups = []
    for a in spec.algos:
        for s in spec.scales:
            members = [r for r in rows if r["algo"] == a and float(r["scale"]) == s]
            fin = [r for r in members if r["status"] == "finished"]
            g = {
                "algo": a,
                "scale": s,
                "trials": len(members),
                "finished": len(fin),
                "failed": sum(r["status"] == "failed" for r in members),
                "completed": sum(r["completed"] is True for r in fin),
                "threshold": sum(r["threshold_env_steps"] != "" for r in fin),
                "threshold_env_steps": mean_std(r["threshold_env_steps"] for r in fin),
                "threshold_wall_s": mean_std(r["threshold_wall_s"] for r in fin),
            }
            for sel in selectors(spec):
                g[f"{sel}_waypoint_mm"] = mean_std(r[f"{sel}_waypoint_mm"] for r in fin)
                g[f"{sel}_return"] = mean_std(r[f"{sel}_return"] for r in fin)
            groups.append(g)
    return groups


def summary_markdown(spec: SweepSpec, out, rows: list[dict]) -> str:
    groups, sels = group_stats(rows, spec), selectors(spec)
    counts = {
        k: sum(r["status"] == k for r in rows)
        for k in ("finished", "interrupted", "failed", "pending", "unreadable")
    }
    lines = [
        f"# Sweep {Path(out).name}",
        "",
        f"{spec.describe()}.",
        f"Seeds {', '.join(map(str, spec.seeds))}; scales {', '.join(f'{s:g}' for s in spec.scales)}; "
        f"algorithms {', '.join(spec.algos)}.",
        "",
        "Trials: " + ", ".join(f"{n} {k}" for k, n in counts.items() if n) + ".",
        "",
        "## Waypoint error at the last noiseless evaluation (mm)",
        "",
        "Mean ± sample std over the finished seeds of each trial's mean error at the waypoints it reached "
        "(a seed that reached none is left out). *Complete* counts seeds whose last evaluation ran every "
        "trajectory for all 1000 steps; a mean over incomplete episodes covers only their first waypoints. "
        "The paper's ± is the std over the 25 waypoints of its one policy.",
        "",
        "| algo | scale | finished | complete | " + " | ".join(f"{s} | paper {s}" for s in sels) + " |",
        "|---|---:|---:|---:|" + "---:|---:|" * len(sels),
    ]
    for g in groups:
        paper = ev.PAPER_ERRORS_MM.get(g["scale"], {})
        cells = [
            g["algo"],
            f"{g['scale']:g}",
            f"{g['finished']}/{g['trials']}",
            f"{g['completed']}/{g['finished']}",
        ]
        for sel in sels:
            cells.append(_pm(g[f"{sel}_waypoint_mm"]))
            cells.append(f"{paper[sel][0]:.3f} ± {paper[sel][1]:.3f}" if sel in paper else "—")
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Learning",
        "",
        "Returns of the last noiseless evaluation, and when "
        "every noiseless episode first passed the threshold "
        "(mean ± std over the seeds that reached it).",
        "",
        "| algo | scale | "
        + " | ".join(f"{s} return" for s in sels)
        + " | threshold reached | env steps to threshold | training s to threshold |",
        "|---|---:|" + "---:|" * len(sels) + "---:|---:|---:|",
    ]
    for g in groups:
        lines.append(
            f"| {g['algo']} | {g['scale']:g} | " + " | ".join(_pm(g[f"{s}_return"], 1) for s in sels) + " | "
            f"{g['threshold']}/{g['finished']} | "
            f"{_pm(g['threshold_env_steps'], 0)} | {_pm(g['threshold_wall_s'], 1)} |"
        )
    bad = [r for r in rows if r["status"] in ("failed", "unreadable")]
    if bad:
        lines += ["", "## Failed trials", ""]
        lines += [
            f"- `{r['trial']}`: {r['error'] or r['status']} (`{TRIALS}/{r['trial']}/{ERROR_FILE}`)"
            for r in bad
        ]
    others = [r for r in rows if r["status"] in ("interrupted", "pending")]
    if others:
        lines += [
            "",
            f"{len(others)} trial(s) not finished: "
            f"{', '.join(r['trial'] for r in others)}; re-run the sweep to finish them.",
        ]
    lines += ["", f"Per trial: `{SWEEP_CSV}`. Plots: `{CURVES_PNG}`, `{SCALE_PNG}`.", ""]
    return "\n".join(lines)


def _curve(evals, key, grid):
    """A trial's evaluation series held from each evaluation to the next, on `grid` (nan before its first)."""
    x = np.array([_float(e["env_steps"]) for e in evals])
    y = np.array([_float(e[key]) for e in evals])
    idx = np.searchsorted(x, grid, side="right") - 1
    return np.where(idx >= 0, y[np.clip(idx, 0, None)], np.nan)


def curve_bands(rows, spec, key):
    """Per (algo, scale): (label, grid, mean, std) over the non-failed seeds' evaluations."""
    bands = []
    for a in spec.algos:
        for s in spec.scales:
            members = [
                r
                for r in rows
                if r["algo"] == a and float(r["scale"]) == s and r["status"] != "failed" and r["_evaluations"]
            ]
            if not members:
                continue
            grid = np.unique(
                np.concatenate([[_float(e["env_steps"]) for e in r["_evaluations"]] for r in members])
            )
            ys = np.array([_curve(r["_evaluations"], key, grid) for r in members])
            with warnings.catch_warnings():  # grid points where fewer than two seeds have a value
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(ys, axis=0)
                std = np.nanstd(ys, axis=0, ddof=1) if len(members) > 1 else np.zeros_like(mean)
            bands.append((f"{a}, scale {s:g} ({len(members)} seeds)", grid, mean, np.nan_to_num(std)))
    return bands


def _png(fig, path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())


def plot_learning_curves(rows, spec, path) -> Path:
    # a heavy dependency, imported only where it is used
    import matplotlib

    matplotlib.use("Agg", force=False)
    # a heavy dependency, imported only where it is used
    from matplotlib.figure import Figure

    sels = selectors(spec)
    fig = Figure(figsize=(5 * len(sels), 7), dpi=110, layout="constrained")
    fig.suptitle("Noiseless evaluations during training: mean over seeds, band ± 1 std")
    axes = fig.subplots(2, len(sels), squeeze=False)
    for j, sel in enumerate(sels):
        for i, (key, ylabel) in enumerate(
            ((f"{sel}_return", "return"), (f"{sel}_waypoint_mm", "waypoint error (mm)"))
        ):
            ax = axes[i, j]
            for k, (label, x, m, s) in enumerate(curve_bands(rows, spec, key)):
                ax.step(x, m, where="post", color=f"C{k}", label=label)
                ax.fill_between(x, m - s, m + s, step="post", color=f"C{k}", alpha=0.2, linewidth=0)
            ax.set_title(f"{sel}: {ylabel}", fontsize=10)
            ax.set_xlabel("env steps")
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
    return _png(fig, path)


def plot_error_vs_scale(rows, spec, path) -> Path:
    # a heavy dependency, imported only where it is used
    import matplotlib

    matplotlib.use("Agg", force=False)
    # a heavy dependency, imported only where it is used
    from matplotlib.figure import Figure

    sels = selectors(spec)
    fig = Figure(figsize=(5 * len(sels), 4), dpi=110, layout="constrained")
    fig.suptitle("Waypoint error at the last evaluation against finger scale (mean ± std over seeds)")
    axes = fig.subplots(1, len(sels), squeeze=False)[0]
    groups = group_stats(rows, spec)
    for ax, sel in zip(axes, sels, strict=True):
        for k, a in enumerate(spec.algos):
            gs = [g for g in groups if g["algo"] == a and g[f"{sel}_waypoint_mm"][2] > 0]
            fin = [r for r in rows if r["algo"] == a and r["status"] == "finished"]
            ax.plot(
                [float(r["scale"]) for r in fin],
                [_float(r[f"{sel}_waypoint_mm"]) for r in fin],
                "o",
                color=f"C{k}",
                alpha=0.35,
                markersize=4,
            )
            if gs:
                ax.errorbar(
                    [g["scale"] for g in gs],
                    [g[f"{sel}_waypoint_mm"][0] for g in gs],
                    yerr=[np.nan_to_num(g[f"{sel}_waypoint_mm"][1]) for g in gs],
                    color=f"C{k}",
                    marker="s",
                    capsize=3,
                    label=a,
                )
        # the paper's trajectories only
        paper = sorted((s, p[sel]) for s, p in ev.PAPER_ERRORS_MM.items() if sel in p)
        if paper:
            ax.errorbar(
                [s for s, _ in paper],
                [m for _, (m, _) in paper],
                yerr=[d for _, (_, d) in paper],
                color="k",
                marker="D",
                linestyle="--",
                capsize=3,
                alpha=0.6,
                label="paper (± over waypoints)",
            )
        ax.set_title(sel, fontsize=10)
        ax.set_xlabel("finger scale")
        ax.set_ylabel("waypoint error (mm)")
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # nothing finished and no paper curve: no legend
            ax.legend(fontsize=7)
    return _png(fig, path)


def aggregate(out) -> tuple[list[dict], list[Path]]:
    """Read every trial directory of the sweep in `out` and write sweep.csv, summary.md and the
    plots. Returns the sweep.csv rows (each with its '_evaluations') and the paths written."""
    out = Path(out)
    spec = load_spec(out)
    rows = [trial_record(t, selectors(spec)) for t in spec.trials(out)]
    buf = io.StringIO()
    writer = csv.DictWriter(
        buf, fieldnames=sweep_fields(selectors(spec)), extrasaction="ignore", lineterminator="\n"
    )
    writer.writeheader()
    writer.writerows(rows)
    paths = [
        atomic_write_text(out / SWEEP_CSV, buf.getvalue()),
        atomic_write_text(out / SUMMARY, summary_markdown(spec, out, rows)),
        plot_learning_curves(rows, spec, out / CURVES_PNG),
        plot_error_vs_scale(rows, spec, out / SCALE_PNG),
    ]
    return rows, paths


def report(outcome) -> str:
    """The sweep's last lines on the terminal: counts, failures, files written."""
    counts = {}
    for r in outcome.rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    lines = [f"{len(outcome.rows)} trials: " + ", ".join(f"{n} {k}" for k, n in counts.items())]
    for r in outcome.failed:
        lines.append(f"  failed {r['trial']}: {r['error']}")
    if outcome.interrupted:
        lines.append("interrupted: re-run the same command to resume")
    lines += [f"wrote {p}" for p in outcome.paths]
    return "\n".join(lines)
