"""Training for your own finger: `train --scale S` runs the demonstrations, the training and the
evaluations at S; an `anthropometry` config key trains (and evaluates) a finger of your own;
the progress bars are one per stage, each in its own unit. Tiny runs of configs/smoke.toml."""

from pathlib import Path

import pytest
import tqdm
from conftest import anthropometry_toml

from finger_rl.cli import app as cli
from finger_rl.errors import ConfigError
from finger_rl.eval import evaluate as ev
from finger_rl.learn import evaluator, pretrain
from finger_rl.learn.config import load_config
from finger_rl.learn.trainer import Trainer

SMOKE = (Path(__file__).resolve().parents[2] / "configs" / "smoke.toml").read_text()
FINGER = anthropometry_toml(
    "a longer finger",
    [(50.0, (6.0, 5.5), (5.5, 5.0)), (30.0, (5.5, 5.0), (5.0, 4.5)), (22.0, (5.0, 4.5), (4.0, 3.5))],
)


@pytest.fixture
def spies(monkeypatch):
    """What the demonstrations' controllers and the training evaluations were built with."""
    seen = {"controllers": [], "checks": [], "bars": []}
    controller = pretrain.ComputedTorqueController

    def spy_controller(sel, scale, **kwargs):
        made = controller(sel, scale, **kwargs)
        seen["controllers"].append((scale, made.dynamics.finger))
        return made

    check = ev.batched_check

    def spy_check(policy, scales, **kwargs):
        seen["checks"].append((tuple(scales), kwargs.get("finger")))
        return check(policy, scales, **kwargs)

    class Bar(tqdm.tqdm):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **{**kwargs, "disable": True})
            self.record = {
                "desc": kwargs.get("desc"),
                "unit": kwargs.get("unit"),
                "total": kwargs.get("total"),
                "n": 0,
            }
            seen["bars"].append(self.record)

        def update(self, n=1):
            self.record["n"] += n
            return super().update(n)

    monkeypatch.setattr(pretrain, "ComputedTorqueController", spy_controller)
    monkeypatch.setattr(evaluator.ev, "batched_check", spy_check)
    monkeypatch.setattr(tqdm, "tqdm", Bar)
    return seen


def test_train_scale_runs_demonstrations_training_and_evaluation_at_that_scale(tmp_path, spies):
    (tmp_path / "smoke.toml").write_text(SMOKE)
    out = tmp_path / "run"
    assert (
        cli.main(
            [
                "train",
                "--config",
                str(tmp_path / "smoke.toml"),
                "--scale",
                "1.2",
                "--max-steps",
                "60",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert load_config(out / "config.toml").scale == 1.2
    assert spies["controllers"] and {s for s, _ in spies["controllers"]} == {1.2}
    assert spies["checks"] and {s for s, _ in spies["checks"]} == {(1.2,)}
    rows = (out / "episodes.csv").read_text().splitlines()[1:]
    assert rows and {r.split(",")[3] for r in rows} == {"1.2"}
    # one bar per stage, each in its unit, and the pretraining bars end full
    demos, cloning, rl = spies["bars"]
    assert (demos["desc"], demos["unit"], demos["total"], demos["n"]) == (
        "pretraining: demonstrations",
        "episode",
        2,
        2,
    )
    assert (cloning["desc"], cloning["unit"], cloning["total"], cloning["n"]) == (
        "pretraining: cloning",
        "update",
        40,
        40,
    )
    assert (rl["desc"], rl["unit"], rl["total"]) == ("RL", "step", 60) and rl["n"] == 60
    # a resumed run keeps its finger
    assert cli.main(["train", "--resume", "--out", str(out), "--scale", "1.1", "--max-steps", "80"]) == 2


def test_a_finger_of_your_own_is_trained_and_evaluated(tmp_path, spies, capsys):
    (tmp_path / "my_finger.toml").write_text(FINGER)
    (tmp_path / "mine.toml").write_text('anthropometry = "my_finger.toml"\ninertia = "mesh"\n' + SMOKE)
    config = load_config(tmp_path / "mine.toml")  # the path is relative to the config file
    assert config.anthropometry == str((tmp_path / "my_finger.toml").resolve())
    out = tmp_path / "run"
    Trainer(config, out).run(max_steps=20, progress=False)
    lengths = {tuple(round(p.length, 6) for p in f.phalanges) for _, f in spies["controllers"]}
    assert lengths == {(0.05, 0.03, 0.022)}
    assert spies["checks"] and all(f is not None and f.name == "a longer finger" for _, f in spies["checks"])
    evaluated = []
    real = ev.evaluate_policy
    import finger_rl.eval.evaluate

    def spy_evaluate(policy, **kwargs):
        evaluated.append(kwargs["finger"])
        return real(policy, **kwargs)

    finger_rl.eval.evaluate.evaluate_policy = spy_evaluate
    try:
        assert (
            cli.main(["evaluate", str(out), "--scale", "1.0", "--selector", "sinusoidal", "--no-mixtures"])
            == 0
        )
    finally:
        finger_rl.eval.evaluate.evaluate_policy = real
    assert [f.name for f in evaluated] == ["a longer finger"]


def test_a_bad_anthropometry_is_one_clear_error(tmp_path):
    (tmp_path / "my_finger.toml").write_text(FINGER)
    with pytest.raises(ConfigError, match='set inertia = "mesh"'):
        load_config("fast").replace(anthropometry=str(tmp_path / "my_finger.toml"))
    with pytest.raises(ConfigError, match="anthropometry: anthropometry file not found"):
        load_config("fast").replace(anthropometry=str(tmp_path / "missing.toml"), inertia="mesh")
    (tmp_path / "bad.toml").write_text(FINGER.replace("length_mm = 30.0", "length_mm = -3"))
    with pytest.raises(ConfigError, match="length_mm"):
        load_config("fast").replace(anthropometry=str(tmp_path / "bad.toml"), inertia="mesh")
