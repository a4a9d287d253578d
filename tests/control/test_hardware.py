"""computed-torque-hw (finger_rl.control.hardware): it completes the nominal finger and one with a
delayed encoder and a lagging actuator at scale 1, deterministically; bad settings are one-line
errors; `finger-rl evaluate --controller computed-torque-hw` runs it in the env of its flags."""

from __future__ import annotations

import json

import numpy as np
import pytest

from finger_rl.cli.app import main
from finger_rl.control.hardware import HardwareComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.eval import evaluate as ev


@pytest.mark.parametrize(
    "options",
    [{}, {"observation_delay": 3, "action_lag": 10.0}],
    ids=["nominal", "delay3-lag10"],
)
def test_completes_at_scale_1_and_tracks_to_a_few_hundredths_of_a_mm(options):
    ctrl = HardwareComputedTorqueController(
        observation_delay=options.get("observation_delay", 0), action_lag=options.get("action_lag", 0.0)
    )
    first = ev.metrics(ev.rollout(ctrl, "linear", 1.0, **options))
    again = ev.metrics(ev.rollout(ctrl, "linear", 1.0, **options))  # reset by the rollout: the same episode
    assert first["completed"]
    assert first["waypoint_error_mm"]["mean"] < 0.02 and first["final_error_mm"] < 0.3
    assert again["waypoint_error_mm"] == first["waypoint_error_mm"]


def test_the_plain_computed_torque_fails_where_the_hardware_controller_does_not():
    """The bar means something: with a 10 ms lag the plain controller leaves the range."""
    from finger_rl.control.controllers import ComputedTorqueController

    plain = ev.metrics(ev.rollout(ComputedTorqueController(), "linear", 1.0, action_lag=10.0))
    assert not plain["completed"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"observation_delay": 11}, "observation_delay"),
        ({"observation_delay": 1.5}, "observation_delay"),
        ({"action_lag": -1.0}, "action_lag"),
        ({"action_lag": "slow"}, "action_lag"),
        ({"action_lag": 31.0}, "action_lag"),
    ],
)
def test_bad_settings_are_one_line_errors(kwargs, match):
    with pytest.raises(FingerRLError, match=match) as err:
        HardwareComputedTorqueController(**kwargs)
    assert "\n" not in str(err.value)


def test_cli_evaluate_controller_computed_torque_hw(tmp_path, capsys):
    argv = ["evaluate", "--controller", "computed-torque-hw", "--scale", "1", "--selector", "linear"]
    argv += ["--no-mixtures", "--observation-delay", "2", "--action-lag", "5", "--out", str(tmp_path)]
    assert main(argv) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    row = results["scales"]["1"]["linear"]
    assert row["completed"] and row["waypoint_error_mm"]["mean"] < 0.02
    assert results["finger"]["observation_delay"] == 2 and results["finger"]["action_lag"] == 5.0
    assert (tmp_path / "report.md").is_file() and "linear" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--action-lag", "40"], "action_lag"),
        (["--joint-friction", "0.01"], "joint_friction"),
        (["--pretrained"], "--controller"),
    ],
)
def test_cli_bad_hardware_flags_are_one_line_exit_2(extra, match, tmp_path, capsys):
    argv = ["evaluate", "--controller", "computed-torque-hw", "--scale", "1", "--out", str(tmp_path)]
    assert main(argv + extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0] and "Traceback" not in err[0]


def test_controller_output_is_an_action_in_range():
    ctrl = HardwareComputedTorqueController(action_lag=20.0)
    obs = np.concatenate([[1.0, 0.0], [np.pi / 2, 0.0, 0.0], np.zeros(3)])
    a = ctrl(obs)
    assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)
