"""finger_rl.learn.hardware on the plain computed-torque base: a tiny run with DAgger rounds and
every learner, seed-reproducible; the labels make the policy's command the teacher's; a teacher
that follows another controller's commands keeps their lag state."""

import numpy as np
import pytest
import torch
from helpers import TINY_HARDWARE
from helpers import net_weights as weights

from finger_rl.agents import hardware_policy as hp
from finger_rl.control.hardware import HardwareComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.learn import hardware as hw
from finger_rl.sim.actuator import lag_gain
from finger_rl.tasks import fleet

TINY = {**TINY_HARDWARE, "base": "computed-torque", "dagger_batches": 1}


def test_a_tiny_run_with_dagger_is_end_to_end_and_seed_reproducible(tmp_path):
    torch.set_num_threads(1)
    a = hw.train(hw.HardwareTrainConfig(seed=3, **TINY), log=lambda s: None, learners=hw.LEARNERS)
    b = hw.train(hw.HardwareTrainConfig(seed=3, **TINY), log=lambda s: None, learners=hw.LEARNERS)
    c = hw.train(hw.HardwareTrainConfig(seed=4, **TINY), log=lambda s: None)
    for name in hw.LEARNERS:
        pa, pb = a["runs"][name]["policy"], b["runs"][name]["policy"]
        assert pa.base == "computed-torque"
        for x, y in zip(weights(pa), weights(pb), strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert any(not torch.equal(x, y) for x, y in zip(weights(a["policy"]), weights(c["policy"]), strict=True))
    stages = a["stages"]["imitation"]
    assert len(stages["dagger"]) == 1 and stages["samples"] > stages["teacher_samples"] > 0
    assert a["imitation"].net.body[-1].weight.abs().max() > 0
    path = tmp_path / "ct.pt"
    a["policy"].save(path, stages=a["stages"])
    assert hp.load(path).base == "computed-torque"


def test_the_labels_make_the_policy_command_the_teachers():
    case = {"selector": "sinusoidal", "observation_delay": 3, "action_lag": 10.0, "joint_friction": 1e-3}
    x, y, _ = hw.teacher_data([case], seed=0, horizon=40, base="computed-torque")
    assert x.shape == (40, len(hp.CT_FEATURES)) and y.shape == (40, 3)
    reach = np.array(hp.CT_REACH)
    batch = fleet.episodes([case], seed=0, horizon=40)
    teacher = HardwareComputedTorqueController(selector="sinusoidal", observation_delay=3, action_lag=10.0)
    memory = hp.ComputedTorqueMemory([1.0], [3], [10.0])
    checked = 0
    for k in range(40):
        memory.features(batch.obs)
        expected = teacher(batch.obs[0])
        command = np.clip(memory.base + y[k], -1.0, 1.0)  # what memory.command sends for the label
        if np.all(np.abs(y[k]) < reach - 1e-9):  # (not clipped to the reach)
            np.testing.assert_allclose(command[0], expected, rtol=0, atol=1e-12)
            checked += 1
        memory.commit(expected[None])  # the memory follows the teacher, as in teacher_data
        batch.step(expected[None])
    batch.env.close()
    assert checked >= 30


def test_a_following_teacher_keeps_the_lag_state_of_the_commands_sent():
    """follow(): the teacher's applied torque is the told lag filter over the commands actually
    sent, and following its own command changes nothing."""
    teacher, twin = (
        HardwareComputedTorqueController(selector="linear", observation_delay=2, action_lag=10.0)
        for _ in range(2)
    )
    obs = np.array([0.0, 1.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    alpha, applied = lag_gain(10.0), np.zeros(3)
    for _ in range(6):
        own = teacher(obs)
        np.testing.assert_array_equal(own, twin(obs))
        twin.follow(own)  # its own command: no change
        sent = rng.uniform(-1, 1, 3)
        teacher.follow(sent)
        twin.follow(sent)
        applied = applied + alpha * (0.1 * sent - applied)
    np.testing.assert_allclose(teacher._applied, applied, rtol=0, atol=1e-15)


def test_bad_configs_are_one_line_errors():
    with pytest.raises(FingerRLError, match="base must be one of") as err:
        hw.HardwareTrainConfig(base="pid").check()
    assert "\n" not in str(err.value)
    with pytest.raises(FingerRLError, match="dagger_batches"):
        hw.HardwareTrainConfig(dagger_batches=-1).check()
