"""`finger-rl evaluate --hand` with the learned policy rolls every (selector, scale) episode as
one hand of a vector env, with one policy call per step for all of them, and reports what the
episodes one at a time give."""

from __future__ import annotations

import json

import numpy as np
from conftest import run_cli

from finger_rl.agents import hand_learned as learned
from finger_rl.eval import hand_evaluate as he
from finger_rl.model import hand as an


def test_the_learned_hand_is_evaluated_in_one_batch_as_one_by_one(tmp_path, monkeypatch):
    policy = learned.load()
    calls = []
    act = policy.act

    def counted(obs, digit_scales):
        calls.append(len(obs))
        return act(obs, digit_scales)

    monkeypatch.setattr(policy, "act", counted)
    monkeypatch.setattr(learned, "load", lambda source="shipped": policy)
    result = run_cli(
        "evaluate",
        "--hand",
        "--controller",
        "learned",
        "--scale",
        "1.0",
        "1.2",
        "--selector",
        "M5050",
        "--finger-scale",
        "thumb=1.1",
        "--json",
        "--out",
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    rows = json.loads((tmp_path / "hand_results.json").read_text())["rollouts"]
    assert [(r["selector"], r["scale"]) for r in rows] == [("M5050", 1.0), ("M5050", 1.2)]
    assert (
        calls and set(calls) == {2} and len(calls) == max(r["steps"] for r in rows)
    )  # one call a step, for both
    for row in rows:
        alone = he.metrics(he.rollout(learned.load(), row["selector"], row["scale"], {"thumb": 1.1}))
        assert row["steps"] == alone["steps"] and row["completed"] == alone["completed"]
        for digit in an.DIGITS:  # a float32 policy rounds a little differently in a batch
            np.testing.assert_allclose(
                row["digits"][digit]["mean_mm"], alone["digits"][digit]["mean_mm"], atol=1e-4
            )
