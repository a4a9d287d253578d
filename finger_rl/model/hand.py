"""The hand's anthropometry: five digits, where they sit on the palm, the thumb's joints.

Every long finger (index, middle, ring, little) is a finger_rl.model.finger.Finger: three frustum
phalanges, planar, joints about z, the single finger's frames and joint ranges (SPEC §1-2).
The thumb is a Finger too (metacarpal, proximal, distal), mounted on a two-axis CMC joint.

Hand frame (the single finger's base frame, so the index chain IS the paper's finger): origin
at the index MCP joint, x dorsal (flexion bends the fingers toward -x, the palm side), y distal
(up, against gravity), z across the palm toward the thumb (a right hand). All SI.

Sources and assumptions, number by number:

- Lengths. Buchholz, Armstrong and Goldstein, "Anthropometric data for describing the
  kinematics of the human hand", Ergonomics 35(3):261-273, 1992, give each segment's length
  as a proportion of hand length (BUCHHOLZ_RATIOS; the values are as we recall that paper's
  table and should be checked against it before being relied on elsewhere).
  The index at scale 1 is the paper's Table 1 (45.3, 25.6, 24.5 mm), which is not Buchholz's
  index (its distal phalanx is longer). The reference hand length HAND_LENGTH is the one at
  which Buchholz's index phalanges add up to Table 1's index (95.4 mm / 0.505 = 188.9 mm, a
  typical adult hand). The other digits take Buchholz's ratios times that length.
- Breadths (assumption). The phalanx cross-sections are the index's frusta (fitted to Table 1,
  finger.PAPER_FINGER) times BREADTH_RATIOS: thumb 1.15, middle 1.0, ring 0.95, little 0.85 of
  the index. These are rounded from typical digit breadths (the thumb broadest, the little
  finger narrowest), not taken from one measured table.
- Masses and inertias: uniform density 1160 kg/m^3 (the paper's), and Table 1's index carried
  over by the frustum model. Each phalanx of another digit takes the Table 1 row of the index
  phalanx in the same place in the chain, multiplied by the ratio of its own frustum's
  mass (l_c, I_zz) to that index frustum's. Proximal and medial Table 1 rows equal their
  frusta, so there the carry-over is the frustum itself; for the distal phalanges it carries
  over Table 1's smaller I_zz (SPEC §1). So every digit is "Table 1's index, reshaped" and
  m ~ length x breadth^2.
- MCP joints on the palm. Their heights follow Buchholz's metacarpal lengths (index 0.374,
  middle 0.373, ring 0.336, little 0.295 of hand length) from a common carpal line, which is an
  assumption (the CMC joints are not quite level). Across the palm they are equally spaced at
  a quarter of the hand breadth, HAND_BREADTH = 0.46 x hand length (assumption: adult surveys
  give a metacarpal hand breadth of about 0.45-0.47 of hand length).
- The thumb. Its CMC (trapeziometacarpal) joint has two axes, flexion-extension then
  abduction-adduction, in that order from the trapezium out, as Hollister, Buford, Myers,
  Giurintano and Novick found ("The axes of rotation of the thumb carpometacarpal joint",
  J Orthop Res 10(3):454-460, 1992). Theirs are oblique and do not intersect; here they are
  orthogonal and meet at one point (a simplification). Ranges: CMC arcs from Cooney, Lucca,
  Chao and Linscheid ("The kinesiology of the thumb trapeziometacarpal joint", J Bone Joint
  Surg Am 63(9):1371-1381, 1981: flexion-extension 53 deg, abduction-adduction 42 deg); MCP
  and IP from the AAOS normal values (Joint Motion: Method of Measuring and Recording, 1965:
  MCP flexion 50 deg, IP flexion 80 deg and hyperextension 20 deg). How each arc is split about
  the neutral pose, the 10 deg of MCP extension, the CMC's place on the palm and the thumb's
  neutral direction are assumptions, chosen by eye.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.model import frustum

DIGITS = ("thumb", "index", "middle", "ring", "little")
LONG_FINGERS = DIGITS[1:]
PALM_LINK = "palm"

# Buchholz et al. 1992: segment length / hand length, proximal to distal.
BUCHHOLZ_RATIOS = {
    "thumb": (0.251, 0.196, 0.158),  # metacarpal, proximal, distal
    "index": (0.265, 0.143, 0.097),  # proximal, medial, distal
    "middle": (0.277, 0.170, 0.108),
    "ring": (0.259, 0.165, 0.107),
    "little": (0.206, 0.117, 0.093),
}
BUCHHOLZ_METACARPAL = {"index": 0.374, "middle": 0.373, "ring": 0.336, "little": 0.295}
HAND_LENGTH = sum(r.length for r in fg.TABLE1) / sum(BUCHHOLZ_RATIOS["index"])  # m, 0.1889
HAND_BREADTH = 0.46 * HAND_LENGTH  # m, assumption (see the module docstring)
BREADTH_RATIOS = {"thumb": 1.15, "index": 1.0, "middle": 1.0, "ring": 0.95, "little": 0.85}  # assumption
SEGMENT_NAMES = {"thumb": ("metacarpal", "proximal", "distal")}  # the long fingers: fg.PHALANX_NAMES

# The thumb (angles in rad). Joint order: CMC flexion, CMC abduction, MCP, IP.
THUMB_JOINTS = ("cmc_flexion", "cmc_abduction", "mcp", "ip")
_deg = math.radians
THUMB_LOWER = np.array([_deg(-20.0), _deg(-10.0), _deg(-10.0), _deg(-20.0)])
THUMB_UPPER = np.array([_deg(33.0), _deg(32.0), _deg(50.0), _deg(80.0)])
THUMB_REST = np.zeros(4)  # neutral: the thumb straight, in the palm's plane, tilted as below
THUMB_RADIAL_DEG = 35.0  # neutral thumb axis: this far from the fingers' axis toward +z (radial)...
THUMB_VOLAR_DEG = 15.0  # ...and this far out of the palm's plane toward -x (volar); assumption
THUMB_CMC_FRACTIONS = (-0.06, -0.30, 0.10)  # CMC position (x, y, z) / hand length; assumption
LONG_JOINTS = ("mcp", "pip", "dip")


class HandSpecError(FingerRLError, ValueError):
    """An unknown digit name or a bad per-digit scale."""


def _template(digit) -> fg.Finger:
    """The digit at scale 1: the index phalanx frusta reshaped (lengths, breadths), with Table 1
    carried over through the frustum ratios (see the module docstring)."""
    if digit == "index":
        return fg.PAPER_FINGER
    names = SEGMENT_NAMES.get(digit, fg.PHALANX_NAMES)
    breadth = BREADTH_RATIOS[digit]
    phalanges, rows = [], []
    for name, ratio, index_phalanx, row in zip(
        names, BUCHHOLZ_RATIOS[digit], fg.PAPER_FINGER.phalanges, fg.TABLE1, strict=True
    ):
        length = ratio * HAND_LENGTH
        p = fg.Phalanx(name, length, *(breadth * a for a in index_phalanx.dimensions[1:]))
        mine, index = p.analytic_mass_properties(), index_phalanx.analytic_mass_properties()
        phalanges.append(p)
        rows.append(
            fg.Table1Row(
                name,
                length,
                row.lc * mine.com[0] / index.com[0],
                row.mass * mine.mass / index.mass,
                row.izz * mine.inertia[2, 2] / index.inertia[2, 2],
            )
        )
    return fg.Finger(phalanges=tuple(phalanges), name=digit, default_inertia="paper", reference=tuple(rows))


DIGIT_TEMPLATES = {d: _template(d) for d in DIGITS}


def _thumb_rotation() -> np.ndarray:
    """The thumb's base frame in the hand frame: x along the neutral thumb, z the CMC flexion
    axis (about -x of the hand, so flexion sweeps the thumb ulnarly across the palm), y = z x x."""
    a, b = math.radians(THUMB_RADIAL_DEG), math.radians(THUMB_VOLAR_DEG)
    x = np.array([-math.sin(b), math.cos(b) * math.cos(a), math.cos(b) * math.sin(a)])
    z = np.array([-1.0, 0.0, 0.0])
    z = z - (z @ x) * x
    z /= np.linalg.norm(z)
    return np.column_stack([x, np.cross(z, x), z])


THUMB_ROTATION = _thumb_rotation()


def digit_base_unit(digit) -> np.ndarray:
    """Where the digit's first joint sits on the palm at hand scale 1 (m, hand frame)."""
    if digit == "thumb":
        return np.array(THUMB_CMC_FRACTIONS) * HAND_LENGTH
    i = LONG_FINGERS.index(digit)
    height = (BUCHHOLZ_METACARPAL[digit] - BUCHHOLZ_METACARPAL["index"]) * HAND_LENGTH
    return np.array([0.0, height, -i * HAND_BREADTH / 4])


