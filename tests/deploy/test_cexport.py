"""The C export (finger_rl/deploy/): compiled with the system C compiler, run through a text
harness on 1000 observations, against the torch policy from finger_rl.load_policy.

Compiles once per exported policy (module fixtures). Skipped, with the reason, where there is
no C compiler ($CC or `cc` on PATH)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import torch
from conftest import run_cli

import finger_rl
from finger_rl.deploy import cbuild, cexport
from finger_rl.deploy import network as nw
from finger_rl.errors import ExportError, OutputError
from finger_rl.io import atomic_write_all, atomic_write_texts
from finger_rl.learn.config import load_config

TORQUE_SCALE = 0.1  # N m per unit action (SPEC: the actor's x0.1)
DECLARATION = "void finger_policy(const float obs[FINGER_POLICY_OBS_DIM], float torque_Nm[3]);"

pytestmark = pytest.mark.skipif(
    cbuild.find_compiler() is None, reason="no C compiler: set $CC or put `cc` on PATH"
)


def reference_torque(policy, obs):
    """0.1 x the load_policy actor's action on its own input, clipped as the env applies it."""
    with torch.no_grad():
        action = policy.actor(torch.as_tensor(obs)).double().numpy()
    return TORQUE_SCALE * np.clip(action, -1.0, 1.0)


