"""The paper's figures (Rubio et al. 2025, Figs. 2-10) from deterministic rollouts, as PNGs.

    paths = write_figures(policy, "runs/fast-s0")    # fig02_fingertip_paths.png, ...

Data and drawing are apart: `figure_data(rollouts)` turns rollouts into plain series in the
figure units (mm, N mm, rad, rad/s, s) with the desired curve beside each achieved one, and
`draw(figure)` only draws what it is handed. Tests check the series against the rollouts.

| file                       | paper   | what                                                              |
|----------------------------|---------|-------------------------------------------------------------------|
| fig02_fingertip_paths.png  | Fig. 2  | fingertip path vs the 25 desired points, sinusoidal, linear       |
| fig03_joint_torques.png    | Fig. 3  | joint torques (N mm) vs inverse dynamics on the desired path      |
| fig04_joint_angles.png     | Fig. 4  | relative joint angles (rad) vs the desired angles                 |
| fig05_joint_velocities.png | Fig. 5  | joint velocities (rad/s) vs the desired velocities                |
| fig06_mixture_M2575.png    | Fig. 6  | mixture 25/75: path vs its own, linear, sinusoidal points; angles |
| fig07_mixture_M5050.png    | Fig. 7  | mixture 50/50, the same                                           |
| fig08_mixture_M7525.png    | Fig. 8  | mixture 75/25, the same                                           |
| fig09_fingertip_xy.png     | Fig. 9  | fingertip x and y (mm) over time vs desired                       |
| fig10_torque_j1_scales.png | Fig. 10 | joint-1 torque at scales 0.9, 1.1, 1.25 vs inverse dynamics       |

Figs. 2-9 are at scale 1. A desired path sets no torque by itself; the dashed "desired" torque
is what an exact tracker of it needs, tau_d = RNEA(theta_d, theta_dot_d, theta_ddot_d) on the
finger at that scale, drawn for reference.

Reproduce them all with `finger-rl figures RUN_DIR|CHECKPOINT|--pretrained|--controller
computed-torque [--scale 0.9 1.1 1.25] [--out DIR]` (PNGs into the run directory by default).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from finger_rl.eval import evaluate as ev
from finger_rl.eval.evaluate import MIXTURES, PAPER_SELECTORS, selector_label
from finger_rl.io import atomic_write_bytes, check_writable_dir
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.tasks import trajectory as tr

M_TO_MM = 1e3
NM_TO_NMM = 1e3
JOINTS = ("joint 1 (MCP)", "joint 2 (PIP)", "joint 3 (DIP)")
FIG10_SCALES = (0.9, 1.1, 1.25)
DESIRED_SAMPLES = 1001  # the continuous desired curves, every 1 ms from 0 to 1 s
DPI = 120


@dataclass
class Series:
    """One curve: kind is 'achieved' (a line), 'desired' (dashed), or 'waypoints' (markers)."""

    label: str
    x: np.ndarray
    y: np.ndarray
    kind: str = "achieved"
    group: str = ""  # series of one group share a colour (default: each its own)


@dataclass
class Panel:
    title: str
    xlabel: str
    ylabel: str
    series: list = field(default_factory=list)
    equal_aspect: bool = False  # fingertip planes: mm on both axes
    legend_loc: str = "upper right"  # fixed where the curves leave room ("best" is slow on 1000-point lines)


@dataclass
class FigureData:
    name: str  # the PNG's stem
    title: str
    panels: list
    columns: int = 2


def figure_selectors(policy) -> tuple:
    """The trajectories Figs. 2-5, 9 and 10 show: those the policy trained on (its config's
    selectors), else the paper's two."""
    config = getattr(policy, "config", None) or {}
    return tuple(selector_label(s) for s in config.get("selectors", PAPER_SELECTORS))


def rollouts_for_figures(policy, scales=FIG10_SCALES, selectors=None) -> dict:
    """The rollouts the figures need, keyed (selector name, scale): each of `selectors`
    (figure_selectors by default) at scale 1 and at `scales`, the mixtures at scale 1."""

    pure = figure_selectors(policy) if selectors is None else tuple(selectors)
    keys = [(s, 1.0) for s in pure + MIXTURES] + [(s, float(k)) for k in scales for s in pure]
    keys = list(dict.fromkeys(keys))
    return dict(zip(keys, ev.rollouts(policy, keys), strict=True))  # all at once, one policy call per step


