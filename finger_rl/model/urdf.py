"""The URDF generator. The robot description is built as data (dataclasses) and serialized.

The description is the paper's planar 3R chain: a fixed `base`, three revolute joints about z
with the SPEC ranges and a 0.1 N m effort limit, one link per phalanx with its frustum mesh as
visual and collision geometry, and a fixed `fingertip` frame at the end of the distal phalanx.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from finger_rl.errors import OutputError
from finger_rl.model import finger as fg

ROBOT_NAME = "finger_rl_index"
BASE_LINK = "base"
FINGERTIP_FRAME = "fingertip"
JOINT_NAMES = ("joint1", "joint2", "joint3")
PHALANX_COLOR = (0.93, 0.76, 0.64, 1.0)  # skin tone; the browser test looks for it


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.atleast_1d(values))


@dataclass
class Inertial:
    mass: float
    com: np.ndarray
    inertia: np.ndarray  # 3x3 about the COM, link axes

    def element(self) -> ET.Element:
        el = ET.Element("inertial")
        ET.SubElement(el, "origin", xyz=_fmt(self.com), rpy="0 0 0")
        ET.SubElement(el, "mass", value=repr(float(self.mass)))
        i = self.inertia
        ET.SubElement(
            el,
            "inertia",
            ixx=repr(float(i[0, 0])),
            ixy=repr(float(i[0, 1])),
            ixz=repr(float(i[0, 2])),
            iyy=repr(float(i[1, 1])),
            iyz=repr(float(i[1, 2])),
            izz=repr(float(i[2, 2])),
        )
        return el


@dataclass
class Link:
    name: str
    inertial: Inertial | None = None
    mesh: str | None = None  # filename as written in the URDF, relative to the URDF's folder

    def element(self) -> ET.Element:
        el = ET.Element("link", name=self.name)
        if self.inertial is not None:
            el.append(self.inertial.element())
        if self.mesh is not None:
            for tag in ("visual", "collision"):
                geom_parent = ET.SubElement(el, tag)
                ET.SubElement(geom_parent, "origin", xyz="0 0 0", rpy="0 0 0")
                ET.SubElement(ET.SubElement(geom_parent, "geometry"), "mesh", filename=self.mesh)
                if tag == "visual":
                    material = ET.SubElement(geom_parent, "material", name="skin")
                    ET.SubElement(material, "color", rgba=_fmt(PHALANX_COLOR))
        return el


@dataclass
class Joint:
    name: str
    kind: str  # "revolute" or "fixed"
    parent: str
    child: str
    origin: np.ndarray
    lower: float = 0.0
    upper: float = 0.0
    damping: float = 0.0

    def element(self) -> ET.Element:
        el = ET.Element("joint", name=self.name, type=self.kind)
        ET.SubElement(el, "origin", xyz=_fmt(self.origin), rpy="0 0 0")
        ET.SubElement(el, "parent", link=self.parent)
        ET.SubElement(el, "child", link=self.child)
        if self.kind == "revolute":
            ET.SubElement(el, "axis", xyz="0 0 1")
            ET.SubElement(
                el,
                "limit",
                lower=repr(self.lower),
                upper=repr(self.upper),
                effort=repr(fg.EFFORT_LIMIT),
                velocity=repr(fg.VELOCITY_LIMIT),
            )
            ET.SubElement(el, "dynamics", damping=repr(float(self.damping)), friction="0.0")
        return el


@dataclass
class Robot:
    name: str
    links: list = field(default_factory=list)
    joints: list = field(default_factory=list)

    def element(self) -> ET.Element:
        el = ET.Element("robot", name=self.name)
        for link in self.links:
            el.append(link.element())
        for joint in self.joints:
            el.append(joint.element())
        return el

    def to_xml(self) -> str:
        root = self.element()
        ET.indent(root)
        return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def mesh_filename(phalanx_name: str) -> str:
    return f"{phalanx_name}.stl"


def build_robot(
    finger: fg.Finger, inertia: str | None = None, mesh_prefix: str | None = "meshes", damping=(0.0, 0.0, 0.0)
) -> Robot:
    """The finger as a Robot at its scale. `mesh_prefix` is the mesh folder relative to the URDF
    (None leaves out visual geometry, for dynamics-only use). `damping` (N m s/rad per joint, or
    a finger.PASSIVE_PRESETS name such as "physiological") goes into each joint's <dynamics>."""
    damping = fg.passive_values(damping, "damping")
    props = finger.mass_properties(inertia)
    phalanges = finger.scaled_phalanges
    robot = Robot(ROBOT_NAME, links=[Link(BASE_LINK)])
    parent, origin = BASE_LINK, np.zeros(3)
    for i, (phalanx, p) in enumerate(zip(phalanges, props, strict=True)):
        mesh = None if mesh_prefix is None else f"{mesh_prefix}/{mesh_filename(phalanx.name)}"
        robot.links.append(Link(phalanx.name, Inertial(p.mass, p.com, p.inertia), mesh))
        robot.joints.append(
            Joint(
                JOINT_NAMES[i],
                "revolute",
                parent,
                phalanx.name,
                origin,
                float(fg.JOINT_LOWER[i]),
                float(fg.JOINT_UPPER[i]),
                float(damping[i]),
            )
        )
        parent, origin = phalanx.name, np.array([phalanx.length, 0.0, 0.0])
    robot.links.append(Link(FINGERTIP_FRAME))
    robot.joints.append(Joint("fingertip_joint", "fixed", parent, FINGERTIP_FRAME, origin))
    return robot