def observations(dim, n=1000, seed=7):
    """Observations independent of the export's own check set: selectors on the simplex,
    angles over the range and 10 % beyond, velocities to +-20 rad/s, scales 0.9-1.25."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0, 1, n)
    lo, hi = np.array([np.pi / 2, 0, 0]), np.array([np.pi, np.pi / 2, np.pi / 2])
    q = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), (n, 3))
    cols = [w[:, None], 1 - w[:, None], q, rng.uniform(-20, 20, (n, 3))]
    if dim > 8:
        cols.append(rng.uniform(0.9, 1.25, (n, dim - 8)))
    return np.concatenate(cols, axis=1).astype(np.float32)


def fresh_policy_file(folder, name, **fields):
    """A policy file holding a fresh actor of the `fast` config with `fields` changed, its
    weights redrawn wide (N(0, 1.5 / fan_in)) so the torques span the whole tanh range."""
    config = dataclasses.replace(load_config("fast"), **fields).validate()
    from finger_rl.agents import make_actor

    torch.manual_seed(3)
    actor = make_actor(config)
    with torch.no_grad():
        for m in actor.modules():
            if isinstance(m, torch.nn.Linear):
                m.weight.normal_(0.0, (1.5 / m.in_features) ** 0.5)
                m.bias.normal_(0.0, 0.1)
    path = folder / f"{name}.pt"
    torch.save(
        {"format": "finger_rl/policy-v1", "actor": actor.state_dict(), "config": config.to_dict()}, path
    )
    return path


@pytest.fixture(scope="module")
def specialist_c(tmp_path_factory):
    """The interface as written, for the paper-shaped actor: `finger-rl export specialist --format c
    --out DIR` (`--pretrained`, the generalist, is in tests/deploy/test_generalist_deploy.py)."""
    out = tmp_path_factory.mktemp("c32")
    run = run_cli("export", "specialist", "--format", "c", "--out", out)
    assert run.returncode == 0, run.stderr
    return out, run.stdout, cbuild.build_harness(out, tmp_path_factory.mktemp("c32-build"))


KINDS = {
    "sac-mean": dict(algo="sac"),
    "observe-scale": dict(observe_scale=True),
    "td3-no-observation-norm": dict(algo="td3", observation_norm=False, action_scale=(1.0, 1.0, 1.0)),
}  # the shipped specialist is the fourth kind: DDPG with observation_norm


@pytest.fixture(scope="module", params=sorted(KINDS))
def fresh_c(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(request.param)
    path = fresh_policy_file(folder, request.param, **KINDS[request.param])
    result = cexport.export_c(path, folder / "c", compile_check=False)  # the test compiles it itself
    return path, result, cbuild.build_harness(folder / "c", folder)


def test_specialist_interface_and_agreement(specialist_c):
    out, stdout, exe = specialist_c
    header = (out / "finger_policy.h").read_text()
    assert "#define FINGER_POLICY_OBS_DIM 8" in header
    assert DECLARATION in header
    assert "max |C - torch policy x 0.1|" in stdout
    policy = finger_rl.load_policy("specialist")
    obs = observations(8)
    got = cbuild.run_harness(exe, obs)
    assert np.abs(got - reference_torque(policy, obs)).max() <= 1e-5
    # the Policy API (numpy, float64 in) agrees too, x 0.1
    assert np.abs(got - TORQUE_SCALE * np.clip(policy(obs.astype(float)), -1, 1)).max() <= 1e-5
    assert np.abs(got).max() > 0.01  # real torques, not zeros


def test_header_states_layout_sizes_and_m7_estimate(specialist_c):
    header = (specialist_c[0] / "finger_policy.h").read_text()
    for i, word in enumerate(
        ("w_s", "w_l", "theta1", "theta2", "theta3", "theta_dot1", "theta_dot2", "theta_dot3")
    ):
        assert re.search(rf"obs\[{i}\]\s+{word}\b", header), word
    macs = (
        2 * 8 + 8 * 4 + 4 * 4 + 10 * 256 + 256 * 256 + 256 * 128 + 128 * 32 + 32 * 3
    )  # the paper's actor, counted here
    assert f"{macs} multiply-accumulates" in header
    params = macs + 8 + 4 + 4 + 256 + 256 + 128 + 32 + 3
    assert f"{params} parameters" in header
    assert f"{4 * params + 4 * (3 + 16)} bytes of const data" in header  # + action scale, centre, spread
    assert re.search(r"Cortex-M7 @ 600 MHz, estimated by count: \d+ cycles = \d+ us per call", header)
    assert "cycles per multiply-accumulate" in header and "tanhf" in header


@pytest.mark.parametrize(
    "flags", [cbuild.C_FLAGS, ("-std=c99", "-O3", "-march=native")], ids=["O2", "O3-native"]
)
def test_c_is_dependency_free(specialist_c, tmp_path, flags):
    obj = cbuild.build_object(specialist_c[0], tmp_path, flags)
    needed = cbuild.undefined_symbols(obj)
    if needed is None:
        pytest.skip("no nm to list the object's symbols")
    assert set(needed) <= {"tanhf", "expf"}, needed  # no memcpy/memset inserted by the optimiser either
    source = (specialist_c[0] / "finger_policy.c").read_text()
    assert "malloc" not in source and "#include <math.h>" in source
    assert re.findall(r"#include [<\"](\S+)[>\"]", source) == ["finger_policy.h", "math.h"]


def test_fresh_actor_of_each_kind_agrees(fresh_c):
    path, result, exe = fresh_c
    policy = finger_rl.load_policy(path)
    dim = policy.actor.norm.center.numel()
    assert result.network.obs_dim == dim
    header = result.header.read_text()
    assert f"#define FINGER_POLICY_OBS_DIM {dim}" in header and DECLARATION in header
    obs = observations(dim)
    got = cbuild.run_harness(exe, obs)
    want = reference_torque(policy, obs)
    assert np.abs(got - want).max() <= 1e-5
    assert (
        np.abs(want).max() > 0.05
    )  # the wide weights reach the torque limits: the check covers the tanh range
    if policy.observe_scale:  # the Policy API appends its scale: the C's 9th input is that
        policy.scale = 1.1
        obs[:, 8] = 1.1
        assert (
            np.abs(
                cbuild.run_harness(exe, obs) - TORQUE_SCALE * np.clip(policy(obs[:, :8].astype(float)), -1, 1)
            ).max()
            <= 1e-5
        )


def test_sac_exports_the_mean_action(tmp_path):
    policy = finger_rl.load_policy(fresh_policy_file(tmp_path, "sac", algo="sac"))
    net = nw.read_actor(policy.actor, TORQUE_SCALE)
    assert net.kind == "sac-mean" and net.trunk[-1].n_out == 3  # the mean rows of the (mean, log-std) head
    obs = observations(8, n=50)
    assert (
        np.abs(nw.torque(net, obs) - reference_torque(policy, obs)).max() <= 1e-6
    )  # SAC's forward is tanh(mean) x scale


def test_int8_variant_within_its_stated_bound(tmp_path):
    out = tmp_path / "c8"
    result = cexport.export_c("specialist", out, "int8", compile_check=False)
    header = (out / "finger_policy.h").read_text()
    bound = float(re.search(r"int8 error bound: (\S+) N m", header).group(1))
    exe = cbuild.build_harness(out, tmp_path)
    policy = finger_rl.load_policy("specialist")
    obs = nw.check_observations(result.network, 1000)  # the observations the bound was measured on
    err = np.abs(cbuild.run_harness(exe, obs) - reference_torque(policy, obs)).max()
    assert 0 < err <= bound  # really quantised, and within what the header says
    assert bound < 1e-3  # under 1 % of the 0.1 N m range
    float_bytes = nw.read_actor(policy.actor, TORQUE_SCALE).weight_bytes()
    assert result.network.weight_bytes() < 0.3 * float_bytes
    assert "signed char" in (out / "finger_policy.c").read_text()


def test_unknown_actor_structure_is_a_clear_error():
    policy = finger_rl.load_policy("specialist")
    actor = policy.actor
    odd = torch.nn.Sequential(*actor.trunk[:2], torch.nn.Dropout(0.1), *actor.trunk[2:])
    keep = actor.trunk
    try:
        actor.trunk = odd
        with pytest.raises(ExportError, match="unsupported module Dropout"):
            nw.read_actor(actor, TORQUE_SCALE)
    finally:
        actor.trunk = keep


def test_cli_errors_are_one_line(tmp_path, capsys):
    from finger_rl.cli.app import main

    file = tmp_path / "x.h"
    file.write_text("")
    assert main(["export", "--pretrained", "--format", "c", "--out", str(file)]) == 2
    err = capsys.readouterr().err
    assert "is a file" in err and len(err.strip().splitlines()) == 1
    assert (
        main(["export", "--pretrained", "--format", "c", "--c-weights", "int4", "--out", str(tmp_path / "d")])
        == 2
    )
    err = capsys.readouterr().err
    assert "int4" in err and len(err.strip().splitlines()) == 1


def test_the_header_and_source_are_written_together(tmp_path):
    """io.atomic_write_all, as the export writes its two files: a failure while writing the second
    leaves both old files as they were, and no temporaries."""
    header, source = tmp_path / "finger_policy.h", tmp_path / "finger_policy.c"
    assert atomic_write_texts({header: "old h", source: "old c"}) == [header, source]

    def fails(fh):
        raise OSError(28, "No space left on device")

    with pytest.raises(OutputError, match="No space left"):
        atomic_write_all({header: lambda fh: fh.write(b"new h"), source: fails})
    assert (header.read_text(), source.read_text()) == ("old h", "old c")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["finger_policy.c", "finger_policy.h"]
