"""The deployable policy: TorchScript and ONNX exports whose output is joint torque in N m, and
that agree with the torch policy (its action x 0.1) to 1e-6 N m."""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, SPEC_LOWER, SPEC_UPPER

from finger_rl.agents import make_actor
from finger_rl.deploy import export as ex
from finger_rl.deploy.export_formats import load_exported, read_metadata
from finger_rl.errors import ExportError
from finger_rl.learn.config import load_config
from finger_rl.learn.policy import load_policy
from finger_rl.tasks.env import FingerTrajectoryEnv

# a controller calls torch.jit.load as it is; torch 2.13 marks it deprecated but supports it
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")

TORQUE_PER_ACTION = 0.1  # N m, SPEC: the env multiplies the actor's output by 0.1
HAS_ORT = importlib.util.find_spec("onnxruntime") is not None and importlib.util.find_spec("onnx") is not None
HAS_ONNXSCRIPT = importlib.util.find_spec("onnxscript") is not None
needs_ort = pytest.mark.skipif(not HAS_ORT, reason="onnx/onnxruntime not installed (pip install .[export])")
ONNX_EXPORTERS = [
    pytest.param("dynamo", marks=pytest.mark.skipif(not HAS_ONNXSCRIPT, reason="onnxscript not installed")),
    "torchscript",
]


def write_policy(path, config_name="fast", seed=0, kind="policy", **overrides):
    torch.manual_seed(seed)
    config = dataclasses.replace(load_config(config_name), **overrides).validate()
    actor = make_actor(config)
    if kind == "policy":
        data = {"format": "finger_rl/policy-v1", "actor": actor.state_dict(), "config": config.to_dict()}
    else:
        data = {
            "format": "finger_rl/checkpoint-v1",
            "agent": {"actor": actor.state_dict()},
            "config": config.to_dict(),
        }
    torch.save(data, path)
    return path


def test_observations(n=300, seed=7, with_scale=False):
    """Fresh observations, not the export's own check set: random selector mixtures, angles in
    and around the range, velocities up to 50 rad/s (and finger scales 0.9-1.25, rounded to
    0.05, for a policy that observes the scale)."""
    rng = np.random.default_rng(seed)
    ws = rng.uniform(0, 1, n)
    q = rng.uniform(SPEC_LOWER - 0.3, SPEC_UPPER + 0.3, (n, 3))
    v = rng.uniform(-50, 50, (n, 3))
    columns = [ws, 1 - ws, q, v] + ([np.round(rng.uniform(0.9, 1.25, n) * 20) / 20] if with_scale else [])
    return np.column_stack(columns).astype(np.float32)


test_observations.__test__ = False  # a helper, not a test


VARIANTS = {
    "fast": ("fast", {}),
    "paper": ("paper", {}),
    "sac": ("fast", {"algo": "sac"}),
    "observe_scale": ("fast", {"observe_scale": True}),
}


@pytest.fixture(params=list(VARIANTS))
def policy_file(request, tmp_path):
    name, overrides = VARIANTS[request.param]
    return write_policy(tmp_path / f"{request.param}.pt", name, **overrides)


def observations_for(policy_path, n=300):
    return test_observations(n, with_scale=load_policy(policy_path).observe_scale)


def reference_torque(policy_path, obs):
    """The torch policy's action x 0.1 through the Policy API; for a policy that observes the
    scale, row by row with policy.scale set to the 9th column."""
    policy = load_policy(policy_path)
    if obs.shape[1] == 8:
        return TORQUE_PER_ACTION * policy(obs)
    out = np.empty((len(obs), 3))
    for i, row in enumerate(obs):
        policy.scale = float(row[8])
        out[i] = TORQUE_PER_ACTION * policy(row[:8])
    return out


# -- agreement ----------------------------------------------------------------------------------------------
def test_torchscript_matches_torch_policy(policy_file, tmp_path):
    out = tmp_path / "policy.ts"
    result = ex.export_policy(policy_file, "torchscript", out)
    assert out.is_file() and result.max_abs_diff_nm <= 1e-6
    module = torch.jit.load(str(out))
    obs = observations_for(policy_file)
    want = reference_torque(policy_file, obs)
    for batch in (obs[:1], obs[:7], obs):
        with torch.no_grad():
            got = module(torch.from_numpy(batch))
        assert got.dtype == torch.float32 and got.shape == (len(batch), 3)
        np.testing.assert_allclose(got.numpy(), want[: len(batch)], rtol=0, atol=1e-6)
    meta = read_metadata(out)
    assert meta["format"] == ex.EXPORT_FORMAT and meta["torque_scale_nm"] == pytest.approx(0.1)
    assert meta["config"] == load_policy(policy_file).config["name"]


