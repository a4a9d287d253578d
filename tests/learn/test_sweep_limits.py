"""A sweep's size limit (checked before Ray starts or any folder is made) and its signal path:
one SIGTERM cancels every queued trial in one pass, not trial by trial, and Ray is shut down.
The signal path runs against a stand-in for Ray (FakeRay) so it takes milliseconds; the real
Ray sweep interrupted by SIGTERM is tests/learn/test_sweep.py's fixture."""

import os
import signal
import time
import types
from pathlib import Path

import pytest

from finger_rl.cli import app as cli
from finger_rl.learn import sweep
from finger_rl.learn.sweep_spec import MAX_TRIALS, SweepError, SweepSpec

SMOKE = Path(__file__).resolve().parents[2] / "configs" / "smoke.toml"


def test_a_sweep_over_the_limit_is_refused_before_anything_starts(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sweep, "_run_on_ray", lambda *a, **k: pytest.fail("Ray was started"))
    out = tmp_path / "sw"
    t0 = time.perf_counter()
    assert (
        cli.main(
            ["sweep", "--config", str(SMOKE), "--seeds", "0-100000", "--max-steps", "10", "--out", str(out)]
        )
        == 2
    )
    assert time.perf_counter() - t0 < 10
    err = capsys.readouterr().err.strip().splitlines()
    assert (
        len(err) == 1
        and "100001 trials" in err[0]
        and f"limit of {MAX_TRIALS}" in err[0]
        and "--max-trials" in err[0]
    )
    assert not out.exists()


def test_the_limit_counts_algos_scales_and_seeds_and_can_be_raised():
    with pytest.raises(SweepError, match="1002 trials"):
        SweepSpec.build(SMOKE, seeds=range(167), scales=[0.9, 1.0, 1.1], algos=["ddpg", "td3"], max_steps=10)
    with pytest.raises(SweepError, match="12 trials .* limit of 11"):
        SweepSpec.build(
            SMOKE, seeds=range(2), scales=[0.9, 1.0, 1.1], algos=["ddpg", "td3"], max_steps=10, max_trials=11
        )
    spec = SweepSpec.build(
        SMOKE, seeds=range(2), scales=[0.9, 1.0, 1.1], algos=["ddpg", "td3"], max_steps=10, max_trials=12
    )
    assert len(spec.trials(Path("x"))) == 12
    assert cli.main(["sweep", "--seeds", "0", "--out", "x", "--max-trials", "0"]) == 2


class FakeRay:
    """Just what _run_on_ray calls. Tasks never run by themselves; the first wait() sends this
    process SIGTERM, as a user would while trials are queued."""

    class TaskCancelledError(Exception):
        pass

    def __init__(self, signal_in_init=False):
        self.exceptions = types.SimpleNamespace(
            TaskCancelledError=self.TaskCancelledError, RayError=Exception
        )
        self.cancelled, self.forced, self.waits, self.shut_down = set(), set(), 0, False
        self.signal_in_init, self.submitted = signal_in_init, 0

    def init(self, **kwargs):
        if self.signal_in_init:
            os.kill(os.getpid(), signal.SIGTERM)

    def cluster_resources(self):
        return {"CPU": 2.0}

    def remote(self, fn):
        fake = self

        class Remote:
            def options(self, **kwargs):
                return self

            def remote(self, trial):
                fake.submitted += 1
                return ("ref", trial["name"])

        fake.fn = fn
        return Remote()

    def cancel(self, ref, force=False):
        (self.forced if force else self.cancelled).add(ref)

    def wait(self, refs, num_returns=1, timeout=None):
        self.waits += 1
        if self.waits == 1:
            os.kill(os.getpid(), signal.SIGTERM)
        ready = [r for r in refs if r in self.cancelled][:num_returns]
        return ready, [r for r in refs if r not in ready]

    def get(self, ref):
        raise self.TaskCancelledError(ref)

    def shutdown(self):
        self.shut_down = True


def test_one_sigterm_cancels_every_queued_trial_at_once_and_shuts_ray_down(tmp_path):
    spec = SweepSpec.build(SMOKE, seeds=range(40), max_steps=10)
    todo = spec.trials(tmp_path)
    outcome = sweep.SweepOutcome(tmp_path)
    fake, lines = FakeRay(), []
    before = signal.getsignal(signal.SIGTERM)
    t0 = time.perf_counter()
    sweep._run_on_ray(fake, todo, outcome, None, 2, 1.0, lines.append)
    assert time.perf_counter() - t0 < 5
    assert outcome.interrupted and fake.shut_down
    assert len(fake.cancelled) == 40 and not fake.forced
    assert fake.waits <= 3  # one call collects every cancelled trial (it was one call per trial)
    assert {r["status"] for r in outcome.results.values()} == {"interrupted"} and len(outcome.results) == 40
    assert any("40 trial(s) cancelled" in line for line in lines)
    assert signal.getsignal(signal.SIGTERM) is before  # the sweep's handler is removed again
    assert not any(Path(t.dir).exists() for t in todo)  # no folders for trials that never started


def test_a_signal_while_ray_starts_submits_nothing_and_shuts_ray_down(tmp_path):
    spec = SweepSpec.build(SMOKE, seeds=range(3), max_steps=10)
    outcome, fake = sweep.SweepOutcome(tmp_path), FakeRay(signal_in_init=True)
    before = signal.getsignal(signal.SIGTERM)
    sweep._run_on_ray(fake, spec.trials(tmp_path), outcome, None, 2, 1.0, lambda line: None)
    assert outcome.interrupted and fake.shut_down and fake.submitted == 0 and fake.waits == 0
    assert signal.getsignal(signal.SIGTERM) is before
