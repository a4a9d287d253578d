"""`make run` (finger-rl main) and `finger-rl train --config generalist` train the generalist
(finger_rl/cli/mainjob.py); "pretrained" means the generalist. Tiny trainings only: the real one
takes minutes, and its reproduction is held by the shipped file's recorded config instead."""

import shutil

import numpy as np
import pytest
import torch
from helpers import TINY_GENERALIST

import finger_rl
from finger_rl.agents.generalist import GeneralistPolicy, is_generalist_data
from finger_rl.cli import app as cli
from finger_rl.cli import mainjob
from finger_rl.errors import BudgetExceeded, CheckpointError, ConfigError
from finger_rl.eval import robustness as rb
from finger_rl.io import load_safe
from finger_rl.learn import imitation
from finger_rl.learn.policy import PRETRAINED, named_policy


def _quiet(_text):
    pass


def test_pretrained_is_the_generalist_and_the_specialist_stays_by_name():
    assert PRETRAINED == named_policy("generalist") and PRETRAINED.name == "generalist.pt"
    assert isinstance(finger_rl.load_policy("pretrained"), GeneralistPolicy)
    specialist = finger_rl.load_policy("specialist")
    assert not isinstance(specialist, GeneralistPolicy) and specialist.source.endswith("specialist.pt")


def test_make_run_trains_what_ships():
    """`finger-rl main` (make run) trains SHIPPED_SEED with the default config: exactly what the
    shipped generalist.pt records, so the same training reproduces it."""
    data = load_safe(named_policy("generalist"))
    assert is_generalist_data(data)
    assert data["metadata"]["config"] == imitation.recorded_config(imitation.config_for(mainjob.SHIPPED_SEED))
    args = cli.build_parser().parse_args(["main"])
    assert args.seed == mainjob.SHIPPED_SEED and args.func is cli.cmd_main


def test_same_seed_same_file_and_a_finished_run_is_kept(tmp_path):
    a, summary, trained = mainjob.train_generalist(tmp_path / "a", 5, overrides=TINY_GENERALIST, say=_quiet)
    b, _, _ = mainjob.train_generalist(tmp_path / "b", 5, overrides=TINY_GENERALIST, say=_quiet)
    c, _, _ = mainjob.train_generalist(tmp_path / "c", 6, overrides=TINY_GENERALIST, say=_quiet)
    assert trained and a.name == "best.pt" and summary["config"]["seed"] == 5
    ta, tb, tc = (load_safe(p)["actor"] for p in (a, b, c))
    assert all(torch.equal(ta[k], tb[k]) for k in ta)
    # the seed matters, so the equality above is not vacuous
    assert not all(torch.equal(ta[k], tc[k]) for k in ta)
    # a run directory resolves to best.pt
    assert isinstance(finger_rl.load_policy(tmp_path / "a"), GeneralistPolicy)
    stamp = a.stat().st_mtime_ns
    again, kept_summary, trained = mainjob.train_generalist(
        tmp_path / "a", 5, overrides=TINY_GENERALIST, say=_quiet
    )
    assert (
        again == a
        and not trained
        and a.stat().st_mtime_ns == stamp
        and kept_summary["config"] == summary["config"]
    )
    with pytest.raises(ConfigError, match="seed"):  # another seed never silently replaces a finished run
        mainjob.train_generalist(tmp_path / "a", 7, overrides=TINY_GENERALIST, say=_quiet)


def test_a_run_directory_holding_another_policy_is_refused(tmp_path):
    (tmp_path / "run").mkdir()
    shutil.copy(named_policy("specialist"), tmp_path / "run" / "best.pt")
    with pytest.raises(CheckpointError, match="not a generalist"):
        mainjob.train_generalist(tmp_path / "run", 2, overrides=TINY_GENERALIST, say=_quiet)


def test_past_its_minutes_the_training_stops_and_writes_nothing(tmp_path):
    with pytest.raises(BudgetExceeded, match="budget"):
        mainjob.train_generalist(tmp_path / "run", 2, minutes=1e-9, overrides=TINY_GENERALIST, say=_quiet)
    assert not (tmp_path / "run" / "best.pt").exists()