@needs_ort
@pytest.mark.parametrize("exporter", ONNX_EXPORTERS)
def test_onnx_matches_torch_policy(policy_file, tmp_path, exporter, request):
    """Every actor variant through the TorchScript-based exporter; the dynamo exporter (slow:
    seconds per export) on the fast actor, since the folding it exports is the same module."""
    import onnxruntime as ort

    if exporter == "dynamo" and request.node.callspec.params["policy_file"] != "fast":
        pytest.skip("the dynamo exporter is checked on the fast actor; every variant on the other exporter")
    out = tmp_path / "policy.onnx"
    result = ex.export_policy(policy_file, "onnx", out, exporter=exporter)
    assert result.exporter == exporter and result.max_abs_diff_nm <= 1e-6
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["observation"]
    assert [o.name for o in session.get_outputs()] == ["torque"]
    obs = observations_for(policy_file)
    want = reference_torque(policy_file, obs)
    for batch in (obs[:1], obs[:33], obs):
        got = session.run(None, {"observation": batch})[0]
        assert got.dtype == np.float32 and got.shape == (len(batch), 3)
        np.testing.assert_allclose(got, want[: len(batch)], rtol=0, atol=1e-6)
    meta = read_metadata(out)
    assert meta["exporter"] == exporter and meta["output"].endswith("(N m)")


def test_export_is_the_torque_the_env_applies(tmp_path):
    """Along a real episode, the exported output equals info['torque'] for the policy's action,
    including where the actor saturates (its last bias pushed to +-5)."""
    path = write_policy(tmp_path / "p.pt")
    data = torch.load(path, weights_only=False)
    last_bias = [k for k in data["actor"] if k.endswith("bias")][-1]
    data["actor"][last_bias] = torch.tensor([5.0, -5.0, 0.0])
    torch.save(data, path)
    ex.export_policy(path, "torchscript", tmp_path / "p.ts")
    module = torch.jit.load(str(tmp_path / "p.ts"))
    policy = load_policy(path)
    env = FingerTrajectoryEnv("sinusoidal")
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        with torch.no_grad():
            torque = module(torch.from_numpy(obs[None].astype(np.float32)))[0].numpy()
        obs, _, terminated, truncated, info = env.step(policy(obs))
        np.testing.assert_allclose(torque, info["torque"], rtol=0, atol=1e-6)
        if terminated or truncated:
            break
    # saturated joints give the full +-0.1 N m times the fast config's action_scale (1, 0.3, 0.1)
    assert abs(torque[0]) == pytest.approx(0.1, abs=1e-4)


@pytest.mark.parametrize("kind", ["checkpoint", "run_dir"])
def test_sources_checkpoint_and_run_dir(tmp_path, kind):
    run = tmp_path / "run"
    run.mkdir()
    path = write_policy(
        run / ("checkpoint.pt" if kind == "checkpoint" else "best.pt"),
        kind="checkpoint" if kind == "checkpoint" else "policy",
    )
    source = path if kind == "checkpoint" else run
    result = ex.export_policy(source, "torchscript", tmp_path / "out.ts")
    np.testing.assert_allclose(
        load_exported(result.path)(test_observations()),
        reference_torque(path, test_observations()),
        atol=1e-6,
        rtol=0,
    )


def test_the_shipped_specialist_exports(tmp_path):
    """By name; the generalist ("pretrained") exports too: tests/deploy/test_generalist_deploy.py."""
    from finger_rl.learn.policy import named_policy

    specialist = named_policy("specialist")
    result = ex.export_policy("specialist", "torchscript", tmp_path / "specialist.ts")
    assert result.max_abs_diff_nm <= 1e-6
    obs = observations_for(specialist)
    np.testing.assert_allclose(
        load_exported(result.path)(obs), reference_torque(specialist, obs), atol=1e-6, rtol=0
    )


