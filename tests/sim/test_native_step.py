"""The C++ control step (finger_rl.sim.native_step) gives the Python step's numbers bit for bit, and
the Python step runs, with the reason in status(), wherever the C++ one cannot be built."""

import os
import zlib

import numpy as np
import pinocchio as pin
import pytest

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import native_step
from finger_rl.sim.batched import BatchedDynamics
from finger_rl.sim.dynamics import FingerDynamics
from finger_rl.tasks.env import FingerTrajectoryEnv

# make install builds it, so under CI a missing build fails instead of skipping
if native_step.library() is None and not os.environ.get("CI"):
    pytest.skip(f"the C++ step is not built here: {native_step.status()}", allow_module_level=True)

FINGERS = {
    "nominal": {},
    "passive": dict(damping="physiological", stiffness="physiological"),
    "heavier": dict(mass_factors=(1.2, 0.9, 1.3), inertia_factors=(0.8, 1.0, 1.1)),
}


def test_it_is_built_and_in_use():
    assert native_step.status().startswith("built")
    dyn = FingerDynamics()
    assert dyn.step_floats.__self__ is dyn._native


@pytest.mark.parametrize("integrator", ["rk4-1", "rk4-2", "rk4-5"])
@pytest.mark.parametrize("scale", [0.9, 1.0, 1.137, 1.25])
@pytest.mark.parametrize("finger", list(FINGERS))
def test_one_step_equals_the_python_step_bit_for_bit(finger, scale, integrator):
    dyn = FingerDynamics(fg.paper_finger(scale), integrator=integrator, **FINGERS[finger])
    assert dyn.step_floats.__self__ is dyn._native  # the C++ step, against the Python one below
    rng = np.random.default_rng(zlib.crc32(repr((finger, scale, integrator)).encode()))
    for _ in range(100):  # anywhere, in and out of range, fast and slow
        q, v, tau = (
            rng.uniform(-0.5, 3.5, 3).tolist(),
            rng.normal(0, 5, 3).tolist(),
            rng.normal(0, 0.1, 3).tolist(),
        )
        assert dyn.step_floats(q, v, tau) == FingerDynamics.step_floats(dyn, q, v, tau)


def test_episodes_equal_the_python_step_with_a_new_finger_drawn_at_each_reset():
    kwargs = dict(selector="sinusoidal", scale=(0.9, 1.25), mass_factors=(0.8, 1.2), damping="physiological")
    envs = [FingerTrajectoryEnv(**kwargs) for _ in range(2)]
    assert envs[1].dynamics.use_native(False) is False
    runs = []
    for env in envs:
        rows = []
        for seed in range(3):  # each reset draws a size and masses: set_scale and set_factors
            obs, _ = env.reset(seed=seed)
            controller = ComputedTorqueController(damping="physiological")
            controller.reset(selector=env.selector, variation=env.variation)
            for _ in range(200):
                obs, reward, term, trunc, info = env.step(controller(obs))
                rows.append(np.r_[obs, reward, info["error"]])
                if term or trunc:
                    break
        runs.append(np.array(rows))
    assert envs[0].dynamics._native is not None and envs[1].dynamics._native is None
    assert len(runs[0]) > 300 and np.array_equal(runs[0], runs[1])


def test_a_model_set_later_is_the_one_stepped():
    dyn = FingerDynamics()
    q, v, tau = [2.0, 0.4, 0.3], [3.0, -5.0, 8.0], [0.0, 0.0, 0.0]
    with_gravity = dyn.step_floats(q, v, tau)
    model = pin.Model(dyn.model)
    model.gravity.linear = np.zeros(3)
    dyn.set_model(model)
    assert dyn.step_floats.__self__ is dyn._native
    without = dyn.step_floats(q, v, tau)
    assert without != with_gravity
    assert without == FingerDynamics.step_floats(dyn, q, v, tau)


def test_a_model_that_is_not_the_finger_chain_gets_the_python_step():
    model = pin.Model()
    model.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), "j1")
    assert native_step.chain_for(model) is None


def test_only_rk4_has_it():
    assert FingerDynamics(integrator="paper")._native is None
    assert FingerDynamics(integrator="rk4-3")._native is not None


@pytest.mark.parametrize("integrator", ["rk4-1", "rk4-2"])
@pytest.mark.parametrize("passive", [False, True], ids=["", "passive"])
@pytest.mark.parametrize("n", [1, 7])
def test_a_batch_equals_the_numpy_batch_bit_for_bit_as_fingers_change_masses(n, passive, integrator):
    """N fingers of their own sizes in one C++ call, against BatchedDynamics' numpy and ABA path:
    some fingers get masses of their own, then one returns to the nominal, then one gets others."""
    kwargs = dict(damping="physiological", stiffness=(0.002, 0.0, 0.001)) if passive else {}
    rng = np.random.default_rng(zlib.crc32(repr((n, passive, integrator)).encode()))
    scales = rng.uniform(0.9, 1.25, n)
    native, numpy_ = (
        BatchedDynamics(n, scales=scales, integrator=integrator, threads=1, **kwargs) for _ in range(2)
    )
    assert native._native is not None and numpy_.use_native(False) is False
    changes = {
        0: {i: rng.uniform(0.8, 1.2, (2, 3)) for i in range(0, n, 2)},
        40: {0: np.ones((2, 3))},
        80: {n - 1: rng.uniform(0.8, 1.2, (2, 3))},
    }
    q, v = rng.uniform(0.0, 1.6, (n, 3)), rng.normal(0, 3, (n, 3))
    for k in range(120):
        for i, (mass, inertia) in changes.get(k, {}).items():
            native.set_factors(i, mass, inertia)
            numpy_.set_factors(i, mass, inertia)
        tau = rng.normal(0, 0.05, (n, 3))
        (qa, va), (qb, vb) = native.step(q, v, tau), numpy_.step(q, v, tau)
        assert np.array_equal(qa, qb) and np.array_equal(va, vb), f"step {k}"
        q, v = np.clip(qa, -0.5, 3.5), np.clip(va, -30, 30)


