"""Seeing the hand: a self-contained meshcat HTML replay, and figures.

The replay follows finger_rl.eval.replay (its meshcat server, frame schedule, grid layout and camera):
the hand URDF's meshes placed by Pinocchio's visual model at each key frame, every digit's
desired path (blue line) and 25 waypoints (dark blue), and its fingertip trace (red) growing as
the 1 s motion loops in real time. Several selectors and scales become a grid of hands. The
hand is turned VIEW_TURN_DEG about its long axis before it faces meshcat's default camera, so
the camera sees the fingers flex and spread at once.
"""

from __future__ import annotations

import html
import json
import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from finger_rl.errors import FingerRLError
from finger_rl.eval import hand_evaluate as he
from finger_rl.eval import replay
from finger_rl.eval.meshcat_server import meshcat_server
from finger_rl.io import atomic_write_text, check_writable_dir
from finger_rl.model import hand as an
from finger_rl.model import hand_urdf
from finger_rl.sim.hand_dynamics import fingertips
from finger_rl.tasks import hand_task as task
from finger_rl.tasks import trajectory as tr

VIEW_TURN_DEG = (
    125.0  # about the hand's y axis: the camera sees the fingers flex and spread, and the thumb cross
)
TRACE_EVERY = 2  # a trace segment every this many key frames
HAND_HALF_DEPTH = 25e-3  # m at scale 1: a bound on the meshes beyond the joints and tips, for the layout


def _turn():
    c, s = math.cos(math.radians(VIEW_TURN_DEG)), math.sin(math.radians(VIEW_TURN_DEG))
    T = np.eye(4)
    T[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
    return T


def _segment(a, b):
    """A meshcat cylinder (axis y) from a to b in 3-D: (transform, length)."""
    d = b - a
    length = float(np.linalg.norm(d))
    y = d / length
    x = np.cross(y, [0.0, 0.0, 1.0]) if abs(y[2]) < 0.9 else np.cross(y, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    T[:3, 3] = (a + b) / 2
    return T, length


class _Kinematics:
    """Pinocchio's model and visual model of one hand's URDF (its own scales)."""

    def __init__(self, hand, work_dir):

        path = hand_urdf.write_urdf(hand, Path(work_dir) / f"hand_{id(hand)}")
        self.model, self.visual = pin.buildModelsFromUrdf(
            str(path), package_dirs=[str(path.parent)], geometry_types=pin.GeometryType.VISUAL
        )
        self.data, self.visual_data = self.model.createData(), pin.GeometryData(self.visual)
        self.perm = np.array([self.model.joints[self.model.getJointId(n)].idx_q for n in an.JOINT_NAMES])

    def placements(self, q_hand):

        q = np.empty(an.NQ)
        q[self.perm] = q_hand
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.visual, self.visual_data)
        return [m.homogeneous.copy() for m in self.visual_data.oMg]


def _frames(ro, steps):
    q = np.vstack([an.REST, ro["q"]])
    tips = np.vstack([fingertips(an.REST, ro["bases"], ro["lengths"])[None], ro["fingertips"]])
    idx = np.minimum(steps, ro["steps"])
    return q[idx], tips[idx]


def build_scene(vis, cells, frames=replay.FRAMES):
    """Draw the hands and their looping animation; returns the scene summary (as finger_rl.eval.replay's)."""
    # a heavy dependency, imported only where it is used
    import meshcat.geometry as g
    from meshcat.animation import Animation

    steps = replay.frame_steps(frames)
    anim = Animation(default_framerate=frames / tr.DURATION)
    turn = _turn()
    drawn, extents = [], []
    with tempfile.TemporaryDirectory(prefix="finger-rl-hand-replay-") as work:
        for c in cells:
            ro = c.rollout
            kin = _Kinematics(ro["hand"], work)
            q, tips = _frames(ro, steps)
            placements = [kin.placements(qi) for qi in q]
            t = np.linspace(0.0, tr.DURATION, 101)
            desired = fingertips(task.desired_joints(ro["selectors"], t)[0], ro["bases"], ro["lengths"])
            waypoints = fingertips(
                task.desired_joints(ro["selectors"], tr.WAYPOINT_STEPS * tr.CONTROL_DT)[0],
                ro["bases"],
                ro["lengths"],
            )
            points = np.vstack(
                [
                    np.array([P[:3, 3] for frame in placements for P in frame]),
                    tips.reshape(-1, 3),
                    desired.reshape(-1, 3),
                ]
            )
            turned = points @ turn[:3, :3].T
            pad = HAND_HALF_DEPTH * ro["hand"].scale
            extents.append((turned[:, :2].min(0) - pad, turned[:, :2].max(0) + pad))
            meshes = [
                (geom.name, geom.meshPath, replay.rgb_int(geom.meshColor))
                for geom in kin.visual.geometryObjects
            ]
            drawn.append((c, placements, tips, desired, waypoints, meshes))
        transforms, distance = replay.layout(cells, extents)
        transforms = [T @ turn for T in transforms]
        for T, (c, placements, tips, desired, waypoints, meshes) in zip(transforms, drawn, strict=True):
            base = vis[f"{replay.ROOT}/{c.name}"]
            base.set_transform(T)
            for name, mesh_path, color in meshes:
                base[f"hand/{name}"].set_object(
                    g.StlMeshGeometry.from_file(mesh_path), g.MeshPhongMaterial(color=color)
                )
            trace_material = g.MeshLambertMaterial(color=replay.TRACE_COLOR)
            segments = []
            for i, d in enumerate(an.DIGITS):
                line = desired[:, i].astype(np.float32).T
                base[f"desired/{d}"].set_object(
                    g.Line(g.PointsGeometry(line), g.LineBasicMaterial(color=replay.PATH_COLOR))
                )
                for j, w in enumerate(waypoints[:, i]):
                    node = base[f"waypoints/{d}/{j:02d}"]
                    node.set_object(
                        g.Sphere(replay.WAYPOINT_RADIUS), g.MeshLambertMaterial(color=replay.WAYPOINT_COLOR)
                    )
                    node.set_transform(_at(w))
                for f in range(TRACE_EVERY, len(steps), TRACE_EVERY):
                    a, b = tips[f - TRACE_EVERY, i], tips[f, i]
                    if np.linalg.norm(b - a) < 1e-6:
                        continue
                    S, length = _segment(a, b)
                    node = base[f"trace/{d}/{f:03d}"]
                    node.set_object(g.Cylinder(length, replay.TRACE_RADIUS), trace_material)
                    node.set_transform(S)
                    node.set_property("visible", False)
                    segments.append((f"trace/{d}/{f:03d}", f))
            for f in range(len(steps)):
                with anim.at_frame(base, f) as frame:
                    for (name, _, _), P in zip(meshes, placements[f], strict=True):
                        frame[f"hand/{name}"].set_transform(P)
            for path, f in segments:
                for at, shown in ((0, False), (f, True), (len(steps) - 1, True)):
                    anim.at_frame(base, at)[path].set_property("visible", "boolean", shown)
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    vis["/Background"].set_property("top_color", [1.0, 1.0, 1.0])
    vis["/Background"].set_property("bottom_color", [0.86, 0.89, 0.93])
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", (distance * replay.CAMERA_LOCAL_DIRECTION).tolist()
    )
    vis.set_animation(anim, play=True, repetitions=math.inf)
    return {
        "frames": len(steps),
        "fps": frames / tr.DURATION,
        "duration_s": tr.DURATION,
        "camera": {
            "fov_deg": replay.CAMERA_FOV_DEG,
            "position": (distance * replay.CAMERA_WORLD_DIRECTION).tolist(),
            "target": [0.0, 0.0, 0.0],
        },
        "cells": [
            {
                "name": c.name,
                "scale": c.rollout["hand"].scale,
                "steps": int(c.rollout["steps"]),
                "failure": bool(c.rollout["failure"]),
                "column": c.column,
                "row": c.row,
                "model_to_world": T.tolist(),
                "bases": c.rollout["bases"].tolist(),
            }
            for c, T in zip(cells, transforms, strict=True)
        ],
    }


