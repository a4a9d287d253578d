"""The paper's figures: the series handed to the plotting code equal the rollouts' arrays in
the figure units (mm, N mm, rad, rad/s), the desired curves are SPEC's, the drawing draws
exactly those series, and `finger-rl figures RUN_DIR` writes one PNG per figure."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import SPEC_L, spec_desired_joints, spec_fingertip

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.eval import figures

FIGURES = [
    "fig02_fingertip_paths",
    "fig03_joint_torques",
    "fig04_joint_angles",
    "fig05_joint_velocities",
    "fig06_mixture_M2575",
    "fig07_mixture_M5050",
    "fig08_mixture_M7525",
    "fig09_fingertip_xy",
    "fig10_torque_j1_scales",
]
SPEC_WEIGHTS = {
    "sinusoidal": (1.0, 0.0),
    "linear": (0.0, 1.0),
    "M2575": (0.25, 0.75),
    "M5050": (0.5, 0.5),
    "M7525": (0.75, 0.25),
}


@pytest.fixture(scope="module")
def rollouts():
    return figures.rollouts_for_figures(ComputedTorqueController(), scales=(0.9, 1.1, 1.25))


@pytest.fixture(scope="module")
def data(rollouts):
    return {f.name: f for f in figures.figure_data(rollouts)}


def series(panel, label):
    (s,) = [s for s in panel.series if s.label == label]
    return s


def test_one_figure_per_paper_figure(data):
    assert list(data) == FIGURES


def test_fig2_paths_are_the_rollout_fingertip_in_mm(rollouts, data):
    for panel, sel in zip(data["fig02_fingertip_paths"].panels, ("sinusoidal", "linear"), strict=True):
        ro = rollouts[(sel, 1.0)]
        tip = series(panel, "fingertip")
        np.testing.assert_array_equal(tip.x, ro["fingertip"][:, 0] * 1e3)
        np.testing.assert_array_equal(tip.y, ro["fingertip"][:, 1] * 1e3)
        points = series(panel, f"desired points ({sel})")
        t = np.arange(40, 1001, 40) / 1000  # SPEC's 25 waypoint instants
        spec = spec_fingertip(spec_desired_joints(*SPEC_WEIGHTS[sel], t)[0], SPEC_L) * 1e3
        np.testing.assert_allclose(np.c_[points.x, points.y], spec, atol=1e-9)
        assert panel.xlabel == "x (mm)" and panel.ylabel == "y (mm)"


def test_fig3_torques_in_nmm(rollouts, data):
    panels = data["fig03_joint_torques"].panels
    assert len(panels) == 6
    for i, panel in enumerate(panels):
        ro = rollouts[(("sinusoidal", "linear")[i // 3], 1.0)]
        s = series(panel, "achieved")
        np.testing.assert_array_equal(s.x, ro["time"])
        np.testing.assert_array_equal(s.y, ro["torque"][:, i % 3] * 1e3)
        assert panel.ylabel == "torque (N mm)"
        # the reference: inverse dynamics on the desired path; the computed-torque controller
        # tracks it, so between its start transient and its braking at the range edge (the
        # last ms) the two agree within half a N mm
        d = series(panel, "inverse dynamics on the desired path")
        late = (ro["time"] > 0.05) & (ro["time"] < 0.99)
        np.testing.assert_allclose(np.interp(ro["time"][late], d.x, d.y), s.y[late], atol=0.5)


@pytest.mark.parametrize(
    "name, key, unit", [("fig04_joint_angles", "q", "rad"), ("fig05_joint_velocities", "v", "rad/s")]
)
def test_fig4_5_angles_and_velocities(rollouts, data, name, key, unit):
    for i, panel in enumerate(data[name].panels):
        sel = ("sinusoidal", "linear")[i // 3]
        ro = rollouts[(sel, 1.0)]
        s = series(panel, "achieved")
        np.testing.assert_array_equal(s.x, ro["time"])
        np.testing.assert_array_equal(s.y, ro[key][:, i % 3])
        assert panel.ylabel.endswith(f"({unit})")
        d = series(panel, "desired")
        spec = spec_desired_joints(*SPEC_WEIGHTS[sel], d.x)[0 if key == "q" else 1][:, i % 3]
        np.testing.assert_allclose(d.y, spec, atol=1e-12)


@pytest.mark.parametrize("number, mix", [(6, "M2575"), (7, "M5050"), (8, "M7525")])
def test_fig6_8_mixtures(rollouts, data, number, mix):
    fig = data[f"fig{number:02d}_mixture_{mix}"]
    ro = rollouts[(mix, 1.0)]
    path = fig.panels[0]
    np.testing.assert_array_equal(series(path, "fingertip").x, ro["fingertip"][:, 0] * 1e3)
    t = np.arange(40, 1001, 40) / 1000
    for other in (mix, "sinusoidal", "linear"):  # Table 2 compares each mix with all three
        label = f"desired points ({mix})" if other == mix else f"{other} points"
        p = series(path, label)
        spec = spec_fingertip(spec_desired_joints(*SPEC_WEIGHTS[other], t)[0], SPEC_L) * 1e3
        np.testing.assert_allclose(np.c_[p.x, p.y], spec, atol=1e-9)
    for j, panel in enumerate(fig.panels[1:]):
        np.testing.assert_array_equal(series(panel, "achieved").y, ro["q"][:, j])


def test_fig9_fingertip_xy_over_time(rollouts, data):
    panels = data["fig09_fingertip_xy"].panels
    for i, panel in enumerate(panels):
        ro = rollouts[(("sinusoidal", "linear")[i // 2], 1.0)]
        s = series(panel, "achieved")
        np.testing.assert_array_equal(s.x, ro["time"])
        np.testing.assert_array_equal(s.y, ro["fingertip"][:, i % 2] * 1e3)
        assert panel.ylabel == f"{'xy'[i % 2]} (mm)"


def test_fig10_joint1_torque_by_scale(rollouts, data):
    panels = data["fig10_torque_j1_scales"].panels
    for panel, sel in zip(panels, ("sinusoidal", "linear"), strict=True):
        for k in (0.9, 1.1, 1.25):
            ro = rollouts[(sel, k)]
            assert ro["scale"] == k
            np.testing.assert_array_equal(series(panel, f"scale {k:g}").y, ro["torque"][:, 0] * 1e3)
            assert series(panel, f"scale {k:g}, inverse dynamics").kind == "desired"
        assert not any("scale 1," in s.label or s.label == "scale 1" for s in panel.series)


def test_drawing_draws_exactly_the_series(data):
    for fig in data.values():
        mpl = figures.draw(fig)
        axes = [ax for ax in mpl.axes if ax.get_visible()]
        assert len(axes) == len(fig.panels)
        for ax, panel in zip(axes, fig.panels, strict=True):
            lines = ax.get_lines()
            assert [ln.get_label() for ln in lines] == [s.label for s in panel.series]
            for ln, s in zip(lines, panel.series, strict=True):
                np.testing.assert_array_equal(ln.get_xdata(), s.x)
                np.testing.assert_array_equal(ln.get_ydata(), s.y)
            assert ax.get_xlabel() == panel.xlabel and ax.get_ylabel() == panel.ylabel


def _run_dir(tmp_path):
    """A run directory holding an (untrained) policy file: plumbing, not quality."""
    from finger_rl.agents import make_actor
    from finger_rl.learn.config import load_config

    c = load_config("fast")
    run = tmp_path / "run"
    run.mkdir()
    torch.save(
        {"format": "finger_rl/policy-v1", "actor": make_actor(c).state_dict(), "config": c.to_dict()},
        run / "best.pt",
    )
    return run


def test_cli_writes_one_png_per_figure_into_the_run(tmp_path, capsys):
    from finger_rl.cli import app as cli

    run = _run_dir(tmp_path)
    assert cli.main(["figures", str(run), "--scale", "1.1"]) == 0
    out = capsys.readouterr().out
    for name in FIGURES:
        png = run / f"{name}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"wrote {png}" in out
    assert not list(run.glob(".*.tmp"))  # atomic writes leave no temporaries


@pytest.mark.parametrize(
    "args, message",
    [
        (["/no/such/run"], "no run directory or checkpoint"),
        (["--controller", "computed-torque", "--out", "/proc/no-such-dir"], "cannot write"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(args, message, capsys):
    from finger_rl.cli import app as cli

    assert cli.main(["figures", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
