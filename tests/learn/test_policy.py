"""load_policy and the shipped policies: named, deterministic, checked input, loaded without
executing code, and the evaluation stored in the shipped file is what the env gives today."""

import json
import math

import numpy as np
import pytest
import torch
from conftest import RunsAShell

import finger_rl
from finger_rl.cli import app as cli
from finger_rl.errors import ActionError, CheckpointError
from finger_rl.eval import evaluate as ev
from finger_rl.io import load_safe
from finger_rl.learn.policy import load_policy, named_policy

# the scale-1 fast policy; "pretrained" is the generalist (tests/cli/test_mainjob.py)
SPECIALIST = named_policy("specialist")


def test_the_specialist_is_shipped_and_deterministic():
    assert SPECIALIST.is_file()
    policy = finger_rl.load_policy("specialist")
    obs = np.array([1.0, 0.0, 1.7, 0.1, 0.1, 0.5, -0.2, 0.3])
    a1, a2 = policy(obs), finger_rl.load_policy("specialist")(obs)
    assert a1.shape == (3,) and np.all(np.abs(a1) <= 1.0)
    np.testing.assert_array_equal(a1, a2)
    batch = policy(np.stack([obs, obs]))
    assert batch.shape == (2, 3)
    np.testing.assert_allclose(batch[0], a1, rtol=0, atol=1e-7)


def test_policy_rejects_bad_observations():
    policy = finger_rl.load_policy("specialist")
    with pytest.raises(ActionError, match="shape"):
        policy(np.zeros(7))
    with pytest.raises(ActionError, match="NaN"):
        policy(np.full(8, np.nan))


LOAD_ERRORS = {
    "missing": (lambda d: d / "nothing", "no run directory"),
    "empty folder": (lambda d: d, "no best.pt"),
    "garbage": (lambda d: (d / "best.pt").write_bytes(b"\x00garbage") and d, "not a readable"),
    "foreign dict": (
        lambda d: torch.save({"format": "something/else"}, d / "best.pt") or d,
        "not a finger_rl",
    ),
}


@pytest.mark.parametrize("case", list(LOAD_ERRORS))
def test_load_policy_errors(tmp_path, case):
    make, message = LOAD_ERRORS[case]
    with pytest.raises(CheckpointError, match=message):
        finger_rl.load_policy(make(tmp_path))


def test_a_damaged_actor_is_refused(tmp_path):
    data = load_safe(SPECIALIST)
    data["actor"] = {k: v[..., :1] for k, v in data["actor"].items()}
    torch.save(data, tmp_path / "best.pt")
    with pytest.raises(CheckpointError, match="usable actor"):
        finger_rl.load_policy(tmp_path)


