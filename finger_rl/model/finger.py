"""The finger: the single source of truth for Table 1, the joint range, the density and frames.

Frame convention (SPEC §1-2). The base frame has x0 horizontal, y0 up and z0 out of the page;
gravity points along -y0. The three revolute joints turn about z. Joint 1's angle theta1 is
phalanx 1's angle from x0; theta2 and theta3 are relative to the previous phalanx. Rest, the
fully extended finger pointing up, is theta = (pi/2, 0, 0). Each phalanx's link frame sits at
its proximal joint with its x axis along the phalanx.

A phalanx is described anthropometrically: its length and the two semi-axes of its elliptical
cross-section (a in the plane of motion, b out of it) at the proximal and distal ends. A finger
is three phalanges and a uniform scale s, which scales every length: m ~ s^3, I ~ s^5.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from finger_rl.errors import AnthropometryError, FingerRLError, InertiaSourceError, ScaleError
from finger_rl.model import frustum

DENSITY = 1160.0  # kg/m^3, paper §2.1.1
GRAVITY = 9.81  # m/s^2, along -y0
JOINT_LOWER = np.array([math.pi / 2, 0.0, 0.0])  # rad
JOINT_UPPER = np.array([math.pi, math.pi / 2, math.pi / 2])  # rad
REST = JOINT_LOWER.copy()  # fully extended, on the lower edge of all three ranges
EFFORT_LIMIT = 0.1  # N m, the actor's x0.1 output scale
VELOCITY_LIMIT = 100.0  # rad/s, written to the URDF only; nothing enforces it

SCALE_MIN, SCALE_MAX = 0.5, 2.0  # accepted
PAPER_SCALE_RANGE = (0.9, 1.25)  # what the paper evaluated
PAPER_SCALES = (0.9, 1.0, 1.1, 1.25)

INERTIA_SOURCES = ("paper", "mesh")
PHALANX_NAMES = ("proximal", "medial", "distal")

# Passive joint properties, per joint (MCP, PIP, DIP): damping b in N m s/rad and stiffness k in
# N m/rad about REST, giving the passive torque -b theta_dot - k (theta - REST). "none" is the
# paper's setting and the default everywhere. "physiological" is the relaxed human index finger,
# for an adult finger the size of Table 1 (scale 1); the values are absolute and used as they
# are at every scale.
#   stiffness, MCP: 0.039 N m/rad, the mean of four healthy subjects' index MCP joints
#     (0.033-0.047 N m/rad) measured with a standard stiffness device, in Table 2 of the SECA
#     MCP-stiffness study, PMC7775510 (pmc.ncbi.nlm.nih.gov/articles/PMC7775510).
#   stiffness, PIP: 0.05 N cm/degree = 0.0286 N m/rad, the mean over 89 normal adults' index,
#     middle and ring PIP joints: Dionysian, Kabo, Dorey, Meals, "Proximal interphalangeal joint
#     stiffness: measurement and analysis", J Hand Surg Am 30A(3), 2005, doi:10.1016/j.jhsa.2004.10.010.
#   stiffness, DIP: no direct measurement was found; taken as half the PIP value (an assumption:
#     a smaller joint with smaller moment arms).
#   damping: critical damping (damping ratio 1) of each joint alone, b = 2 sqrt(k J), with J the
#     Table 1 inertia of the phalanges distal to it about the joint, the finger extended:
#     J = 6.906e-5, 8.083e-6, 7.904e-7 kg m^2. Young adults' digits are measured at a damping
#     ratio of about or above 1 ("Mechanical properties of the human hand digits: Age-related
#     differences", Clin Biomech 29(2):129-137, 2014, doi:10.1016/j.clinbiomech.2013.11.022).
#     tests/sim/test_passive.py recomputes these from Table 1.
PASSIVE_PRESETS = {
    "none": {"damping": (0.0, 0.0, 0.0), "stiffness": (0.0, 0.0, 0.0)},
    "physiological": {"damping": (3.28e-3, 9.62e-4, 2.13e-4), "stiffness": (0.039, 0.0286, 0.0143)},
}
_PASSIVE_UNITS = {"damping": "N m s/rad", "stiffness": "N m/rad"}


class PassiveError(FingerRLError, ValueError):
    """Joint damping or stiffness that is not a preset name or three finite values >= 0."""


def passive_values(value, what: str) -> np.ndarray:
    """Joint `what` ("damping" or "stiffness") as an array of 3, from a PASSIVE_PRESETS name,
    one number for all joints, or three numbers; PassiveError if negative, non-finite or unknown."""
    unit = _PASSIVE_UNITS[what]
    if isinstance(value, str):
        if value not in PASSIVE_PRESETS:
            raise PassiveError(
                f"unknown joint {what} preset {value!r}; use one of "
                f"{', '.join(PASSIVE_PRESETS)} or three values in {unit}"
            )
        return np.array(PASSIVE_PRESETS[value][what], dtype=float)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is not None and arr.shape == ():
        arr = np.full(3, float(arr))
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise PassiveError(
            f"joint {what} must be a preset ({', '.join(PASSIVE_PRESETS)}) "
            f"or three finite values >= 0 in {unit}, got {value!r}"
        )
    return arr


@dataclass(frozen=True)
class Table1Row:
    """One phalanx of the paper's Table 1 (SI units)."""

    name: str
    length: float  # m
    lc: float  # m, COM distance from the proximal joint along the phalanx
    mass: float  # kg
    izz: float  # kg m^2, about z through the COM


