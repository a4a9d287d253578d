"""The finger description: Table 1, ranges, kinematics, the paper preset's fit, the two inertia
sources, scaling, and the anthropometry loader."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import (
    SCALES,
    SPEC_DENSITY,
    SPEC_I,
    SPEC_L,
    SPEC_LC,
    SPEC_LOWER,
    SPEC_M,
    SPEC_UPPER,
    anthropometry_toml,
    spec_fingertip,
)

from finger_rl.errors import AnthropometryError, InertiaSourceError, ScaleError
from finger_rl.model import finger as fg
from finger_rl.model import frustum


# -- the single source of truth matches SPEC ---------------------------------------------------
def test_table1_ranges_density_match_spec():
    np.testing.assert_array_equal([r.length for r in fg.TABLE1], SPEC_L)
    np.testing.assert_array_equal([r.lc for r in fg.TABLE1], SPEC_LC)
    np.testing.assert_array_equal([r.mass for r in fg.TABLE1], SPEC_M)
    np.testing.assert_array_equal([r.izz for r in fg.TABLE1], SPEC_I)
    assert fg.DENSITY == SPEC_DENSITY
    assert fg.GRAVITY == 9.81
    np.testing.assert_array_equal(fg.JOINT_LOWER, SPEC_LOWER)
    np.testing.assert_array_equal(fg.JOINT_UPPER, SPEC_UPPER)
    np.testing.assert_array_equal(fg.REST, [math.pi / 2, 0, 0])
    assert fg.EFFORT_LIMIT == 0.1
    np.testing.assert_array_equal(fg.PAPER_FINGER.lengths, SPEC_L)


# -- kinematics ---------------------------------------------------------------------------------
@pytest.mark.parametrize("s", SCALES)
def test_fingertip_at_rest_and_at_trajectory_end(s):
    finger = fg.paper_finger(s)
    rest = fg.fingertip([math.pi / 2, 0, 0], finger.lengths)
    np.testing.assert_allclose(rest, np.array([0.0, 95.4e-3]) * s, rtol=0, atol=1e-12)
    end = fg.fingertip([math.pi, math.pi / 2, math.pi / 2], finger.lengths)
    np.testing.assert_allclose(end, np.array([-20.8e-3, -25.6e-3]) * s, rtol=0, atol=1e-12)


def test_fingertip_batched_matches_spec_formula(rng):
    theta = rng.uniform(-2 * math.pi, 2 * math.pi, (500, 3))
    got = fg.fingertip(theta, SPEC_L)
    assert got.shape == (500, 2)
    # written out term by term, SPEC §2
    t1, t2, t3 = theta.T
    l1, l2, l3 = SPEC_L
    x = l1 * np.cos(t1) + l2 * np.cos(t1 + t2) + l3 * np.cos(t1 + t2 + t3)
    y = l1 * np.sin(t1) + l2 * np.sin(t1 + t2) + l3 * np.sin(t1 + t2 + t3)
    np.testing.assert_allclose(got, np.stack([x, y], 1), rtol=0, atol=1e-15)
    np.testing.assert_allclose(got, spec_fingertip(theta, SPEC_L), rtol=0, atol=1e-15)


# -- scale validation -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad", [0, -1, 0.49, 2.01, 2.5, float("nan"), float("inf"), -float("inf"), "abc", None, [1.0]]
)
def test_bad_scales_raise_scale_error(bad):
    with pytest.raises(ScaleError, match="scale"):
        fg.validate_scale(bad)
    with pytest.raises(ValueError):  # ScaleError is a ValueError
        fg.paper_finger(bad)


@pytest.mark.parametrize("good", [0.5, 0.9, 1, 1.1, 1.25, 2.0, "1.5"])
def test_good_scales(good):
    assert fg.validate_scale(good) == float(good)


def test_paper_range_marks():
    assert all(fg.in_paper_range(s) for s in (0.9, 1.0, 1.1, 1.25))
    assert not any(fg.in_paper_range(s) for s in (0.5, 0.89, 1.26, 2.0))


# -- the paper preset -------------------------------------------------------------------------------
@pytest.mark.parametrize("i", range(3))
def test_fit_reproduces_the_stored_preset(i):
    row, phalanx = fg.TABLE1[i], fg.PAPER_FINGER.phalanges[i]
    axes, _ = frustum.fit_to_targets(
        row.length, row.mass, row.lc, row.izz, fg.DENSITY, fg.FIT_SEMI_AXIS_BOUNDS, fg.FIT_ASPECT_BOUNDS
    )
    stored = np.array([phalanx.a_proximal, phalanx.b_proximal, phalanx.a_distal, phalanx.b_distal])
    np.testing.assert_allclose(axes, stored, rtol=1e-4)
    assert phalanx.length == row.length


def test_preset_is_within_the_fit_bounds():
    lo, hi = fg.FIT_SEMI_AXIS_BOUNDS
    klo, khi = fg.FIT_ASPECT_BOUNDS
    for p in fg.PAPER_FINGER.phalanges:
        for a, b in ((p.a_proximal, p.b_proximal), (p.a_distal, p.b_distal)):
            assert lo * (1 - 1e-9) <= a <= hi * (1 + 1e-9)
            assert klo * (1 - 1e-6) <= b / a <= khi * (1 + 1e-6)


@pytest.mark.parametrize("kind", ["analytic", "mesh"])
def test_preset_matches_table1_for_phalanges_1_and_2(kind):
    if kind == "analytic":
        props = [p.analytic_mass_properties() for p in fg.PAPER_FINGER.phalanges]
    else:
        props = fg.PAPER_FINGER.mass_properties("mesh")
    for i in (0, 1):
        assert props[i].mass == pytest.approx(SPEC_M[i], rel=1e-3)
        assert props[i].com[0] == pytest.approx(SPEC_LC[i], rel=1e-3)
        assert props[i].inertia[2, 2] == pytest.approx(SPEC_I[i], rel=1e-3)


@pytest.mark.parametrize("kind", ["analytic", "mesh"])
def test_distal_residual_is_reported_not_hidden(kind):
    """SPEC §1: no frustum matches the distal row. The fit keeps mass and l_c (within 1 %) and
    leaves the residual in I_zz, which must be visibly large (> 10 %, SPEC: I_zz >= ~1.7e-7)."""
    p = fg.PAPER_FINGER.phalanges[2]
    props = p.analytic_mass_properties() if kind == "analytic" else fg.PAPER_FINGER.mass_properties("mesh")[2]
    assert props.mass == pytest.approx(SPEC_M[2], rel=1e-2)
    assert props.com[0] == pytest.approx(SPEC_LC[2], rel=1e-2)
    residual = props.inertia[2, 2] / SPEC_I[2] - 1
    assert residual > 0.10
    assert props.inertia[2, 2] > 1.7e-7 * 0.99
    # and the URDF table prints it
    from finger_rl.model import urdf

    table = urdf.mass_property_table(fg.PAPER_FINGER, "paper")
    distal_line = [
        line for line in table.splitlines() if line.strip().startswith("distal") and "I_zz" in line
    ]
    assert distal_line, table
    printed = float(distal_line[0].split("I_zz")[1].strip().rstrip("%"))
    mesh_residual = fg.PAPER_FINGER.mass_properties("mesh")[2].inertia[2, 2] / SPEC_I[2] - 1
    assert printed == pytest.approx(100 * mesh_residual, abs=0.006)


def test_distal_row_has_no_exact_frustum_within_bounds():
    """Independent of the fit: over a grid of end aspect ratios b/a within the bounds, the taper
    a1/a0 is fixed by l_c (which does not depend on the overall size) and then a0 by the mass;
    no such frustum within the bounds reaches Table 1's I_zz, so the residual belongs to the
    row, not to the optimizer."""
    row = fg.TABLE1[2]
    lo, hi = fg.FIT_SEMI_AXIS_BOUNDS
    klo, khi = fg.FIT_ASPECT_BOUNDS
    length = row.length

    def props(a0, k0, r, k1):
        return frustum.analytic_mass_properties(length, a0, k0 * a0, r * a0, k1 * r * a0, fg.DENSITY)

    best, found = np.inf, 0
    for k0 in np.linspace(klo, khi, 7):
        for k1 in np.linspace(klo, khi, 7):
            r_lo, r_hi = 0.05, 20.0  # l_c grows with the taper ratio a1/a0
            if not props(1e-3, k0, r_lo, k1).com[0] < row.lc < props(1e-3, k0, r_hi, k1).com[0]:
                continue
            for _ in range(45):
                r = math.sqrt(r_lo * r_hi)
                if props(1e-3, k0, r, k1).com[0] < row.lc:
                    r_lo = r
                else:
                    r_hi = r
            a0 = 1e-3 * math.sqrt(row.mass / props(1e-3, k0, r, k1).mass)  # mass ~ a0^2
            p = props(a0, k0, r, k1)
            assert p.mass == pytest.approx(row.mass, rel=1e-9) and p.com[0] == pytest.approx(row.lc, rel=1e-6)
            if lo <= a0 <= hi and lo <= r * a0 <= hi:
                found += 1
                best = min(best, p.inertia[2, 2])
    assert found > 10, "no frustum with the distal mass and l_c inside the bounds"
    assert best > 1.1 * row.izz


# -- inertia sources -------------------------------------------------------------------------------
@pytest.mark.parametrize("source", ["paper", "mesh"])
@pytest.mark.parametrize("s", SCALES)
def test_inertia_sources_are_physical(source, s):
    props = fg.paper_finger(s).mass_properties(source)
    for p in props:
        assert p.mass > 0
        inertia = p.inertia
        np.testing.assert_allclose(inertia, inertia.T, rtol=0, atol=1e-15 * np.abs(inertia).max())
        ev = np.linalg.eigvalsh(inertia)
        assert ev.min() > 0
        a, b, c = np.sort(ev)
        assert a + b >= c
        assert p.is_physical()


@pytest.mark.parametrize("s", SCALES)
def test_paper_source_is_table1_scaled(s):
    props = fg.paper_finger(s).mass_properties("paper")
    for i, p in enumerate(props):
        assert p.mass == pytest.approx(SPEC_M[i] * s**3, rel=1e-12)
        np.testing.assert_allclose(p.com, [SPEC_LC[i] * s, 0, 0], rtol=1e-12, atol=1e-18)
        assert p.inertia[2, 2] == pytest.approx(SPEC_I[i] * s**5, rel=1e-12)


@pytest.mark.parametrize("source", ["paper", "mesh"])
@pytest.mark.parametrize("s", [0.5, 0.9, 1.25, 2.0])
def test_scaling_law(source, s):
    unit = fg.paper_finger(1.0).mass_properties(source)
    scaled = fg.paper_finger(s).mass_properties(source)
    np.testing.assert_allclose(fg.paper_finger(s).lengths, SPEC_L * s, rtol=1e-14)
    for u, p in zip(unit, scaled, strict=True):
        assert p.mass == pytest.approx(u.mass * s**3, rel=1e-9)
        np.testing.assert_allclose(p.com, u.com * s, rtol=1e-9, atol=1e-12 * s)
        np.testing.assert_allclose(
            p.inertia, u.inertia * s**5, rtol=0, atol=1e-9 * np.abs(u.inertia).max() * s**5
        )


def test_inertia_source_errors():
    with pytest.raises(InertiaSourceError, match="unknown inertia source"):
        fg.PAPER_FINGER.mass_properties("table")
    assert fg.PAPER_FINGER.resolve_inertia(None) == "paper"
    custom = fg.Finger(phalanges=fg.PAPER_FINGER.phalanges)
    assert custom.resolve_inertia(None) == "mesh"
    with pytest.raises(InertiaSourceError, match="paper"):
        custom.resolve_inertia("paper")
    assert custom.table1_scaled() is None


def test_finger_needs_three_phalanges():
    with pytest.raises(AnthropometryError):
        fg.Finger(phalanges=fg.PAPER_FINGER.phalanges[:2])


# -- anthropometry files -----------------------------------------------------------------------------
GOOD_TOML = anthropometry_toml(
    "test finger",
    [(44.0, (6.0, 5.5), (9.0, 8.0)), (26.0, (5.0, 4.5), (7.0, 6.0)), (22.0, (4.0, 4.0), (5.0, 4.5))],
    density=1100.0,
    last_name="tip",
)


def test_load_anthropometry_valid(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text(GOOD_TOML)
    finger = fg.load_anthropometry(path)
    assert finger.name == "test finger"
    assert finger.density == 1100.0
    assert finger.default_inertia == "mesh"
    np.testing.assert_allclose(finger.lengths, [44e-3, 26e-3, 22e-3], rtol=1e-15)
    tip = finger.phalanges[2]
    assert tip.name == "tip"
    np.testing.assert_allclose(tip.dimensions, [22e-3, 4e-3, 4e-3, 5e-3, 4.5e-3], rtol=1e-15)
    props = finger.mass_properties()
    ref = frustum.analytic_mass_properties(22e-3, 4e-3, 4e-3, 5e-3, 4.5e-3, 1100.0)
    assert props[2].mass == pytest.approx(ref.mass, rel=1e-3)


@pytest.mark.parametrize(
    "text, match",
    [
        ("this is = = not toml", "not valid TOML"),
        (GOOD_TOML + "\ncolour = 'red'\n", "unknown keys"),
        (GOOD_TOML.replace('name = "tip"', 'name = "tip"\nwidth_mm = 3.0'), "unknown keys"),
        (GOOD_TOML.replace("length_mm = 22.0", ""), "missing"),
        (GOOD_TOML.split("[[phalanx]]\nname")[0], "three"),
        (GOOD_TOML.replace("length_mm = 44.0", "length_mm = -44.0"), "plausible"),
        (GOOD_TOML.replace("length_mm = 44.0", "length_mm = nan"), "finite"),
        (GOOD_TOML.replace("length_mm = 44.0", "length_mm = true"), "finite"),
        (GOOD_TOML.replace("length_mm = 44.0", 'length_mm = "44"'), "finite"),
        (GOOD_TOML.replace("[6.0, 5.5]", "[6.0]"), "in_plane"),
        (GOOD_TOML.replace("density = 1100.0", "density = 0.0"), "plausible"),
    ],
)
def test_load_anthropometry_bad(tmp_path, text, match):
    path = tmp_path / "f.toml"
    path.write_text(text)
    with pytest.raises(AnthropometryError, match=match) as info:
        fg.load_anthropometry(path)
    assert "\n" not in str(info.value).strip() or match == "not valid TOML"


def test_load_anthropometry_missing(tmp_path):
    with pytest.raises(AnthropometryError, match="not found"):
        fg.load_anthropometry(tmp_path / "nope.toml")
