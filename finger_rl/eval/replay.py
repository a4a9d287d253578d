"""Meshcat replays of rollouts, exported headlessly as one self-contained HTML file.

    path = write_replay(policy, "replay.html", selectors=("sinusoidal", "linear"), scales=(1.0,))

The file holds meshcat's inlined JavaScript and the scene; it needs no network and opens from
disk in any browser. The scene, per finger:

- the three phalanges, the frustum meshes of the finger's URDF at its scale, loaded through
  Pinocchio's visual model and placed by its forward kinematics at each frame;
- the 25 desired waypoints (dark blue spheres) and the continuous desired path (blue line);
- the fingertip trace (red), which grows as the motion plays and restarts with each loop.

The model's x-y plane (the plane of motion, y up against gravity) is turned to face meshcat's
default camera, which looks at the origin from the direction (3, 0, 1) of meshcat's Z-up world.
The camera stays on that ray and is only moved closer, so the fingers fill the view.

The animation is the 1 s episode in real time, looping: FRAMES key frames (one every 10 ms,
plus the start pose at t = 0), between which three.js interpolates. An episode that fails
early holds its last pose to the end of the second, so every finger shares one clock.

Several selectors and scales: side-by-side fingers in one scene, a grid with one column per
selector and one row per scale (first row on top), all playing on the same clock. A legend in
the page names the grid and each finger's outcome. The file also carries a JSON summary of
the scene (frames, camera, each finger's model-to-world transform), which replay_metadata()
reads back.

The meshcat server the export draws into is started and ended by finger_rl/eval/meshcat_server.py.
Rollouts are keyed by each selector's label (evaluate.selector_label: its name, or its weights'
name), never parsed back from it.
"""

from __future__ import annotations

import html
import json
import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from finger_rl.errors import FingerRLError
from finger_rl.eval import evaluate as ev
from finger_rl.eval.evaluate import selector_label
from finger_rl.eval.meshcat_server import meshcat_server
from finger_rl.io import atomic_write_text, check_writable_dir
from finger_rl.model import finger as fg
from finger_rl.model import urdf
from finger_rl.tasks import trajectory as tr

FRAMES = 100  # animation key frames over the 1 s episode, one every 10 ms (plus the start pose)

# Meshcat's default camera (viewer/src/index.js create_camera): a 75 deg vertical field of view,
# at (3, 1, 0) in its "rotated" frame, which is Rx(pi/2) of meshcat's Z-up world: (3, 0, 1).
CAMERA_FOV_DEG = 75.0
CAMERA_LOCAL_DIRECTION = np.array([3.0, 1.0, 0.0]) / math.sqrt(10.0)
CAMERA_WORLD_DIRECTION = np.array([3.0, 0.0, 1.0]) / math.sqrt(10.0)
ASSUMED_ASPECT = 1.0  # the view is fitted for a square window; wider windows show more
VIEW_MARGIN = 1.15  # room around the fitted scene

# Model -> meshcat world: model x (horizontal) to the camera's right (+y), model y (up) to the
# camera's up, model z (out of the page) toward the camera.
VIEW_ROTATION = np.column_stack(
    [
        [0.0, 1.0, 0.0],
        np.array([-1.0, 0.0, 3.0]) / math.sqrt(10.0),
        CAMERA_WORLD_DIRECTION,
    ]
)

PATH_COLOR = 0x1F77B4  # desired path, blue
WAYPOINT_COLOR = 0x0B3D91  # desired waypoints, dark blue
TRACE_COLOR = 0xD62728  # fingertip trace, red
WAYPOINT_RADIUS = 1.6e-3  # m
TRACE_RADIUS = 0.6e-3  # m
MESH_HALF_WIDTH = 12e-3  # m at scale 1, a bound on the phalanges' in-plane semi-axes, for the layout
CELL_GAP = 20e-3  # m between grid cells
ROOT = "finger_rl"
META_ID = "finger-rl-replay"


# -- the scene ------------------------------------------------------------------------------