TABLE1 = (
    Table1Row("proximal", 45.30e-3, 28.70e-3, 17.10e-3, 3.33e-6),
    Table1Row("medial", 25.60e-3, 17.80e-3, 6.40e-3, 4.36e-7),
    Table1Row("distal", 24.50e-3, 13.40e-3, 3.60e-3, 1.44e-7),
)

# Bounds for the Table 1 fit: in-plane semi-axes 2-20 mm, aspect ratio b/a 0.5-2 at each end.
FIT_SEMI_AXIS_BOUNDS = (2e-3, 20e-3)
FIT_ASPECT_BOUNDS = (0.5, 2.0)


@dataclass(frozen=True)
class Phalanx:
    """A phalanx as an elliptical frustum along its own x axis (all lengths in m)."""

    name: str
    length: float
    a_proximal: float  # in-plane semi-axis at the proximal joint
    b_proximal: float  # out-of-plane semi-axis at the proximal joint
    a_distal: float
    b_distal: float

    @property
    def dimensions(self):
        return (self.length, self.a_proximal, self.b_proximal, self.a_distal, self.b_distal)

    def scaled(self, s: float) -> Phalanx:
        return replace(
            self,
            **{
                k: getattr(self, k) * s
                for k in ("length", "a_proximal", "b_proximal", "a_distal", "b_distal")
            },
        )

    def analytic_mass_properties(self, density: float = DENSITY) -> frustum.MassProperties:
        return frustum.analytic_mass_properties(*self.dimensions, density)

    def mesh(self, segments: int = frustum.MESH_SEGMENTS):
        return frustum.frustum_mesh(*self.dimensions, segments=segments)


def validate_scale(scale) -> float:
    """The scale as a float, or ScaleError naming what is wrong with it."""
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise ScaleError(f"scale must be a number, got {scale!r}") from None
    if not math.isfinite(s) or not (SCALE_MIN <= s <= SCALE_MAX):
        raise ScaleError(f"scale must be a finite number in [{SCALE_MIN}, {SCALE_MAX}], got {scale!r}")
    return s


def in_paper_range(scale: float) -> bool:
    return PAPER_SCALE_RANGE[0] - 1e-12 <= scale <= PAPER_SCALE_RANGE[1] + 1e-12