def joint_names(digit) -> tuple:
    return tuple(f"{digit}_{j}" for j in (THUMB_JOINTS if digit == "thumb" else LONG_JOINTS))


def joint_range(digit):
    """(lower, upper) of the digit's joints, rad."""
    if digit == "thumb":
        return THUMB_LOWER.copy(), THUMB_UPPER.copy()
    return fg.JOINT_LOWER.copy(), fg.JOINT_UPPER.copy()


def digit_rest(digit) -> np.ndarray:
    return THUMB_REST.copy() if digit == "thumb" else fg.REST.copy()


def _digit_scales(scale, finger_scales) -> dict:
    scale = fg.validate_scale(scale)
    finger_scales = dict(finger_scales or {})
    unknown = set(finger_scales) - set(DIGITS)
    if unknown:
        raise HandSpecError(f"unknown digit(s) {sorted(unknown)} in finger_scales; use {', '.join(DIGITS)}")
    out = {}
    for d in DIGITS:
        try:
            out[d] = fg.validate_scale(finger_scales.get(d, scale))
        except FingerRLError as exc:
            raise HandSpecError(f"{d} {exc}") from None
    return out


@dataclass(frozen=True)
class Hand:
    """A hand: the palm at `scale`, each digit at its own scale (default the hand's).

    Scaling a digit scales its lengths (m ~ s^3, I ~ s^5) as for the single finger; scaling the
    hand also moves the digits' bases on the palm."""

    scale: float = 1.0
    finger_scales: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "finger_scales", _digit_scales(self.scale, self.finger_scales))
        object.__setattr__(self, "scale", fg.validate_scale(self.scale))

    def digit(self, name) -> fg.Finger:
        """The digit as a Finger at its own scale."""
        return DIGIT_TEMPLATES[name].at_scale(self.finger_scales[name])

    def base(self, name) -> np.ndarray:
        return digit_base_unit(name) * self.scale

    def lengths(self, name) -> np.ndarray:
        return self.digit(name).lengths

    def at_scales(self, scale=None, finger_scales=None) -> Hand:
        return Hand(
            self.scale if scale is None else scale,
            self.finger_scales if finger_scales is None else finger_scales,
        )