def _at(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _legend(cells, title):
    lines = []
    for c in cells:
        m = he.metrics(c.rollout)
        status = "completed" if m["completed"] else f"failed at step {m['steps']}"
        errs = ", ".join(f"{d} {m['digits'][d]['mean_mm']:.2f}" for d in an.DIGITS)
        lines.append(html.escape(f"{c.name}: {status}; mean waypoint error (mm) {errs}"))
    lines.append(
        "blue: desired paths and their 25 waypoints; red: "
        "fingertip traces; the 1 s episode loops in real time"
    )
    style = (
        "position:absolute;left:8px;top:8px;z-index:10;font:11px sans-serif;color:#222;"
        "background:rgba(255,255,255,0.85);padding:4px 8px;border-radius:4px;max-width:45vw"
    )
    return (
        f'<details open id="finger-rl-legend" style="{style}"><summary><b>{html.escape(title)}</b></summary>'
        + "<br>".join(lines)
        + "</details>"
    )


def write_replay(
    policy,
    out_path,
    selectors=("sinusoidal",),
    scales=(1.0,),
    finger_scales=None,
    title="finger_rl hand replay",
    frames=replay.FRAMES,
    server_command=None,
) -> Path:
    """Roll out `policy` for each selector and hand scale (one column per selector, one row per
    scale) and write one self-contained HTML replay, atomically. Returns its path."""
    out_path = Path(out_path)
    if out_path.is_dir():
        raise FingerRLError(f"--out {out_path} is a folder; give the HTML file to write")
    check_writable_dir(out_path.parent)
    cells = []
    for row, s in enumerate(dict.fromkeys(scales)):
        for column, sel in enumerate(selectors):
            label = "per_digit" if isinstance(sel, dict) else tr.selector_name(tr.selector_weights(sel))
            name = re.sub(r"[^A-Za-z0-9_]", "_", f"{label}_scale_{s:g}")
            cells.append(replay.Cell(name, he.rollout(policy, sel, s, finger_scales), column, row))
    with meshcat_server(server_command) as (vis, _):
        summary = build_scene(vis, cells, frames)
        page = vis.static_html()
    summary["title"] = title
    meta = json.dumps(summary).replace("</", "<\\/")
    page = page.replace("<title>MeshCat</title>", f"<title>{html.escape(title)}</title>", 1)
    page = page.replace('<div id="meshcat-pane">', _legend(cells, title) + '\n<div id="meshcat-pane">', 1)
    page = page.replace(
        '<script id="embedded-json"></script>',
        '<script id="embedded-json"></script>\n<script '
        f'id="{replay.META_ID}" type="application/json">{meta}</script>',
        1,
    )
    return atomic_write_text(out_path, page)


def write_figures(
    policy, out_dir, selectors=("sinusoidal", "linear"), scales=(0.9, 1.0, 1.1, 1.25), finger_scales=None
):
    """PNGs: per digit the fingertip path, joint angles and torques at hand scale 1 (desired
    dashed), and the waypoint errors at each of `scales`. Returns the paths written."""
    # a heavy dependency, imported only where it is used
    import matplotlib

    matplotlib.use("Agg")
    # a heavy dependency, imported only where it is used
    import matplotlib.pyplot as plt

    out_dir = check_writable_dir(out_dir)
    ros = {sel: he.rollout(policy, sel, 1.0, finger_scales) for sel in selectors}
    paths = []

    def save(fig, name):
        path = out_dir / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    fig, axes = plt.subplots(1, 5, figsize=(17, 3.6))
    for ax, (i, d) in zip(axes, enumerate(an.DIGITS), strict=True):
        for sel, ro in ros.items():
            frame = an.THUMB_ROTATION if d == "thumb" else np.eye(3)
            t = np.linspace(0, tr.DURATION, 201)
            want = (
                fingertips(task.desired_joints(ro["selectors"], t)[0], ro["bases"], ro["lengths"])[:, i]
                - ro["bases"][i]
            ) @ frame
            got = (ro["fingertips"][:, i] - ro["bases"][i]) @ frame
            (line,) = ax.plot(got[:, 0] * 1e3, got[:, 1] * 1e3, label=f"{sel}")
            ax.plot(want[:, 0] * 1e3, want[:, 1] * 1e3, "--", color=line.get_color(), alpha=0.7)
        ax.set_title(f"{d} fingertip" + (" (its base frame)" if d == "thumb" else ""))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7)
    save(fig, "hand_fingertip_paths.png")

    for key, unit, factor, name in (
        ("q", "rad", 1.0, "hand_joint_angles.png"),
        ("torque", "N mm", 1e3, "hand_joint_torques.png"),
    ):
        fig, axes = plt.subplots(1, 5, figsize=(17, 3.4))
        ro = ros[selectors[0]]
        want = task.desired_joints(ro["selectors"], ro["time"])[0]
        for ax, d in zip(axes, an.DIGITS, strict=True):
            s = an.DOF_SLICES[d]
            for j, joint in zip(range(s.start, s.stop), an.joint_names(d), strict=True):
                (line,) = ax.plot(ro["time"], ro[key][:, j] * factor, label=joint.split("_", 1)[1])
                if key == "q":
                    ax.plot(ro["time"], want[:, j], "--", color=line.get_color(), alpha=0.7)
            ax.set_title(f"{d} ({selectors[0]}, hand scale 1)")
            ax.set_xlabel("t (s)")
            ax.set_ylabel(unit)
            ax.legend(fontsize=7)
        save(fig, name)

    fig, axes = plt.subplots(1, len(selectors), figsize=(6 * len(selectors), 3.6), squeeze=False)
    for ax, sel in zip(axes[0], selectors, strict=True):
        for s in scales:
            e = he.waypoint_errors_mm(he.rollout(policy, sel, s, finger_scales))
            for i, d in enumerate(an.DIGITS):
                ax.plot(tr.WAYPOINT_STEPS[: len(e)] * tr.CONTROL_DT, e[:, i], label=f"{d} s={s:g}", lw=0.9)
        ax.set_title(f"waypoint error, {sel}")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("mm")
    axes[0][0].legend(fontsize=6, ncol=2)
    save(fig, "hand_waypoint_errors.png")
    return paths