@dataclass(frozen=True)
class Finger:
    """Three phalanges (at scale 1), a uniform scale, a density and a default inertia source.

    `reference` holds the Table 1 rows the geometry was fitted to, for the paper preset only;
    it is what the `paper` inertia source takes its values from.
    """

    phalanges: tuple
    scale: float = 1.0
    density: float = DENSITY
    name: str = "custom"
    default_inertia: str = "mesh"
    reference: tuple | None = field(default=None, repr=False)

    def __post_init__(self):
        validate_scale(self.scale)
        if len(self.phalanges) != 3:
            raise AnthropometryError(f"a finger has 3 phalanges, got {len(self.phalanges)}")

    def at_scale(self, scale) -> Finger:
        return replace(self, scale=validate_scale(scale))

    @property
    def scaled_phalanges(self):
        return tuple(p.scaled(self.scale) for p in self.phalanges)

    @property
    def lengths(self) -> np.ndarray:
        return np.array([p.length for p in self.scaled_phalanges])

    def resolve_inertia(self, source: str | None) -> str:
        source = self.default_inertia if source is None else source
        if source not in INERTIA_SOURCES:
            raise InertiaSourceError(
                f"unknown inertia source {source!r}; choose one of {', '.join(INERTIA_SOURCES)}"
            )
        if source == "paper" and self.reference is None:
            raise InertiaSourceError(
                "inertia source 'paper' needs the paper preset's Table "
                f"1; finger {self.name!r} has only its meshes ('mesh')"
            )
        return source

    def mesh_mass_properties(self):
        """What trimesh computes for each scaled phalanx mesh at the density."""
        return [frustum.mesh_mass_properties(p.mesh(), self.density) for p in self.scaled_phalanges]

    def mass_properties(self, source: str | None = None):
        """Per phalanx: mass, COM and inertia tensor about the COM, in its link frame.

        `mesh`: what trimesh computes for the meshes. `paper`: Table 1 scaled (m s^3, l_c s,
        I_zz s^5) on the axis; the out-of-plane components, which the planar paper never uses,
        come from the mesh (I_xx scaled by the mass ratio, I_yy by the I_zz ratio) so that the
        tensor stays physically valid for MuJoCo and other URDF consumers.
        """
        source = self.resolve_inertia(source)
        mesh = self.mesh_mass_properties()
        if source == "mesh":
            props = mesh
        else:
            s = self.scale
            props = []
            for row, m in zip(self.reference, mesh, strict=True):
                mass, izz = row.mass * s**3, row.izz * s**5
                ixx = m.inertia[0, 0] * mass / m.mass
                iyy = m.inertia[1, 1] * izz / m.inertia[2, 2]
                props.append(
                    frustum.MassProperties(mass, np.array([row.lc * s, 0.0, 0.0]), np.diag([ixx, iyy, izz]))
                )
        for name, p in zip(PHALANX_NAMES, props, strict=True):
            if not p.is_physical():
                raise InertiaSourceError(
                    f"{name} phalanx inertia is not physically valid: {np.diag(p.inertia)}"
                )
        return props

    def table1_scaled(self):
        """Table 1 x scale (l s, l_c s, m s^3, I s^5), or None for a custom finger."""
        if self.reference is None:
            return None
        s = self.scale
        return [
            Table1Row(r.name, r.length * s, r.lc * s, r.mass * s**3, r.izz * s**5) for r in self.reference
        ]


# The paper preset: frusta fitted to Table 1 by frustum.fit_to_targets within the FIT_* bounds
# (tests/model/test_finger.py re-runs the fit and checks these). Semi-axes in m.
PAPER_FINGER = Finger(
    phalanges=(
        Phalanx("proximal", 45.30e-3, 5.781226e-3, 5.445343e-3, 19.004058e-3, 10.391914e-3),
        Phalanx("medial", 25.60e-3, 2.512622e-3, 2.481244e-3, 14.842028e-3, 11.253088e-3),
        Phalanx("distal", 24.50e-3, 3.816224e-3, 7.632448e-3, 5.109695e-3, 10.219390e-3),
    ),
    name="paper",
    default_inertia="paper",
    reference=TABLE1,
)


def paper_finger(scale=1.0) -> Finger:
    return PAPER_FINGER.at_scale(scale)