def test_train_config_generalist_is_wired_and_refuses_what_does_not_apply(tmp_path, monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(mainjob, "train_generalist", lambda *a, **k: calls.append(a))
    assert (
        cli.main(
            ["train", "--config", "generalist", "--seed", "3", "--out", str(tmp_path), "--max-minutes", "4"]
        )
        == 0
    )
    assert calls == [(tmp_path, 3, 4.0)]
    for extra in (
        ["--algo", "sac"],
        ["--scale", "1.1"],
        ["--max-steps", "10"],
        ["--resume", "--out", str(tmp_path)],
    ):
        assert cli.main(["train", "--config", "generalist", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "generalist" in err[0]


def test_the_report_gets_the_robustness_table_and_the_specialist_beside(tmp_path):
    """The main job's report pieces on three rows of the table, without the reference column
    (the whole table takes ~20 s; the reference's rows are tests/learn/test_generalist.py's)."""
    from finger_rl.eval import evaluate as ev

    rows = [
        r for r in rb.cases() if r["case"] in ("sinusoidal @ 1", "ramp @ 1.25", "linear m,I x(1, 1, 1.2)")
    ]
    policy = finger_rl.load_policy("pretrained")
    table = mainjob.robustness_files(policy, tmp_path, rows=rows, reference=False)
    paper = next(r for r in table if r["group"] == "paper")
    assert "specialist" in paper and paper["specialist"]["completed"] in (True, False)
    section = mainjob.robustness_section(table)
    assert rb.format_table(table) in section and "sinusoidal @ 1" in rb.format_paper_rows(table)
    results = {"scales": {}, "table2": None, "finger": {}}
    _, report = ev.write_results(results, tmp_path, "t", policy.source, sections=[section])
    text = report.read_text()
    assert "## Robustness\n" in text and rb.format_paper_rows(table) in text
    assert (tmp_path / "robustness.txt").read_text().startswith(rb.format_table(table).splitlines()[0])
    assert '"rows": 3' in (tmp_path / "robustness.json").read_text()
    assert np.isfinite(paper["policy"]["mean_mm"])


def test_main_with_zero_minutes_stops_after_the_reference(tmp_path, monkeypatch):
    done = []
    monkeypatch.setattr(mainjob, "reference_rollouts", lambda out: done.append(out))
    monkeypatch.setattr(mainjob, "train_generalist", lambda *a, **k: pytest.fail("trained with --minutes 0"))
    assert cli.main(["main", "--out", str(tmp_path), "--minutes", "0"]) == 0
    assert done == [tmp_path] and not (tmp_path / "generalist").exists()


def test_evaluate_pretrained_gives_the_papers_metrics_for_the_generalist(tmp_path, capsys):
    import json

    assert (
        cli.main(
            [
                "evaluate",
                "--pretrained",
                "--scale",
                "1.1",
                "--selector",
                "linear",
                "--no-mixtures",
                "--json",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    m = json.loads(capsys.readouterr().out)["scales"]["1.1"]["linear"]
    assert (
        m["steps"] == 1000 and m["waypoint_error_mm"]["mean"] < 3.417
    )  # the paper's figure at 1.1 (the specialist fails there)
    assert "generalist.pt" in (tmp_path / "report.md").read_text()


def test_evaluate_a_hardware_policy_tells_it_the_flags_delay_and_lag(tmp_path, capsys):
    """finger-rl evaluate predictor --observation-delay 3 --action-lag 10: the policy is told the
    delay and lag of the env it runs in (its episode's return is that of the policy reset with them
    in the single env), and it tracks within 1 mm, where told nothing it leaves the range."""
    import json

    from finger_rl.tasks.env import FingerTrajectoryEnv

    args = ["evaluate", "predictor", "--scale", "1", "--selector", "sinusoidal", "--no-mixtures"]
    args += ["--observation-delay", "3", "--action-lag", "10", "--json", "--out", str(tmp_path)]
    assert cli.main(args) == 0
    m = json.loads(capsys.readouterr().out)["scales"]["1"]["sinusoidal"]
    assert m["steps"] == 1000 and m["waypoint_error_mm"]["mean"] < 1.0

    def episode_return(delay, lag):
        policy = finger_rl.load_policy("predictor")
        policy.reset(scale=1.0, observation_delay=delay, action_lag=lag)
        env = FingerTrajectoryEnv("sinusoidal", 1.0, observation_delay=3, action_lag=10.0)
        obs, _ = env.reset(seed=0)
        total, steps, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total, steps, done = total + reward, steps + 1, terminated or truncated
        return total, steps

    told, steps = episode_return(3, 10.0)
    assert steps == 1000 and abs(told - m["return"]) < 1e-6 * abs(told)
    assert episode_return(0, 0.0)[1] < 1000
