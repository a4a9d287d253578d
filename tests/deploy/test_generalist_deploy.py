"""The generalist ("pretrained") through export (TorchScript, ONNX, C) and serve: each exported
network, fed the inputs the policy itself built in a rollout, gives the torque the policy gave."""

import numpy as np
import pytest

import finger_rl
from finger_rl.agents.generalist import INPUTS, GeneralistPolicy
from finger_rl.deploy import backends, cbuild, cexport
from finger_rl.deploy import export as ex
from finger_rl.deploy.export_formats import load_exported, read_metadata
from finger_rl.deploy.torque_sources import GeneralistControl
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.env_checks import TORQUE_SCALE

STEPS = 60


@pytest.fixture(scope="module")
def rollout():
    """(network inputs (STEPS, n), torques (STEPS, 3) N m, observations) of the shipped generalist
    on a swing stream at scale 1.1, step by step through the env."""
    policy = finger_rl.load_policy("pretrained")
    assert isinstance(policy, GeneralistPolicy)
    env = FingerTrajectoryEnv(selector="swing", scale=1.1)
    obs, _ = env.reset(seed=0)
    policy.reset(scale=1.1)
    inputs, torques, observations = [], [], []
    for _ in range(STEPS):
        observations.append(obs)
        action = policy(obs)
        inputs.append(policy.last_input.copy())
        torques.append(TORQUE_SCALE * action)
        obs, *_ = env.step(action)
    return np.array(inputs, np.float32), np.array(torques), np.array(observations)


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_exported_network_reproduces_the_policy(tmp_path, rollout, fmt):
    pytest.importorskip("onnxruntime") if fmt == "onnx" else None
    inputs, torques, _ = rollout
    # the faster one
    result = ex.export_policy(
        "pretrained", fmt, tmp_path / f"g.{fmt}", exporter="torchscript" if fmt == "onnx" else None
    )
    assert result.max_abs_diff_nm <= ex.TOLERANCE_NM
    meta = read_metadata(result.path)
    assert meta["input_names"] == list(INPUTS) and meta["config"] == "generalist"
    assert f"(N, {len(INPUTS)})" in meta["input"]
    np.testing.assert_allclose(load_exported(result.path)(inputs), torques, atol=1e-6, rtol=0)


def test_c_export_of_the_generalist_names_its_inputs_and_agrees(tmp_path, rollout):
    if cbuild.find_compiler() is None:
        pytest.skip("no C compiler")
    inputs, torques, _ = rollout
    result = cexport.export_c("pretrained", tmp_path / "c", compile_check=False)
    header = result.header.read_text()
    assert f"#define FINGER_POLICY_OBS_DIM {len(INPUTS)}" in header
    assert f"obs[{len(INPUTS) - 1}]  {INPUTS[-1]}" in header and "network_input" in header
    got = cbuild.run_harness(cbuild.build_harness(tmp_path / "c", tmp_path), inputs)
    assert np.abs(got - torques).max() <= cexport.TOLERANCE_NM
    assert np.abs(torques).max() > 0.005  # real torques, not zeros


def test_serve_control_gives_the_policys_torque_and_restarts_each_cycle(rollout):
    _, torques, observations = rollout
    backend, policy, _ = backends.make_backend("pretrained", "torch")
    control = GeneralistControl(backend, policy, 1.1)
    dt = 1e-3
    for cycle in range(2):  # the second cycle starts again from the policy's reset
        for k, obs in enumerate(observations[:20]):
            tau = control.torque(obs[2:5], obs[5:8], tuple(obs[:2]), (k + 0.5) * dt)
            np.testing.assert_allclose(tau, torques[k], atol=1e-6, rtol=0, err_msg=f"cycle {cycle} step {k}")
    # the loop then holds
    assert np.all(np.isnan(control.torque(np.full(3, np.nan), np.zeros(3), (1.0, 0.0), 0.0205)))


def random_base_inputs(n=600, seed=5):
    """Network inputs (n, 28) float32 spanning what the base sees: angles over the range and 10 %
    beyond, velocities to +-20 rad/s, sizes 0.9-1.25 (five, each chain built once), a reference
    near the state for half the rows (the computed torque unsaturated) and anywhere for the rest
    (saturated), disturbance estimates to +-0.5."""
    from finger_rl.model import finger as fg

    rng = np.random.default_rng(seed)
    x = np.zeros((n, len(INPUTS)))
    span = fg.JOINT_UPPER - fg.JOINT_LOWER
    x[:, 2:5] = rng.uniform(fg.JOINT_LOWER - 0.1 * span, fg.JOINT_UPPER + 0.1 * span, (n, 3))
    x[:, 5:8] = rng.uniform(-20, 20, (n, 3))
    x[:, 8] = rng.choice(rng.uniform(0.9, 1.25, 5), n)
    near = np.arange(n) < n // 2
    x[:, 13:16] = np.where(
        near[:, None],
        x[:, 2:5] + rng.normal(0, 1e-3, (n, 3)),
        rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (n, 3)),
    )
    x[:, 16:19] = np.where(
        near[:, None], x[:, 5:8] + rng.normal(0, 0.05, (n, 3)), rng.uniform(-20, 20, (n, 3))
    )
    x[:, 19:22] = np.where(near[:, None], rng.normal(0, 5, (n, 3)), rng.uniform(-2000, 2000, (n, 3)))
    x[:, 25:28] = rng.uniform(-0.5, 0.5, (n, 3))
    return x.astype(np.float32)


