"""load_policy and the shipped pretrained policy: deterministic, checked input, and the numbers
the README states are what the env gives today."""

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import finger_rl
from finger_rl import cli
from finger_rl import evaluate as ev
from finger_rl.errors import ActionError, CheckpointError
from finger_rl.policy import PRETRAINED, load_policy

README = Path(__file__).resolve().parents[1] / "README.md"


def _readme_rows():
    """The rows of the README's pretrained-policy table: (scale, selector) -> (steps, return, mean, std)."""
    text = README.read_text()
    section = text.split("## The pretrained policy", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for m in re.finditer(r"^\| ([\d.]+) \| (\w+) \| (\d+) \| (−?-?[\d.]+) \| ([\d.]+) ± ([\d.]+) \|", section, re.M):
        scale, sel, steps, ret, mean, std = m.groups()
        rows[(scale, sel)] = (int(steps), float(ret.replace("−", "-")), float(mean), float(std))
    return rows


def test_pretrained_is_shipped_and_deterministic():
    assert PRETRAINED.is_file()
    policy = finger_rl.load_policy("pretrained")
    obs = np.array([1.0, 0.0, 1.7, 0.1, 0.1, 0.5, -0.2, 0.3])
    a1, a2 = policy(obs), finger_rl.load_policy("pretrained")(obs)
    assert a1.shape == (3,) and np.all(np.abs(a1) <= 1.0)
    np.testing.assert_array_equal(a1, a2)
    batch = policy(np.stack([obs, obs]))
    assert batch.shape == (2, 3)
    np.testing.assert_allclose(batch[0], a1, rtol=0, atol=1e-7)


def test_policy_rejects_bad_observations():
    policy = finger_rl.load_policy("pretrained")
    with pytest.raises(ActionError, match="shape"):
        policy(np.zeros(7))
    with pytest.raises(ActionError, match="NaN"):
        policy(np.full(8, np.nan))


def test_load_policy_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no run directory"):
        finger_rl.load_policy(tmp_path / "nothing")
    with pytest.raises(CheckpointError, match="no best.pt"):
        finger_rl.load_policy(tmp_path)
    (tmp_path / "best.pt").write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        finger_rl.load_policy(tmp_path)
    torch.save({"format": "something/else"}, tmp_path / "best.pt")
    with pytest.raises(CheckpointError, match="not a finger_rl"):
        finger_rl.load_policy(tmp_path)
    data = torch.load(PRETRAINED, weights_only=False)
    data["actor"] = {k: v[..., :1] for k, v in data["actor"].items()}
    torch.save(data, tmp_path / "best.pt")
    with pytest.raises(CheckpointError, match="usable actor"):
        finger_rl.load_policy(tmp_path)


def test_pretrained_matches_the_readme(tmp_path, capsys):
    """`finger-rl evaluate --pretrained` recomputes the metrics through the env; the README's
    scale-1 rows must be what it gives."""
    rows = _readme_rows()
    assert ("1", "sinusoidal") in rows and ("1", "linear") in rows, "README lost its pretrained table"
    code = cli.main(["evaluate", "--pretrained", "--scale", "1.0", "--no-mixtures", "--json", "--out", str(tmp_path)])
    assert code == 0
    results = json.loads(capsys.readouterr().out)
    assert json.loads((tmp_path / "results.json").read_text())["scales"] == results["scales"]
    assert "paper (mm)" in (tmp_path / "report.md").read_text()
    for sel in ("sinusoidal", "linear"):
        m = results["scales"]["1"][sel]
        steps, ret, mean, std = rows[("1", sel)]
        assert m["steps"] == steps
        assert m["return"] == pytest.approx(ret, abs=0.051)
        assert m["waypoint_error_mm"]["mean"] == pytest.approx(mean, abs=5e-4)
        assert m["waypoint_error_mm"]["std"] == pytest.approx(std, abs=5e-4)


def test_metrics_recomputed_from_the_rollout():
    policy = finger_rl.load_policy("pretrained")
    ro = ev.rollout(policy, "linear", 1.0)
    m = ev.metrics(ro)
    errors = ev.waypoint_errors_mm(ro)
    assert m["waypoint_error_mm"]["mean"] == pytest.approx(errors.mean())
    assert m["return"] == pytest.approx(ro["reward"].sum())
    assert m["peak_torque_nmm"] == pytest.approx(list(np.abs(ro["torque"]).max(axis=0) * 1e3))


def test_evaluate_mixture_table(tmp_path, capsys):
    assert cli.main(["evaluate", "--pretrained", "--scale", "1.0", "--selector", "0.3,0.7", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["table2"]) == {"M2575", "M5050", "M7525"}
    assert "w_s=0.3,w_l=0.7" in results["scales"]["1"]
    assert "Table 2" in (tmp_path / "report.md").read_text()


def test_batched_check_matches_one_noiseless_check_per_scale():
    """All (selector, scale) episodes at once through the batched env give what noiseless_check
    gives at each scale alone, and each selector's entry is its worst over the scales."""
    policy = load_policy("pretrained")
    scales = (0.9, 1.0, 1.25)
    batched = ev.batched_check(lambda obs, s: policy(obs), scales)
    for sel in ("sinusoidal", "linear"):
        rows = batched[sel]["by_scale"]
        assert list(rows) == ["0.9", "1", "1.25"]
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
    # the fixed-scale pretrained policy fails at 1.25 (README), so the worst-case entry does too
    assert not ev.passes(batched, -650.0) and ev.passes(ev.batched_check(lambda obs, s: policy(obs), (1.0,)), -650.0)


def test_rank_key_counts_a_missing_waypoint_error_as_the_worst():
    one = {"return": -500.0, "steps": 30, "completed": False, "waypoint_mm": math.nan}
    other = {"return": -500.0, "steps": 30, "completed": False, "waypoint_mm": 0.5}
    assert ev.rank_key({"sinusoidal": other, "linear": one}) == ev.rank_key({"sinusoidal": one, "linear": other})
    assert ev.rank_key({"sinusoidal": other, "linear": one})[2] == -math.inf