def fingertip(theta, lengths) -> np.ndarray:
    """Planar forward kinematics, SPEC §2: p = sum_i l_i (cos phi_i, sin phi_i).

    theta has shape (..., 3); returns (..., 2) in m.
    """
    phi = np.cumsum(np.asarray(theta, dtype=float), axis=-1)
    lengths = np.asarray(lengths, dtype=float)
    return np.stack([(lengths * np.cos(phi)).sum(-1), (lengths * np.sin(phi)).sum(-1)], axis=-1)


def fingertip_1(q0, q1, q2, lengths) -> tuple:
    """fingertip for one finger's angles on plain floats, (x, y) in m: the single env's step,
    where numpy's per-call cost on three components is most of the time."""
    l0, l1, l2 = lengths
    p2 = q0 + q1
    p3 = p2 + q2
    return (
        l0 * math.cos(q0) + l1 * math.cos(p2) + l2 * math.cos(p3),
        l0 * math.sin(q0) + l1 * math.sin(p2) + l2 * math.sin(p3),
    )


_ANTHRO_KEYS = {"name", "density", "phalanx"}
_PHALANX_KEYS = {"name", "length_mm", "proximal_semi_axes_mm", "distal_semi_axes_mm"}


def load_anthropometry(path) -> Finger:
    """A Finger from a TOML file (lengths in mm), or AnthropometryError saying what is wrong.

    name = "my finger"                  # optional
    density = 1160.0                    # optional, kg/m^3
    [[phalanx]]                         # three of these, proximal to distal
    length_mm = 45.3
    proximal_semi_axes_mm = [6.0, 5.5]  # (in-plane, out-of-plane)
    distal_semi_axes_mm = [9.0, 8.0]
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise AnthropometryError(f"anthropometry file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise AnthropometryError(f"cannot read anthropometry file {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise AnthropometryError(f"anthropometry file {path} is not valid TOML: {exc}") from None
    unknown = set(data) - _ANTHRO_KEYS
    if unknown:
        raise AnthropometryError(f"{path}: unknown keys {sorted(unknown)}; allowed: {sorted(_ANTHRO_KEYS)}")
    rows = data.get("phalanx")
    if not isinstance(rows, list) or len(rows) != 3:
        raise AnthropometryError(f"{path}: needs exactly three [[phalanx]] tables, proximal to distal")
    density = _positive(data.get("density", DENSITY), f"{path}: density", 500.0, 3000.0)
    phalanges = []
    for i, row in enumerate(rows):
        where = f"{path}: phalanx {i + 1}"
        if not isinstance(row, dict):
            raise AnthropometryError(f"{where} must be a table")
        unknown = set(row) - _PHALANX_KEYS
        if unknown:
            raise AnthropometryError(
                f"{where}: unknown keys {sorted(unknown)}; allowed: {sorted(_PHALANX_KEYS)}"
            )
        missing = _PHALANX_KEYS - {"name"} - set(row)
        if missing:
            raise AnthropometryError(f"{where}: missing {sorted(missing)}")
        length = _positive(row["length_mm"], f"{where} length_mm", 5.0, 100.0)
        axes = []
        for key in ("proximal_semi_axes_mm", "distal_semi_axes_mm"):
            pair = row[key]
            if not isinstance(pair, list) or len(pair) != 2:
                raise AnthropometryError(f"{where} {key} must be [in_plane, out_of_plane]")
            axes += [_positive(v, f"{where} {key}", 0.5, 30.0) for v in pair]
        name = str(row.get("name", PHALANX_NAMES[i]))
        phalanges.append(Phalanx(name, length * 1e-3, *(a * 1e-3 for a in axes)))
    return Finger(
        phalanges=tuple(phalanges),
        density=density,
        name=str(data.get("name", path.stem)),
        default_inertia="mesh",
    )


def _positive(value, what, lo, hi) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise AnthropometryError(f"{what} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise AnthropometryError(f"{what} = {value} is outside the plausible range [{lo}, {hi}]")
    return float(value)