def urdf_string(
    finger: fg.Finger, inertia: str | None = None, mesh_prefix: str | None = "meshes", damping=(0.0, 0.0, 0.0)
) -> str:
    return build_robot(finger, inertia, mesh_prefix, damping).to_xml()


def write_urdf(
    finger: fg.Finger, out_dir, inertia: str | None = None, mesh_dir=None, damping=(0.0, 0.0, 0.0)
) -> Path:
    """Write out_dir/finger.urdf and its meshes (default out_dir/meshes). Returns the URDF path.

    Everything is first written to a temporary folder beside the target and then moved into
    place file by file with os.replace, so a failure never leaves a half-written file.
    """
    out_dir = Path(out_dir)
    mesh_dir = out_dir / "meshes" if mesh_dir is None else Path(mesh_dir)
    prefix = os.path.relpath(mesh_dir, out_dir).replace(os.sep, "/")
    text = urdf_string(finger, inertia, prefix, damping)  # validates inertia before touching disk
    meshes = {mesh_filename(p.name): p.mesh() for p in finger.scaled_phalanges}
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        mesh_dir.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".finger-urdf-", dir=out_dir))
    except OSError as exc:
        raise OutputError(f"cannot write to {out_dir}: {exc.strerror or exc}") from None
    try:
        staged = []
        for name, mesh in meshes.items():
            path = staging / name
            mesh.export(path)
            staged.append((path, mesh_dir / name))
        (staging / "finger.urdf").write_text(text)
        staged.append((staging / "finger.urdf", out_dir / "finger.urdf"))
        for src, dst in staged:  # meshes first, so the URDF never names a missing mesh
            os.replace(src, dst)
    except OSError as exc:
        raise OutputError(f"cannot write to {out_dir}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out_dir / "finger.urdf"


def mass_property_table(finger: fg.Finger, inertia: str | None = None) -> str:
    """Per phalanx: l, l_c, m and I_zz against Table 1 x scale, with relative differences."""
    source = finger.resolve_inertia(inertia)
    props = finger.mass_properties(source)
    reference = finger.table1_scaled()
    range_note = (
        "inside the paper's range 0.9-1.25"
        if fg.in_paper_range(finger.scale)
        else "outside the paper's range 0.9-1.25"
    )
    lines = [f"finger {finger.name!r} at scale {finger.scale:g} ({range_note}), inertia source {source!r}"]
    header = f"{'phalanx':<9} {'l (mm)':>8} {'l_c (mm)':>9} {'m (g)':>8} {'I_zz (kg m2)':>13}"
    if reference is None:
        lines.append(header)
        for p, ph in zip(props, finger.scaled_phalanges, strict=True):
            lines.append(
                f"{ph.name:<9} {ph.length * 1e3:8.3f} {p.com[0] * 1e3:9.3f} "
                f"{p.mass * 1e3:8.4f} {p.inertia[2, 2]:13.4e}"
            )
        lines.append("(no Table 1 reference for a custom anthropometry)")
        return "\n".join(lines)

    def rel(a, b):
        return f"{(a / b - 1) * 100:+7.2f}%"

    lines.append(header + "   vs Table 1 x scale: " + f"{'l':>8} {'l_c':>8} {'m':>8} {'I_zz':>8}")
    for p, ph, r in zip(props, finger.scaled_phalanges, reference, strict=True):
        lines.append(
            f"{ph.name:<9} {ph.length * 1e3:8.3f} {p.com[0] * 1e3:9.3f} "
            f"{p.mass * 1e3:8.4f} {p.inertia[2, 2]:13.4e}"
            f"   {'':>19}{rel(ph.length, r.length):>8} {rel(p.com[0], r.lc):>8} "
            f"{rel(p.mass, r.mass):>8} {rel(p.inertia[2, 2], r.izz):>8}"
        )
    if source == "paper":
        mesh = finger.mesh_mass_properties()
        lines.append(
            "mesh residual against Table 1 (the dynamics use Table 1; the meshes are what is drawn):"
        )
        for m, r in zip(mesh, reference, strict=True):
            lines.append(
                f"  {r.name:<9} m {rel(m.mass, r.mass)}  l_c "
                f"{rel(m.com[0], r.lc)}  I_zz {rel(m.inertia[2, 2], r.izz)}"
            )
    return "\n".join(lines)