def test_the_batch_is_n_single_steps_and_keeps_its_threads_and_backends():
    scales = (0.9, 1.0, 1.25)
    batch = BatchedDynamics(3, scales=scales)
    singles = [FingerDynamics(fg.paper_finger(s)) for s in scales]
    q, v, tau = np.full((3, 3), 0.6), np.full((3, 3), -1.5), np.full((3, 3), 0.02)
    qb, vb = batch.step(q, v, tau)
    for i, dyn in enumerate(singles):
        assert (qb[i].tolist(), vb[i].tolist()) == dyn.step_floats(
            q[i].tolist(), v[i].tolist(), tau[i].tolist()
        )
    # abaInParallel's threads, the closed form and other integrators keep their own paths
    assert BatchedDynamics(3, threads=2)._native is None
    assert BatchedDynamics(3, backend="lagrange")._native is None
    assert BatchedDynamics(3, integrator="paper")._native is None


@pytest.fixture
def reloaded():
    """native_step loads its (cached) library afresh in the test, and again afterwards."""
    native_step.library.cache_clear()
    yield
    native_step.library.cache_clear()
    assert native_step.library() is not None


def test_a_library_whose_aba_is_not_pins_to_the_bit_is_refused(reloaded, monkeypatch):
    aba = pin.aba
    monkeypatch.setattr(pin, "aba", lambda *args: aba(*args) * (1.0 + 2**-50))
    assert native_step.library() is None
    assert "its ABA differs from pin.aba here" in native_step.status()
    monkeypatch.undo()
    native_step.library.cache_clear()
    assert native_step.library() is not None


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """native_step with an empty cache of its own; the loaded library is restored afterwards."""
    monkeypatch.setenv("FINGER_RL_CACHE", str(tmp_path))
    native_step.library.cache_clear()
    yield tmp_path
    monkeypatch.undo()
    native_step.library.cache_clear()
    assert native_step.library() is not None


def test_switched_off_by_the_environment(fresh, monkeypatch):
    monkeypatch.setenv("FINGER_RL_NATIVE", "0")
    assert native_step.chain_for(FingerDynamics().model) is None
    assert native_step.status() == "off (FINGER_RL_NATIVE=0)"
    dyn = FingerDynamics()
    assert "step_floats" not in vars(dyn)  # the Python step
    assert dyn.step_floats([2.0, 0.3, 0.2], [0.0] * 3, [0.0] * 3) == FingerDynamics.step_floats(
        dyn, [2.0, 0.3, 0.2], [0.0] * 3, [0.0] * 3
    )


def test_without_a_compiler_the_python_step_runs_and_says_why(fresh, monkeypatch):
    monkeypatch.setenv("CXX", "no-such-compiler-here")
    assert native_step.library() is None
    assert native_step.status() == "no C++ compiler (set $CXX or put c++ on PATH)"
    assert list(fresh.iterdir()) == []


def test_a_cache_that_cannot_be_made_leaves_the_python_step(reloaded, monkeypatch, tmp_path):
    (tmp_path / "a-file").write_text("")
    monkeypatch.setenv("FINGER_RL_CACHE", str(tmp_path / "a-file" / "cache"))
    dyn = FingerDynamics()
    assert dyn._native is None and native_step.status().startswith("it could not be built: ")
    assert "\n" not in native_step.status()


def test_a_killed_build_is_tried_again_next_time(fresh, monkeypatch):
    killer = fresh / "killed-compiler"
    killer.write_text("#!/bin/sh\nkill -9 $$\n")
    killer.chmod(0o755)
    monkeypatch.setenv("CXX", str(killer))
    assert native_step.library() is None
    assert native_step.status() == "its build failed (exit -9)"
    assert not list(fresh.glob("*.failed")) and not list(fresh.glob("*.so*"))


def test_a_failed_build_is_kept_once_and_not_retried(fresh, monkeypatch, capsys):
    broken = fresh / "broken.cpp"
    broken.write_text("this is not C++\n")
    monkeypatch.setattr(native_step, "SOURCE", broken)
    assert native_step.library() is None
    assert "its build failed (" in native_step.status()
    assert "building the native control step" in capsys.readouterr().err
    [marker] = fresh.glob("*.failed")
    assert "error" in marker.read_text()
    assert not list(fresh.glob("*.so*"))  # nothing half-written
    native_step.library.cache_clear()
    assert native_step.library() is None
    assert "failed before" in native_step.status()
    assert capsys.readouterr().err == ""  # no second build


def test_assigning_the_model_is_refused_with_the_way_to_set_it():
    dyn = FingerDynamics()
    with pytest.raises(FingerRLError, match=r"set_model\(model\), after editing"):
        dyn.model = pin.Model(dyn.model)
