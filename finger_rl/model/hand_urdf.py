"""The hand's URDF, built as data from finger_rl.model.urdf's Link, Inertial and Robot.

    palm (fixed)
    |- thumb_cmc_flexion -> thumb_cmc -> thumb_cmc_abduction -> thumb_metacarpal
    |     -> thumb_mcp -> thumb_proximal -> thumb_ip -> thumb_distal -> thumb_tip (fixed)
    |- index_mcp -> index_proximal -> index_pip -> index_medial -> index_dip -> index_distal -> index_tip
    |- middle_..., ring_..., little_... (the same)

Each long finger is the single finger's chain (finger_rl.model.urdf.build_robot's links, frames and
limits) with its base on the palm; the index at scale 1 is finger_rl.model.urdf's finger exactly.
The thumb's base frame is turned (rpy) so its chain runs along its own x, as a finger's does.
The link between the two CMC axes is a small sphere (PIVOT_MASS_FRACTION of the metacarpal's
mass, centred on the joint) rather than massless: MuJoCo rejects moving bodies without mass.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from finger_rl.io import atomic_write_bytes, atomic_write_text, check_writable_dir
from finger_rl.model import finger as fg
from finger_rl.model import hand as an
from finger_rl.model import urdf

ROBOT_NAME = "finger_rl_hand"
URDF_NAME = "hand.urdf"
PALM_COLOR = (0.85, 0.68, 0.57, 1.0)
THUMB_CMC_LINK = "thumb_cmc"
PIVOT_MASS_FRACTION = 0.05  # assumption: the metacarpal base seated in the trapezium's saddle


def tip_frame(digit) -> str:
    return f"{digit}_tip"


def link_name(digit, segment) -> str:
    return f"{digit}_{segment}"


@dataclass
class HandJoint(urdf.Joint):
    """finger_rl.model.urdf.Joint with a turned origin and any axis (the thumb's CMC needs both)."""

    rpy: tuple = (0.0, 0.0, 0.0)
    axis: tuple = (0.0, 0.0, 1.0)

    def element(self) -> ET.Element:
        el = super().element()
        el.find("origin").set("rpy", " ".join(repr(float(v)) for v in self.rpy))
        axis = el.find("axis")
        if axis is not None:
            axis.set("xyz", " ".join(repr(float(v)) for v in self.axis))
        return el


@dataclass
class _PalmLink(urdf.Link):
    """The palm: a box mesh in its own colour."""

    def element(self) -> ET.Element:
        el = super().element()
        for color in el.iter("color"):
            color.set("rgba", " ".join(repr(float(c)) for c in PALM_COLOR))
        for material in el.iter("material"):
            material.set("name", "palm")
        return el


def _pivot_inertial(thumb, metacarpal_mass) -> urdf.Inertial:
    """A uniform sphere of the metacarpal's proximal semi-axis, on the CMC joint."""
    mass = PIVOT_MASS_FRACTION * metacarpal_mass
    radius = thumb.scaled_phalanges[0].a_proximal
    return urdf.Inertial(mass, np.zeros(3), np.eye(3) * 0.4 * mass * radius**2)


def thumb_rpy() -> tuple:
    # a heavy dependency, imported only where it is used
    import pinocchio as pin

    return tuple(float(a) for a in pin.rpy.matrixToRpy(an.THUMB_ROTATION))


def _chain(robot, hand, digit, inertia, mesh_prefix):
    finger = hand.digit(digit)
    props = finger.mass_properties(inertia)
    lower, upper = an.joint_range(digit)
    names = an.joint_names(digit)
    parent, origin = an.PALM_LINK, hand.base(digit)
    if digit == "thumb":  # the first CMC axis, into a massless pivot link, then the second
        robot.links.append(urdf.Link(THUMB_CMC_LINK, _pivot_inertial(finger, props[0].mass)))
        robot.joints.append(
            HandJoint(
                names[0],
                "revolute",
                parent,
                THUMB_CMC_LINK,
                origin,
                float(lower[0]),
                float(upper[0]),
                rpy=thumb_rpy(),
            )
        )
        parent, origin = THUMB_CMC_LINK, np.zeros(3)
        names, lower, upper = names[1:], lower[1:], upper[1:]
        axes = [(0.0, -1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 1.0)]  # +abduction: palmar (toward -x)
    else:
        axes = [(0.0, 0.0, 1.0)] * 3
    for i, (phalanx, p) in enumerate(zip(finger.scaled_phalanges, props, strict=True)):
        link = link_name(digit, phalanx.name)
        mesh = None if mesh_prefix is None else f"{mesh_prefix}/{link}.stl"
        robot.links.append(urdf.Link(link, urdf.Inertial(p.mass, p.com, p.inertia), mesh))
        robot.joints.append(
            HandJoint(
                names[i], "revolute", parent, link, origin, float(lower[i]), float(upper[i]), axis=axes[i]
            )
        )
        parent, origin = link, np.array([phalanx.length, 0.0, 0.0])
    robot.links.append(urdf.Link(tip_frame(digit)))
    robot.joints.append(HandJoint(f"{digit}_tip_joint", "fixed", parent, tip_frame(digit), origin))


def build_robot(hand: an.Hand, inertia: str | None = None, mesh_prefix: str | None = "meshes") -> urdf.Robot:
    """The hand as a Robot. `inertia`: "paper" (Table 1 carried over, the default) or "mesh";
    `mesh_prefix` None leaves out the visual geometry (for dynamics only)."""
    palm = an.palm_mass_properties(hand.scale)
    robot = urdf.Robot(
        ROBOT_NAME,
        links=[
            _PalmLink(
                an.PALM_LINK,
                urdf.Inertial(palm.mass, palm.com, palm.inertia),
                None if mesh_prefix is None else f"{mesh_prefix}/{an.PALM_LINK}.stl",
            )
        ],
    )
    for digit in an.DIGITS:
        _chain(robot, hand, digit, inertia, mesh_prefix)
    return robot


def urdf_string(hand: an.Hand, inertia: str | None = None, mesh_prefix: str | None = "meshes") -> str:
    return build_robot(hand, inertia, mesh_prefix).to_xml()


def meshes(hand: an.Hand) -> dict:
    """{file name: trimesh} of every link drawn: the palm box and each digit's frusta."""
    # a heavy dependency, imported only where it is used
    import trimesh

    centre, size = an.palm_dimensions(hand.scale)
    out = {
        f"{an.PALM_LINK}.stl": trimesh.creation.box(
            extents=size, transform=trimesh.transformations.translation_matrix(centre)
        )
    }
    for digit in an.DIGITS:
        for p in hand.digit(digit).scaled_phalanges:
            out[f"{link_name(digit, p.name)}.stl"] = p.mesh()
    return out


def write_urdf(hand: an.Hand, out_dir, inertia: str | None = None, mesh_dir=None) -> Path:
    """Write out_dir/hand.urdf and its meshes (default out_dir/meshes), each file atomically,
    the meshes first so the URDF never names a missing one. Returns the URDF's path."""

    out_dir = Path(out_dir)
    mesh_dir = out_dir / "meshes" if mesh_dir is None else Path(mesh_dir)
    check_writable_dir(out_dir)
    check_writable_dir(mesh_dir)
    prefix = os.path.relpath(mesh_dir, out_dir).replace(os.sep, "/")
    text = urdf_string(hand, inertia, prefix)  # validates the inertias before touching disk
    for name, mesh in meshes(hand).items():
        atomic_write_bytes(mesh_dir / name, mesh.export(file_type="stl"))
    return atomic_write_text(out_dir / URDF_NAME, text)


def mass_property_table(hand: an.Hand, inertia: str | None = None) -> str:
    """Per digit and segment: l, l_c, m and I_zz; the index beside Table 1 x its scale."""
    lines = [
        f"hand at scale {hand.scale:g} (hand length {an.HAND_LENGTH * hand.scale * 1e3:.1f} mm, breadth "
        f"{an.HAND_BREADTH * hand.scale * 1e3:.1f} mm); digit scales "
        + ", ".join(f"{d} {s:g}" for d, s in hand.finger_scales.items()),
        f"{'segment':<18} {'l (mm)':>8} {'l_c (mm)':>9} {'m (g)':>8} {'I_zz (kg m2)':>13}",
    ]
    for digit in an.DIGITS:
        finger = hand.digit(digit)
        for ph, p in zip(finger.scaled_phalanges, finger.mass_properties(inertia), strict=True):
            lines.append(
                f"{link_name(digit, ph.name):<18} {ph.length * 1e3:8.3f} "
                f"{p.com[0] * 1e3:9.3f} {p.mass * 1e3:8.4f} {p.inertia[2, 2]:13.4e}"
            )
    index = hand.digit("index")
    if index.resolve_inertia(inertia) == "paper":
        worst = max(
            abs(p.mass / r.mass - 1) + abs(p.com[0] / r.lc - 1) + abs(p.inertia[2, 2] / r.izz - 1)
            for p, r in zip(
                index.mass_properties("paper"), fg.paper_finger(index.scale).table1_scaled(), strict=True
            )
        )
        lines.append(f"index chain vs Table 1 x {index.scale:g}: largest relative difference {worst:.1e}")
    return "\n".join(lines)