def test_torchscript_standalone_without_finger_rl(tmp_path):
    """A controller loads the file with torch alone: finger_rl is never imported."""
    policy = write_policy(tmp_path / "p.pt")
    out = ex.export_policy(policy, "torchscript", tmp_path / "p.ts").path
    obs = test_observations(5)
    np.save(tmp_path / "obs.npy", obs)
    code = (
        "import sys, numpy as np, torch\n"
        f"m = torch.jit.load({str(out)!r})\n"
        f"y = m(torch.from_numpy(np.load({str(tmp_path / 'obs.npy')!r}))).detach().numpy()\n"
        f"np.save({str(tmp_path / 'y.npy')!r}, y)\n"
        "assert not any(k.startswith('finger_rl') for k in sys.modules), 'finger_rl was imported'\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert result.returncode == 0, result.stderr
    np.testing.assert_allclose(np.load(tmp_path / "y.npy"), reference_torque(policy, obs), atol=1e-6, rtol=0)


# -- writing and errors ------------------------------------------------------------------------------------
def test_disagreeing_export_writes_nothing(tmp_path, monkeypatch):
    policy = write_policy(tmp_path / "p.pt")
    out = tmp_path / "p.ts"
    out.write_bytes(b"previous")
    monkeypatch.setattr(ex, "TOLERANCE_NM", -1.0)
    with pytest.raises(ExportError, match="disagrees"):
        ex.export_policy(policy, "torchscript", out)
    assert out.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_unknown_format_and_exporter(tmp_path):
    policy = write_policy(tmp_path / "p.pt")
    with pytest.raises(ExportError, match="unknown export format"):
        ex.export_policy(policy, "tflite", tmp_path / "x")
    if HAS_ORT:
        with pytest.raises(ExportError, match="unknown ONNX exporter"):
            ex.export_policy(policy, "onnx", tmp_path / "x", exporter="magic")
    assert not (tmp_path / "x").exists()


def test_cli_export(tmp_path, capsys):
    policy = write_policy(tmp_path / "p.pt")
    out = tmp_path / "cli.ts"
    result = cli_in_process(capsys, "export", policy, "--format", "torchscript", "--out", out)
    assert result.returncode == 0, result.stderr
    assert "N m" in result.stdout and out.is_file()
    np.testing.assert_allclose(
        load_exported(out)(test_observations()),
        reference_torque(policy, test_observations()),
        atol=1e-6,
        rtol=0,
    )
    # an exported file given back to finger-rl is refused with one line saying what to load instead
    assert_one_line_error(
        cli_in_process(capsys, "evaluate", out),
        "exported TorchScript policy",
        "exported from",
        "load_exported",
    )
    if HAS_ORT:
        out = tmp_path / "cli.onnx"
        result = cli_in_process(capsys, "export", tmp_path / "p.pt", "--format", "onnx", "--out", out)
        assert result.returncode == 0, result.stderr
        np.testing.assert_allclose(
            load_exported(out)(test_observations()),
            reference_torque(policy, test_observations()),
            atol=1e-6,
            rtol=0,
        )
        assert_one_line_error(cli_in_process(capsys, "evaluate", out), "exported ONNX policy")


def cli_in_process(capsys, *args):
    """finger_rl.cli.app.main(ARGS) in this process (faster than run_cli); returns (code, stderr)."""
    from finger_rl.cli.app import main

    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, captured.out, captured.err)


def assert_one_line_error(result, *words):
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_cli_export_bad_input(tmp_path, capsys):
    policy = write_policy(tmp_path / "p.pt")
    out = tmp_path / "x.ts"

    def run(*args):
        return cli_in_process(capsys, "export", *args)

    assert_one_line_error(run("--out", out), "exactly one")
    assert_one_line_error(run(policy, "--pretrained", "--out", out), "exactly one")
    assert_one_line_error(run(policy, "--format", "tflite", "--out", out), "format")
    assert_one_line_error(run(tmp_path / "missing", "--out", out), "missing")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert_one_line_error(run(tmp_path / "junk.pt", "--out", out), "checkpoint")
    assert_one_line_error(run(policy, "--out", tmp_path), "cannot write")
    assert not out.exists()


def test_cli_onnx_missing_says_how_to_install(tmp_path):
    """Without the onnx package: one line naming `pip install .[export]`, exit 2, no file."""
    policy = write_policy(tmp_path / "p.pt")
    out = tmp_path / "x.onnx"
    code = (
        "import sys\n"
        "sys.modules['onnx'] = None\n"
        "sys.modules['onnxruntime'] = None\n"
        "from finger_rl.cli.app import main\n"
        f"sys.exit(main(['export', {str(policy)!r}, '--format', 'onnx', '--out', {str(out)!r}]))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120
    )
    assert_one_line_error(result, "pip install .[export]", "onnx")
    assert not out.exists()


def test_folded_module_is_the_torque_policy(policy_file):
    """The exported module (normalisation folded in, no slice, concat or clip) computes the
    reference TorquePolicy, saturated outputs included (the last layer's weights blown up so
    that tanh saturates)."""
    import copy

    actor = load_policy(policy_file).actor
    loud = copy.deepcopy(actor)
    with torch.no_grad():
        last = [m for m in loud.trunk if isinstance(m, torch.nn.Linear)][-1]
        last.weight.mul_(1e4), last.bias.mul_(1e4)
    obs = torch.from_numpy(observations_for(policy_file))
    with torch.no_grad():
        for a in (actor, loud):
            want, got = ex.TorquePolicy(a)(obs), ex.FoldedTorquePolicy(a)(obs)
            assert torch.allclose(got, want, atol=ex.TOLERANCE_NM, rtol=0), float((got - want).abs().max())
    limit = TORQUE_PER_ACTION * loud.action_scale
    assert bool((want.abs() > 0.999 * limit).any())  # the loud actor does saturate


def test_folded_module_refuses_an_action_scale_above_one(tmp_path):
    actor = load_policy(write_policy(tmp_path / "p.pt")).actor
    actor.action_scale.fill_(1.5)
    with pytest.raises(ExportError, match="action_scale"):
        ex.FoldedTorquePolicy(actor)