def _desired_torque_nmm(selector, scale, t):
    """RNEA along the desired path at time(s) t, N mm, shape (len(t), 3)."""
    dyn = dy.FingerDynamics(fg.paper_finger(scale))
    q, v, a = tr.desired_joints(selector, t)
    return np.array([dyn.rnea(qi, vi, ai) for qi, vi, ai in zip(q, v, a, strict=True)]) * NM_TO_NMM


def _time(ro):
    return np.asarray(ro["time"], float)


def _desired_t():
    return np.linspace(0.0, tr.DURATION, DESIRED_SAMPLES)


def _path_panel(ro, selector, title, against=()):
    """Fingertip plane: the achieved path, the desired path and its 25 points; `against` adds
    the waypoints of other selectors (the mixtures are compared with the pure paths)."""
    tip = ro["fingertip"] * M_TO_MM
    desired = tr.desired_fingertip(selector, _desired_t(), ro["lengths"]) * M_TO_MM
    points = tr.waypoints(selector, ro["lengths"]) * M_TO_MM
    series = [
        Series(f"desired path ({selector})", desired[:, 0], desired[:, 1], "desired", "desired"),
        Series(f"desired points ({selector})", points[:, 0], points[:, 1], "waypoints", "desired"),
    ]
    for other in against:
        p = tr.waypoints(other, ro["lengths"]) * M_TO_MM
        series.append(Series(f"{other} points", p[:, 0], p[:, 1], "waypoints"))
    series.append(Series("fingertip", tip[:, 0], tip[:, 1], "achieved"))
    return Panel(title, "x (mm)", "y (mm)", series, equal_aspect=True, legend_loc="best")


def _joint_panels(ro, selector, which, unit, label):
    """One panel per joint: the achieved angle (which=0) or velocity (1) against the desired."""
    t, td = _time(ro), _desired_t()
    desired = tr.desired_joints(selector, td)[which]
    achieved = ro["q" if which == 0 else "v"]
    loc = "lower right" if which == 0 else "lower left"  # the angles rise; the velocities start high
    return [
        Panel(
            f"{selector}: {JOINTS[j]}",
            "time (s)",
            f"{label} ({unit})",
            [
                Series("desired", td, desired[:, j], "desired"),
                Series("achieved", t, achieved[:, j], "achieved"),
            ],
            legend_loc=loc,
        )
        for j in range(3)
    ]


def _torque_panels(ro, selector):
    t, td = _time(ro), _desired_t()
    desired = _desired_torque_nmm(selector, ro["scale"], td)
    return [
        Panel(
            f"{selector}: {JOINTS[j]}",
            "time (s)",
            "torque (N mm)",
            [
                Series("inverse dynamics on the desired path", td, desired[:, j], "desired"),
                Series("achieved", t, ro["torque"][:, j] * NM_TO_NMM, "achieved"),
            ],
        )
        for j in range(3)
    ]