class _CreatesAFile:
    """A pickle that, when loaded by plain pickle, opens (creates) the file `path`."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


@pytest.mark.parametrize("command", ["load_policy", "evaluate", "resume", "convert"])
def test_a_malicious_pickle_runs_nothing_and_gets_one_line(tmp_path, command, capsys):
    marker = tmp_path / "created-by-the-pickle"
    path = tmp_path / "run" / ("checkpoint.pt" if command == "resume" else "best.pt")
    path.parent.mkdir()
    torch.save({"format": "finger_rl/policy-v1", "actor": _CreatesAFile(marker)}, path)
    with open(path, "rb") as fh:  # it is malicious: plain torch.load would run it
        torch.load(fh, weights_only=False)
    assert marker.exists()
    marker.unlink()
    if command == "load_policy":
        with pytest.raises(CheckpointError, match="would call io.open"):
            finger_rl.load_policy(path)
    else:
        argv = {
            "evaluate": ["evaluate", str(path)],
            "resume": ["train", "--resume", "--out", str(path.parent)],
            "convert": ["convert", str(path), "--out", str(tmp_path / "out.pt")],
        }[command]
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "would call io.open" in err and "Traceback" not in err
    assert not marker.exists()


def test_a_pickle_calling_a_blocked_module_is_named_in_one_line(tmp_path):
    marker, path = tmp_path / "created-by-the-pickle", tmp_path / "best.pt"
    torch.save({"format": "finger_rl/policy-v1", "actor": RunsAShell(marker)}, path)
    with pytest.raises(CheckpointError) as exc:
        finger_rl.load_policy(path)
    text = str(exc.value)
    assert "\n" not in text and str(path) in text and "would call posix.system" in text
    assert not marker.exists()


def test_named_policies():
    generalist, pretrained = load_policy("generalist"), load_policy("pretrained")
    assert generalist.source == pretrained.source  # "pretrained" resolves through the alias table
    with pytest.raises(CheckpointError, match="shipped policies: .*specialist"):
        load_policy("no-such-name")


def test_the_shipped_evaluation_is_what_the_env_gives(tmp_path, capsys):
    """`finger-rl evaluate specialist` recomputes the metrics through the env; the returns and
    waypoint errors the training run stored in the shipped file must be what it gives."""
    stored = load_policy("specialist").info["evaluation"]
    code = cli.main(
        ["evaluate", "specialist", "--scale", "1.0", "--no-mixtures", "--json", "--out", str(tmp_path)]
    )
    assert code == 0
    results = json.loads(capsys.readouterr().out)
    assert json.loads((tmp_path / "results.json").read_text())["scales"] == results["scales"]
    assert "paper (mm)" in (tmp_path / "report.md").read_text()
    assert set(results["scales"]["1"]) == set(stored)
    for sel, m in results["scales"]["1"].items():
        assert m["steps"] == stored[sel]["steps"] == 1000
        assert m["return"] == pytest.approx(stored[sel]["return"], abs=1e-3)
        assert m["waypoint_error_mm"]["mean"] == pytest.approx(stored[sel]["waypoint_mm"], abs=1e-5)
        assert m["return"] >= -650 and m["waypoint_error_mm"]["mean"] < 0.5  # what the shipped file must do


def test_results_json_is_strict_json_with_null_for_nan(tmp_path, capsys):
    """At scale 1.25 the specialist leaves the range early, so its final-point error is NaN."""
    assert (
        cli.main(
            [
                "evaluate",
                "specialist",
                "--scale",
                "1.25",
                "--selector",
                "sinusoidal",
                "--no-mixtures",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )

    def refuse(name):
        raise ValueError(f"non-strict JSON constant {name}")

    results = json.loads((tmp_path / "results.json").read_text(), parse_constant=refuse)
    m = results["scales"]["1.25"]["sinusoidal"]
    assert m["steps"] < 1000 and m["final_error_mm"] is None


def test_metrics_recomputed_from_the_rollout():
    policy = finger_rl.load_policy("specialist")
    ro = ev.rollout(policy, "linear", 1.0)
    m = ev.metrics(ro)
    errors = ev.waypoint_errors_mm(ro)
    assert m["waypoint_error_mm"]["mean"] == pytest.approx(errors.mean())
    assert m["return"] == pytest.approx(ro["reward"].sum())
    assert m["peak_torque_nmm"] == pytest.approx(list(np.abs(ro["torque"]).max(axis=0) * 1e3))


def test_evaluate_mixture_table(tmp_path, capsys):
    assert (
        cli.main(
            ["evaluate", "specialist", "--scale", "1.0", "--selector", "0.3,0.7", "--out", str(tmp_path)]
        )
        == 0
    )
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["table2"]) == {"M2575", "M5050", "M7525"}
    assert "w_s=0.3,w_l=0.7" in results["scales"]["1"]
    assert "Table 2" in (tmp_path / "report.md").read_text()


def test_batched_check_matches_one_noiseless_check_per_scale():
    """All (selector, scale) episodes at once through the batched env give what noiseless_check
    gives at each scale alone, and each selector's entry is its worst over the scales."""
    policy = load_policy("specialist")
    scales = (1.0, 1.25)
    batched = ev.batched_check(lambda obs, s: policy(obs), scales)
    for sel in ("sinusoidal", "linear"):
        rows = batched[sel]["by_scale"]
        assert list(rows) == ["1", "1.25"]
        for s in scales:
            alone = ev.noiseless_check(policy, s)[sel]
            row = rows[f"{s:g}"]
            assert row["steps"] == alone["steps"] and row["completed"] == alone["completed"]
            # float32 actor: one row at a time and a batch round differently (about 1e-8 relative)
            assert row["return"] == pytest.approx(alone["return"], rel=1e-6)
            assert row["waypoint_mm"] == pytest.approx(alone["waypoint_mm"], rel=1e-5)
        assert batched[sel]["steps"] == min(r["steps"] for r in rows.values())
        assert batched[sel]["return"] == min(r["return"] for r in rows.values())
        assert batched[sel]["completed"] == all(r["completed"] for r in rows.values())
        assert batched[sel]["waypoint_mm"] == max(r["waypoint_mm"] for r in rows.values())
    # the fixed-scale specialist fails at 1.25 (README), so the worst-case entry does too
    assert not ev.passes(batched, -650.0) and ev.passes(
        ev.batched_check(lambda obs, s: policy(obs), (1.0,)), -650.0
    )


def test_rank_key_counts_a_missing_waypoint_error_as_the_worst():
    one = {"return": -500.0, "steps": 30, "completed": False, "waypoint_mm": math.nan}
    other = {"return": -500.0, "steps": 30, "completed": False, "waypoint_mm": 0.5}
    assert ev.rank_key({"sinusoidal": other, "linear": one}) == ev.rank_key(
        {"sinusoidal": one, "linear": other}
    )
    assert ev.rank_key({"sinusoidal": other, "linear": one})[2] == -math.inf