def demonstrator_base(x, kind):
    """demonstrator.computed_torque (+ the disturbance estimate) on the nominal chains at the rows'
    sizes, in float64: the base as the policy's teacher defines it."""
    from finger_rl.control.demonstrator import computed_torque
    from finger_rl.sim.chain import ChainBatch

    x = x.astype(float)
    action = computed_torque(
        ChainBatch(x[:, 8]), x[:, 2:5], x[:, 5:8], (x[:, 13:16], x[:, 16:19], x[:, 19:22])
    )
    return action + x[:, 25:28] if kind == "computed-torque+disturbance" else action


@pytest.mark.parametrize("kind", ["computed-torque", "computed-torque+disturbance"])
def test_the_exports_base_is_the_demonstrators_computed_torque(kind):
    import torch

    from finger_rl.deploy import residual

    x = random_base_inputs()
    want = demonstrator_base(x, kind)
    # both regimes: unsaturated near the reference, at the limit (0.9) far from it
    ct = demonstrator_base(x, "computed-torque")
    assert (
        np.abs(ct[: len(x) // 2, 0]).max() < 0.9
        and np.isclose(np.abs(ct[len(x) // 2 :]), [0.9, 0.54, 0.315]).any(1).mean() > 0.5
    )
    for dtype in (torch.float64, torch.float32):  # the TorchScript/ONNX base, and the C's numpy twin
        with torch.no_grad():
            got = (
                residual.ComputedTorqueBase(residual.base_parameters(kind), dtype)(torch.from_numpy(x))
                .double()
                .numpy()
            )
        assert TORQUE_SCALE * np.abs(got - want).max() <= 1e-5, dtype


@pytest.fixture(scope="module")
def zero_residual_c(tmp_path_factory):
    """The C export of a small residual generalist whose network outputs exactly 0: its torque is
    the base's."""
    import torch

    from finger_rl.agents import generalist as gen

    folder = tmp_path_factory.mktemp("zero-residual")
    actor = gen.Actor.fitted((8, 8), random_base_inputs(64, seed=1), base="computed-torque+disturbance")
    with torch.no_grad():
        actor.net[-1].weight.zero_()
        actor.net[-1].bias.zero_()
    path = folder / "zero.pt"
    gen.save(path, actor, {"config": {}})
    result = cexport.export_c(path, folder / "c", compile_check=False)
    return folder, result


def test_the_c_base_is_the_demonstrators_computed_torque(zero_residual_c):
    if cbuild.find_compiler() is None:
        pytest.skip("no C compiler")
    folder, result = zero_residual_c
    x = random_base_inputs(seed=9)
    got = cbuild.run_harness(cbuild.build_harness(folder / "c", folder), x)
    want = TORQUE_SCALE * np.clip(demonstrator_base(x, "computed-torque+disturbance"), -1, 1)
    assert np.abs(got - want).max() <= cexport.TOLERANCE_NM
    assert np.abs(want).max() > 0.05
    header = result.header.read_text()
    assert "clip(actor(obs) + base(obs), -1, 1)" in header and "obs[8]^5" in header
    for flags in (cbuild.C_FLAGS, ("-std=c99", "-O3", "-march=native")):
        needed = cbuild.undefined_symbols(cbuild.build_object(folder / "c", folder, flags))
        if needed is not None:  # the base adds libm's cosf, nothing else (no GNU sincosf either)
            assert set(needed) <= {"tanhf", "expf", "cosf"}, (flags, needed)


def test_a_non_residual_generalist_exports_its_actor_alone():
    import torch

    from finger_rl.agents import generalist as gen
    from finger_rl.deploy import csource
    from finger_rl.deploy import network as nw

    actor = gen.Actor.fitted((8,), random_base_inputs(64, seed=2))
    net = nw.read_actor(actor, TORQUE_SCALE, list(INPUTS))
    assert net.base is None and "base_action" not in csource.source_text(net)
    x = random_base_inputs(50, seed=3)
    with torch.no_grad():
        alone = TORQUE_SCALE * np.clip(actor(torch.from_numpy(x)).double().numpy(), -1, 1)
    np.testing.assert_allclose(nw.torch_torque(actor, x, TORQUE_SCALE), alone, atol=1e-12, rtol=0)
    np.testing.assert_allclose(nw.torque(net, x), alone, atol=1e-6, rtol=0)
