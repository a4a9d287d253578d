"""finger_rl.learn.hardware: a tiny run of both stages end to end, seed-reproducible; the labels
make the policy's command the teacher's; the randomisation stays in the hardware set."""

import copy

import numpy as np
import pytest
import torch
from helpers import TINY_HARDWARE as TINY
from helpers import net_weights as weights

from finger_rl.agents import hardware_policy as hp
from finger_rl.errors import FingerRLError
from finger_rl.learn import hardware as hw
from finger_rl.learn import predictor as pr


def test_a_tiny_run_is_end_to_end_and_seed_reproducible(tmp_path):
    torch.set_num_threads(1)
    a = hw.train(hw.HardwareTrainConfig(seed=3, **TINY), log=lambda s: None)
    b = hw.train(hw.HardwareTrainConfig(seed=3, **TINY), log=lambda s: None)
    c = hw.train(hw.HardwareTrainConfig(seed=4, **TINY), log=lambda s: None)
    for x, y in zip(weights(a["policy"]), weights(b["policy"]), strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert any(not torch.equal(x, y) for x, y in zip(weights(a["policy"]), weights(c["policy"]), strict=True))
    # imitation moved the zero start
    assert a["imitation"].net.body[-1].weight.abs().max() > 0
    stages = a["stages"]
    assert stages["imitation"]["samples"] > 0 and stages["rl"]["updates"] > 0
    assert [c["round"] for c in stages["rl"]["checks"]] == [0, 1]  # the warm start, then each round
    assert stages["imitation"]["wall_s"] > 0 and stages["rl"]["wall_s"] > 0
    path = tmp_path / "hw.pt"
    a["policy"].save(path, stages=stages)
    loaded = hp.load(path)
    assert loaded.info["stages"]["rl"]["updates"] == stages["rl"]["updates"]


def test_the_labels_make_the_policy_command_the_teachers():
    """teacher_data's labels, given back as the residual to a memory that acts on them, give
    computed-torque-hw's commands step by step (where the label was not clipped to the reach)."""
    from finger_rl.control.hardware import HardwareComputedTorqueController
    from finger_rl.tasks import fleet

    case = {"selector": "linear", "observation_delay": 2, "action_lag": 8.0, "joint_friction": 1e-3}
    x, y, _ = hw.teacher_data([case], seed=0, horizon=40)
    assert x.shape == (40, len(hp.FEATURES)) and y.shape == (40, 3)
    reach = np.array(hp.RESIDUAL_SCALE)
    assert np.all(np.abs(y) <= reach + 1e-7) and np.abs(y).max() > 0  # (a float32 reach)
    batch = fleet.episodes([case], seed=0, horizon=40)
    teacher = HardwareComputedTorqueController(selector="linear", observation_delay=2, action_lag=8.0)
    memory = hp.HardwareMemory([1.0], [2], [8.0])
    checked = 0
    for k in range(40):
        memory.features(batch.obs)
        expected = teacher(batch.obs[0])
        command = copy.deepcopy(memory).command(y[k : k + 1])  # what the labels would command
        if np.all(np.abs(y[k]) < reach - 1e-9) and np.all(np.abs(expected) < 1.0):
            np.testing.assert_allclose(command[0], expected, rtol=0, atol=1e-9)
            checked += 1
        memory.commit(expected[None])  # the memory follows the teacher, as in teacher_data
        batch.step(expected[None])
    batch.env.close()
    assert checked >= 20


def test_the_randomisation_is_the_hardware_set():
    rng = np.random.default_rng(1)
    cases = [hw.hardware_case(rng) for _ in range(200)]
    delays = {c["observation_delay"] for c in cases}
    assert delays == set(range(6))
    assert all(0 <= c["action_lag"] <= 20 for c in cases)
    assert all(0.7 <= m <= 1.3 for c in cases for m in c["mass_factors"])
    assert all(0 <= f <= 5e-3 for c in cases for f in c["joint_friction"])
    assert any(c["gravity_angle"] != 0 for c in cases) and any(c["gravity_angle"] == 0 for c in cases)


def test_inertias_scale_with_the_masses_and_change_no_other_draw():
    plain = [hw.hardware_case(np.random.default_rng(3)) for _ in range(1)] + hw.validation_cases(3, 40)
    both = [hw.hardware_case(np.random.default_rng(3), inertias=True)] + hw.validation_cases(3, 40, True)
    for a, b in zip(plain, both, strict=True):
        assert "inertia_factors" not in a
        assert b["inertia_factors"] == b["mass_factors"]
        assert {k: v for k, v in b.items() if k != "inertia_factors"} == a
    assert any(len(set(b["inertia_factors"])) == 3 for b in both)
    assert pr.rl_config(inertias=True).inertias is True
    assert pr.rl_config().inertias is False and hw.HardwareTrainConfig().inertias is False


def test_bad_configs_are_one_line_errors():
    with pytest.raises(FingerRLError, match="inertias"):
        hw.HardwareTrainConfig(inertias="yes").check()
    with pytest.raises(FingerRLError, match="fingers"):
        hw.HardwareTrainConfig(fingers=0).check()
    with pytest.raises(FingerRLError, match="horizon"):
        hw.HardwareTrainConfig(horizon=2000).check()
    with pytest.raises(FingerRLError, match="learner"):
        hw.HardwareTrainConfig(learner="sac").check()


def test_keep_best_returns_the_best_checked_weights_and_every_learner_runs():
    """Each learner starts from the imitation weights; the kept policy is the checked one with the
    lowest validation score (the warm start when no round beats it), and its file loads."""
    torch.set_num_threads(1)
    cfg = hw.HardwareTrainConfig(seed=5, **{**TINY, "rl_batches": 2})
    result = hw.train(cfg, log=lambda s: None, learners=hw.LEARNERS)
    assert set(result["runs"]) == set(hw.LEARNERS)
    for name, run in result["runs"].items():
        scores = [c["score"] for c in run["checks"]]
        assert len(scores) == 3
        kept = hw.validate(run["policy"], hw.validation_cases(5, 2), 20)
        assert kept["score"] == pytest.approx(min(scores), abs=1e-9), name
    assert result["policy"] is result["runs"]["td3"]["policy"]


def test_the_goal_is_computed_torque_hws_validation_within_the_trackers_tolerance():
    bar = {"survived": 10, "score": 1.0}
    assert hw.goal_met({"survived": 10, "score": 1.1}, bar)
    assert not hw.goal_met({"survived": 10, "score": 1.11}, bar)
    assert not hw.goal_met({"survived": 9, "score": 0.5}, bar)
    assert hw.goal_met({"survived": 10, "score": 0.3}, {"survived": 10, "score": 0.26})  # +0.05 mm