def frame_steps(frames=FRAMES) -> np.ndarray:
    """The env steps shown as key frames: 0 (the start pose), then every 1000/frames steps."""
    if tr.EPISODE_STEPS % frames:
        raise ValueError(f"frames must divide {tr.EPISODE_STEPS}, got {frames}")
    return np.arange(0, tr.EPISODE_STEPS + 1, tr.EPISODE_STEPS // frames)


def joint_frames(ro, steps) -> np.ndarray:
    """Joint angles at the given steps; step 0 is rest (the env's start), and an episode that
    ended early holds its last pose."""
    q = np.vstack([fg.REST, ro["q"]])
    return q[np.minimum(steps, ro["steps"])]


@dataclass
class Cell:
    """One finger of the grid: its rollout and where it sits."""

    name: str
    rollout: dict
    column: int
    row: int


def _cell_name(label, scale):
    name = f"{label}_scale_{scale:g}"
    return re.sub(r"[^A-Za-z0-9_]", "_", name)


class _Kinematics:
    """Pinocchio's model and visual model of the finger's URDF at one scale."""

    def __init__(self, scale, work_dir):

        path = urdf.write_urdf(fg.paper_finger(scale), Path(work_dir) / f"scale_{scale:g}")
        self.model, self.visual = pin.buildModelsFromUrdf(
            str(path), package_dirs=[str(path.parent)], geometry_types=pin.GeometryType.VISUAL
        )
        self.data, self.visual_data = self.model.createData(), pin.GeometryData(self.visual)

    def placements(self, q):
        """Each visual geometry's 4x4 placement in the model (base) frame."""

        pin.forwardKinematics(self.model, self.data, np.asarray(q, float))
        pin.updateGeometryPlacements(self.model, self.data, self.visual, self.visual_data)
        return [m.homogeneous.copy() for m in self.visual_data.oMg]


def rgb_int(rgba):
    """A meshcat colour (0xRRGGBB) from an RGBA in [0, 1]."""
    r, g, b = (int(round(float(c) * 255)) for c in rgba[:3])
    return (r << 16) | (g << 8) | b


def _segment_transform(a, b):
    """A meshcat cylinder (its axis is y) from a to b, in the model plane."""
    d = b - a
    length = float(np.hypot(d[0], d[1]))
    ux, uy = d[0] / length, d[1] / length
    T = np.eye(4)
    T[:3, :3] = np.array([[uy, ux, 0.0], [-ux, uy, 0.0], [0.0, 0.0, 1.0]])
    T[:2, 3] = (a + b) / 2
    return T, length


def _bbox(points):
    p = np.asarray(points, float).reshape(-1, 2)
    return p.min(axis=0), p.max(axis=0)


def layout(cells, extents):
    """World transforms of the cells and the camera distance.

    extents: per cell the (lo, hi) model-plane corners (m) of all it draws. Returns
    (transforms, distance): each cell's 4x4 model->world transform, and the camera distance
    from the origin along meshcat's default camera ray that fits the grid."""
    size = np.max([hi - lo for lo, hi in extents], axis=0) + CELL_GAP
    ncols = max(c.column for c in cells) + 1
    nrows = max(c.row for c in cells) + 1
    transforms = []
    for c, (lo, hi) in zip(cells, extents, strict=True):
        grid = np.array([(c.column - (ncols - 1) / 2) * size[0], -(c.row - (nrows - 1) / 2) * size[1]])
        T = np.eye(4)
        T[:3, :3] = VIEW_ROTATION
        T[:3, 3] = VIEW_ROTATION @ np.r_[grid - (lo + hi) / 2, 0.0]
        transforms.append(T)
    width, height = ncols * size[0], nrows * size[1]
    half = max(height / 2, width / (2 * ASSUMED_ASPECT))
    distance = VIEW_MARGIN * half / math.tan(math.radians(CAMERA_FOV_DEG) / 2)
    return transforms, distance


def build_scene(vis, cells, frames=FRAMES):
    """Draw the cells into the visualizer and set their looping animation. Returns a summary
    dict (frame count, camera distance, cell transforms) for tests and reports."""
    # a heavy dependency, imported only where it is used
    import meshcat.geometry as g
    from meshcat.animation import Animation

    steps = frame_steps(frames)
    fps = frames / tr.DURATION  # key frame i is at i / fps seconds: real time
    anim = Animation(default_framerate=fps)
    extents, per_cell = [], []
    with tempfile.TemporaryDirectory(prefix="finger-rl-replay-") as work:
        kin = {}
        for c in cells:
            ro = c.rollout
            scale = ro["scale"]
            if scale not in kin:
                kin[scale] = _Kinematics(scale, work)
            k = kin[scale]
            q = joint_frames(ro, steps)
            placements = [k.placements(qi) for qi in q]
            tip = np.vstack([fg.fingertip(fg.REST, ro["lengths"]), ro["fingertip"]])[
                np.minimum(steps, ro["steps"])
            ]
            desired = tr.desired_fingertip(ro["selector"], np.linspace(0.0, tr.DURATION, 201), ro["lengths"])
            waypoints = tr.waypoints(ro["selector"], ro["lengths"])
            joints = np.array([[P[:2, 3] for P in frame] for frame in placements]).reshape(-1, 2)
            lo, hi = _bbox(np.vstack([joints, tip, desired, waypoints]))
            pad = MESH_HALF_WIDTH * scale
            extents.append((lo - pad, hi + pad))
            meshes = [
                (geom.name, geom.meshPath, rgb_int(geom.meshColor)) for geom in k.visual.geometryObjects
            ]
            per_cell.append((c, placements, tip, desired, waypoints, meshes))
        transforms, distance = layout(cells, extents)

        for T, (c, placements, tip, desired, waypoints, meshes) in zip(transforms, per_cell, strict=True):
            base = vis[f"{ROOT}/{c.name}"]
            base.set_transform(T)
            for name, mesh_path, color in meshes:
                base[f"finger/{name}"].set_object(
                    g.StlMeshGeometry.from_file(mesh_path), g.MeshPhongMaterial(color=color)
                )
            path = np.c_[desired, np.zeros(len(desired))].astype(np.float32).T
            base["desired_path"].set_object(
                g.Line(g.PointsGeometry(path), g.LineBasicMaterial(color=PATH_COLOR))
            )
            for j, w in enumerate(waypoints):
                node = base[f"waypoints/{j:02d}"]
                node.set_object(g.Sphere(WAYPOINT_RADIUS), g.MeshLambertMaterial(color=WAYPOINT_COLOR))
                node.set_transform(_translation(w))
            trace_material = g.MeshLambertMaterial(color=TRACE_COLOR)
            segments = []
            for i in range(1, len(steps)):
                if np.hypot(*(tip[i] - tip[i - 1])) < 1e-6:
                    continue  # no motion (or the held pose after an early end)
                S, length = _segment_transform(tip[i - 1], tip[i])
                node = base[f"trace/{i:03d}"]
                node.set_object(g.Cylinder(length, TRACE_RADIUS), trace_material)
                node.set_transform(S)
                node.set_property("visible", False)
                segments.append(i)
            # the animation: link placements per frame, trace segments appearing at their frame
            for i in range(len(steps)):
                with anim.at_frame(base, i) as frame:
                    for (name, _, _), P in zip(meshes, placements[i], strict=True):
                        frame[f"finger/{name}"].set_transform(P)
            for i in segments:
                for f, shown in ((0, False), (i, True), (len(steps) - 1, True)):
                    anim.at_frame(base, f)[f"trace/{i:03d}"].set_property("visible", "boolean", shown)

    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    vis["/Background"].set_property("top_color", [1.0, 1.0, 1.0])
    vis["/Background"].set_property("bottom_color", [0.86, 0.89, 0.93])
    vis["/Cameras/default/rotated/<object>"].set_property(
        "position", (distance * CAMERA_LOCAL_DIRECTION).tolist()
    )
    vis.set_animation(anim, play=True, repetitions=math.inf)  # LoopRepeat, forever
    return {
        "frames": len(steps),
        "fps": fps,
        "duration_s": tr.DURATION,
        "camera": {
            "fov_deg": CAMERA_FOV_DEG,
            "position": (distance * CAMERA_WORLD_DIRECTION).tolist(),
            "target": [0.0, 0.0, 0.0],
        },
        "cells": [
            {
                "name": c.name,
                "selector": tr.selector_name(c.rollout["selector"]),
                "weights": [float(w) for w in c.rollout["selector"]],
                "scale": c.rollout["scale"],
                "steps": int(c.rollout["steps"]),
                "failure": bool(c.rollout["failure"]),
                "column": c.column,
                "row": c.row,
                "model_to_world": T.tolist(),
            }
            for c, T in zip(cells, transforms, strict=True)
        ],
    }


def _translation(p):
    T = np.eye(4)
    T[:2, 3] = p
    return T


def _legend(cells, labels, scales, title):
    sel_names = list(labels)
    lines = []
    if len(cells) > 1:
        lines.append(
            "columns: "
            + html.escape(" | ".join(sel_names))
            + "; rows (top down): scale "
            + html.escape(" | ".join(f"{s:g}" for s in scales))
        )

    for c in cells:
        ro = c.rollout
        e = ev.waypoint_errors_mm(ro)
        status = (
            "completed"
            if ro["steps"] == tr.EPISODE_STEPS and not ro["failure"]
            else f"failed at step {ro['steps']}"
        )
        err = f"waypoint error {e.mean():.2f} ± {e.std():.2f} mm" if e.size else "no waypoint reached"
        lines.append(
            html.escape(f"{tr.selector_name(ro['selector'])}, scale {ro['scale']:g}: {status}, {err}")
        )
    lines.append(
        "blue: desired path and its 25 waypoints; red: fingertip trace; the 1 s episode loops in real time"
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


# the keyword server_command (here and in write_replay) is public, and so is the function of that
# name imported above: the parameter shadows it in these two functions
def replay_html(
    rollouts,
    labels,
    scales,
    title="finger_rl replay",
    frames=FRAMES,
    server_command=None,  # noqa: F811
):
    """The HTML of a replay of rollouts[(label, scale)] (label as evaluate.selector_label gives
    it), one column per label and one row per scale."""
    cells = []
    for row, scale in enumerate(scales):
        for column, label in enumerate(labels):
            cells.append(Cell(_cell_name(label, scale), rollouts[(label, scale)], column, row))
    with meshcat_server(server_command) as (vis, _):
        summary = build_scene(vis, cells, frames)
        page = vis.static_html()
    summary["title"] = title
    # what the file shows, for tools and tests: frames, camera, each finger's model->world map
    meta = json.dumps(summary).replace("</", "<\\/")
    page = page.replace("<title>MeshCat</title>", f"<title>{html.escape(title)}</title>", 1)
    page = page.replace(
        '<div id="meshcat-pane">', _legend(cells, labels, scales, title) + '\n<div id="meshcat-pane">', 1
    )
    return page.replace(
        '<script id="embedded-json"></script>',
        '<script id="embedded-json"></script>\n<script '
        f'id="{META_ID}" type="application/json">{meta}</script>',
        1,
    )


def replay_metadata(page: str) -> dict:
    """The summary a replay file carries (see build_scene)."""
    m = re.search(rf'<script id="{META_ID}" type="application/json">(.*?)</script>', page, re.S)
    if m is None:
        raise FingerRLError("not a finger_rl replay (no scene summary in the HTML)")
    return json.loads(m.group(1))  # JSON reads the escaped <\/ back as </


def write_replay(
    policy,
    out_path,
    selectors=("sinusoidal",),
    scales=(1.0,),
    title=None,
    frames=FRAMES,
    server_command=None,  # noqa: F811
) -> Path:
    """Roll out `policy` (deterministic, 1 s) for each selector and scale and write one HTML
    replay to out_path (atomically). Several selectors and scales become a grid of fingers,
    one column per selector and one row per scale. Returns the path."""

    out_path = Path(out_path)
    if out_path.is_dir():
        raise FingerRLError(f"--out {out_path} is a directory; give the HTML file to write")
    check_writable_dir(out_path.parent)  # fail before the rollouts, not after
    chosen = {selector_label(s): s for s in selectors}  # label -> the selector as given (a name or weights)
    scales = list(dict.fromkeys(fg.validate_scale(s) for s in scales))
    keys = [(label, s) for s in scales for label in chosen]
    # all at once
    rollouts = dict(zip(keys, ev.rollouts(policy, [(chosen[label], s) for label, s in keys]), strict=True))
    source = getattr(policy, "source", None) or type(policy).__name__
    page = replay_html(
        rollouts, list(chosen), scales, title or f"finger_rl replay: {source}", frames, server_command
    )
    return atomic_write_text(out_path, page)
