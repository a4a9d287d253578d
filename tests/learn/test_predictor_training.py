"""finger_rl.learn.predictor: a tiny run of both stages is seed-reproducible, RL does not move the
predictor, the file loads as the policy, and bad settings are one-line errors (exit 2 on the CLI)."""

import numpy as np
import pytest
import torch

import finger_rl
from finger_rl.agents import hardware_policy as hp
from finger_rl.errors import FingerRLError
from finger_rl.learn import hardware as hw
from finger_rl.learn import predictor as pr

RL = dict(
    base=hp.PREDICTED_BASE,
    teacher_batches=0,
    fingers=2,
    horizon=20,
    rl_batches=1,
    batch_size=16,
    critic_warmup=4,
    updates_per_step=1,
    validation_fingers=2,
    validation_horizon=60,  # (past the first 40 ms waypoint: the checks score)
)


def tiny(seed):
    return pr.PredictorTrainConfig(
        seed=seed,
        fingers=2,
        horizon=40,
        smith_batches=1,
        rounds=1,
        first_updates=20,
        round_updates=10,
        batch_size=32,
        rl=hw.HardwareTrainConfig(seed=seed, **RL),
    )


def test_a_tiny_run_is_seed_reproducible_and_rl_leaves_the_predictor(tmp_path):
    torch.set_num_threads(1)
    quiet = dict(log=lambda s: None, learners=pr.LEARNERS)
    a, b = pr.train(tiny(3), **quiet), pr.train(tiny(3), **quiet)
    c = pr.train(tiny(4), log=lambda s: None, learners=())
    for name in pr.LEARNERS:
        sa, sb = a["runs"][name]["policy"].net.state_dict(), b["runs"][name]["policy"].net.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
        warm = a["predictor"].net.predictor.state_dict()
        kept = a["runs"][name]["policy"].net.predictor.state_dict()
        assert all(torch.equal(warm[k], kept[k]) for k in warm)  # RL trains the residual alone
    fitted = a["predictor"].net.predictor.state_dict()
    other = c["predictor"].net.predictor.state_dict()
    assert any(not torch.equal(fitted[k], other[k]) for k in fitted)
    assert c["policy"] is c["predictor"] and c["runs"] == {}
    assert a["stages"]["predictor"]["rounds"][0]["samples"] > 0
    path = tmp_path / "p.pt"
    a["policy"].save(path, stages=a["stages"])
    loaded = finger_rl.load_policy(path)
    assert loaded.base == hp.PREDICTED_BASE and loaded.info["stage"] == "predictor+td3"


def test_rl_updates_move_the_residual_and_never_the_predictor():
    """The predictor's weights are buffers: no optimiser or soft update sees them."""
    torch.manual_seed(0)
    net = hp.ResidualNet(base=hp.PREDICTED_BASE)
    names = {n for n, _ in net.named_parameters()}
    assert names and not any(n.startswith("predictor.") for n in names)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    agent = hw.make_agent("td3", hw.HardwareTrainConfig(**RL), net)
    rng = np.random.default_rng(0)
    n, f = 64, net.n_inputs
    for _ in range(20):
        batch = (
            rng.normal(size=(n, f)).astype(np.float32),
            (rng.uniform(-1, 1, (n, 3)) * np.array(hp.PREDICTED_REACH)).astype(np.float32),
            rng.normal(size=(n, 1)).astype(np.float32),
            rng.normal(size=(n, f)).astype(np.float32),
            np.zeros((n, 1), np.float32),
        )
        agent.update(batch, (batch[0], np.zeros((n, 3), np.float32)), update_actor=True)
    after = net.state_dict()
    assert not torch.equal(before["body.4.weight"], after["body.4.weight"])
    for key in (k for k in before if k.startswith("predictor.")):
        assert torch.equal(before[key], after[key]), key
        assert torch.equal(agent.actor_target.state_dict()[key], before[key]), key


@pytest.mark.parametrize(
    "change, message",
    [
        ({"rounds": -1}, "rounds must be at least 0"),
        ({"fingers": 0}, "fingers must be at least 1"),
        ({"hidden": ()}, "hidden must be"),
        ({"hidden": ("a",)}, "hidden must be"),
        ({"horizon": 0}, "horizon must be in"),
        ({"lr": float("nan")}, "lr must be > 0"),
        ({"rl": hw.HardwareTrainConfig()}, "rl.base must be"),
    ],
)
def test_bad_settings_are_one_line_errors(change, message):
    cfg = tiny(0)
    for k, v in change.items():
        setattr(cfg, k, v)
    with pytest.raises(FingerRLError, match=message) as err:
        pr.train(cfg, log=lambda s: None)
    assert "\n" not in str(err.value)


def test_the_teacher_trainer_refuses_this_base_and_the_cli_exits_2(tmp_path, capsys):
    with pytest.raises(FingerRLError, match="has no teacher"):
        hw.HardwareTrainConfig(base=hp.PREDICTED_BASE).check()
    with pytest.raises(FingerRLError, match="learner must be one of td3, ddpg"):
        pr.train(tiny(0), log=lambda s: None, learners=("sac",))
    with pytest.raises(FingerRLError, match="has no teacher labels"):
        hp.PredictedMemory([1.0], [0], [0.0]).label(np.zeros((1, 3)), hp.PREDICTED_REACH)
    assert pr.main(["--out", str(tmp_path / "out"), "--rounds", "-1"]) == 2
    assert capsys.readouterr().out.strip() == "error: rounds must be at least 0, got -1"


def test_write_run_saves_each_policy_with_its_stages_and_the_stages_file(tmp_path, capsys):
    import json

    stages = {"predictor": {"wall_s": 1.25, "samples": 3}}
    policies = {
        "predictor.pt": hp.HardwarePolicy.base_only(hp.PREDICTED_BASE),
        "policy.pt": hp.HardwarePolicy(),
    }
    hw.write_run(tmp_path, policies, stages)
    for name, policy in policies.items():
        loaded = hp.load(tmp_path / name)
        assert loaded.base == policy.base and loaded.info["stages"] == stages
    assert json.loads((tmp_path / "stages.json").read_text()) == stages
    assert json.loads(capsys.readouterr().out) == {"predictor": 1.2}