def palm_dimensions(scale=1.0):
    """The palm drawn as a box (centre, size), m, hand frame: from the carpal line to the MCP
    line, across all four long fingers, a thickness of 0.15 hand length (assumption)."""
    half_finger = 0.5 * HAND_BREADTH / 4
    z_lo, z_hi = digit_base_unit("little")[2] - half_finger, half_finger
    y_lo, y_hi = -BUCHHOLZ_METACARPAL["index"] * HAND_LENGTH, -0.01 * HAND_LENGTH
    size = np.array([0.15 * HAND_LENGTH, y_hi - y_lo, z_hi - z_lo]) * scale
    centre = np.array([0.0, (y_lo + y_hi) / 2, (z_lo + z_hi) / 2]) * scale
    return centre, size


def palm_mass_properties(scale=1.0) -> frustum.MassProperties:
    """A uniform box at the paper's density (the palm is fixed: no effect on the dynamics)."""
    centre, size = palm_dimensions(scale)
    mass = fg.DENSITY * float(np.prod(size))
    a, b, c = size
    inertia = mass / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    return frustum.MassProperties(mass, centre, inertia)


def _dof_slices():
    out, start = {}, 0
    for d in DIGITS:
        n = len(THUMB_JOINTS) if d == "thumb" else len(LONG_JOINTS)
        out[d] = slice(start, start + n)
        start += n
    return out, start


# The hand's joint vector (actions, angles, velocities): the digits in DIGITS order, each
# proximal to distal: thumb 0-3, index 4-6, middle 7-9, ring 10-12, little 13-15.
DOF_SLICES, NQ = _dof_slices()
JOINT_NAMES = tuple(n for d in DIGITS for n in joint_names(d))
LOWER = np.concatenate([joint_range(d)[0] for d in DIGITS])
UPPER = np.concatenate([joint_range(d)[1] for d in DIGITS])
REST = np.concatenate([digit_rest(d) for d in DIGITS])