def figure_data(rollouts, selectors=None) -> list:
    """The series of Figs. 2-10 from rollouts keyed (selector name, scale), as
    rollouts_for_figures() gives them; `selectors` are the paths of Figs. 2-5, 9 and 10 (by
    default every non-mixture selector of the rollouts). Figures whose rollouts are missing
    are left out."""
    figs = []
    if selectors is None:
        selectors = tuple(dict.fromkeys(s for s, _ in rollouts if s not in MIXTURES))
    one = {s: rollouts[(s, 1.0)] for s in tuple(selectors) + MIXTURES if (s, 1.0) in rollouts}
    pure = [s for s in selectors if s in one]
    if pure:
        figs.append(
            FigureData(
                "fig02_fingertip_paths",
                "Fig. 2: fingertip paths against the desired points (scale 1)",
                [_path_panel(one[s], s, s) for s in pure],
            )
        )
        figs.append(
            FigureData(
                "fig03_joint_torques",
                "Fig. 3: joint torques (scale 1)",
                [p for s in pure for p in _torque_panels(one[s], s)],
                columns=3,
            )
        )
        figs.append(
            FigureData(
                "fig04_joint_angles",
                "Fig. 4: relative joint angles (scale 1)",
                [p for s in pure for p in _joint_panels(one[s], s, 0, "rad", "angle")],
                columns=3,
            )
        )
        figs.append(
            FigureData(
                "fig05_joint_velocities",
                "Fig. 5: joint velocities (scale 1)",
                [p for s in pure for p in _joint_panels(one[s], s, 1, "rad/s", "velocity")],
                columns=3,
            )
        )
    for number, mix in zip((6, 7, 8), MIXTURES, strict=True):
        if mix not in one:
            continue
        ro = one[mix]
        ws, wl = tr.selector_weights(mix)
        panels = [_path_panel(ro, mix, f"{mix} (w_s {ws:g}, w_l {wl:g}): fingertip", against=PAPER_SELECTORS)]
        panels += _joint_panels(ro, mix, 0, "rad", "angle")
        figs.append(
            FigureData(f"fig{number:02d}_mixture_{mix}", f"Fig. {number}: mixture {mix} (scale 1)", panels)
        )
    if pure:
        panels = []
        for s in pure:
            ro, td = one[s], _desired_t()
            desired = tr.desired_fingertip(s, td, ro["lengths"]) * M_TO_MM
            tip = ro["fingertip"] * M_TO_MM
            for axis, name in enumerate("xy"):
                panels.append(
                    Panel(
                        f"{s}: fingertip {name}",
                        "time (s)",
                        f"{name} (mm)",
                        [
                            Series("desired", td, desired[:, axis], "desired"),
                            Series("achieved", _time(ro), tip[:, axis], "achieved"),
                        ],
                        legend_loc="best" if name == "x" else "upper right",
                    )
                )
        figs.append(FigureData("fig09_fingertip_xy", "Fig. 9: fingertip x and y over time (scale 1)", panels))
    scales = sorted({k for (s, k) in rollouts if s in pure and k != 1.0})
    if scales:
        panels = []
        for s in pure:
            series = []
            for k in scales:
                if (s, k) not in rollouts:
                    continue
                ro, td = rollouts[(s, k)], _desired_t()
                series.append(
                    Series(
                        f"scale {k:g}, inverse dynamics",
                        td,
                        _desired_torque_nmm(s, k, td)[:, 0],
                        "desired",
                        f"{k:g}",
                    )
                )
                series.append(
                    Series(f"scale {k:g}", _time(ro), ro["torque"][:, 0] * NM_TO_NMM, "achieved", f"{k:g}")
                )
            if series:
                panels.append(Panel(f"{s}: joint 1 (MCP)", "time (s)", "torque (N mm)", series))
        figs.append(
            FigureData(
                "fig10_torque_j1_scales",
                "Fig. 10: joint-1 torque at scales " + ", ".join(f"{k:g}" for k in scales),
                panels,
            )
        )
    return figs


_STYLE = {
    "achieved": dict(linestyle="-", linewidth=1.8, zorder=2),
    "desired": dict(linestyle="--", linewidth=1.1, zorder=3),  # on top, visible where tracking is close
    "waypoints": dict(linestyle="none", marker="o", markersize=3.5, zorder=4),
}


def draw(figure: FigureData):
    """A matplotlib Figure of exactly the series handed in (one Line2D per series, in order)."""
    from matplotlib.figure import Figure  # no pyplot: no backend or global state to touch

    n = len(figure.panels)
    cols = min(figure.columns, n)
    rows = -(-n // cols)
    fig = Figure(figsize=(4.6 * cols, 3.6 * rows), dpi=DPI, layout="constrained")
    fig.suptitle(figure.title)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, panel in zip(axes, figure.panels, strict=False):  # the grid's spare axes are hidden below
        colors = {}
        for s in panel.series:
            color = colors.setdefault(s.group or s.label, f"C{len(colors)}")
            ax.plot(s.x, s.y, label=s.label, color=color, **_STYLE[s.kind])
        ax.set_title(panel.title, fontsize=10)
        ax.set_xlabel(panel.xlabel)
        ax.set_ylabel(panel.ylabel)
        ax.grid(True, alpha=0.3)
        if panel.equal_aspect:
            ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc=panel.legend_loc)
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig


def write_png(figure: FigureData, out_dir) -> Path:
    buf = io.BytesIO()
    draw(figure).savefig(buf, format="png")
    return atomic_write_bytes(Path(out_dir) / f"{figure.name}.png", buf.getvalue())


def write_figures(policy, out_dir, scales=FIG10_SCALES, rollouts=None) -> list:
    """Roll out `policy` (or take `rollouts`, as rollouts_for_figures() gives them) and write
    the PNGs of Figs. 2-10 into out_dir. Returns their paths, in figure order."""
    out_dir = check_writable_dir(out_dir)
    rollouts = rollouts_for_figures(policy, scales) if rollouts is None else rollouts
    return [write_png(f, out_dir) for f in figure_data(rollouts)]
