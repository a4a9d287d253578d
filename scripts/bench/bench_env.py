"""Benchmark of the environment's step, as ratios against references timed in the same run.

Usage: python scripts/bench/bench_env.py [--quick] [--batched N [N ...]] [--split]

1) Single env (FingerTrajectoryEnv.step, reward, observation and info included), against
   - the previous implementation: a frozen copy of an earlier step (PreviousEnv below,
     numpy arithmetic, a closure per step), checked to give the same numbers;
   - the same env on the Python step (FingerDynamics.use_native(False)), and that step's floor,
     the 8 pin.aba calls of an RK4-2 step from Python; the default steps in C++ around the same
     compiled ABA where finger_rl.sim.native_step is built (the first line says which);
   - MuJoCo's RK4 with 2 substeps on the same URDF (scripts/bench/mujoco_finger.py; skipped with a
     note without MuJoCo: pip install -e ".[bench]").
   Goals: >= 4x the previous step and >= 0.5x MuJoCo.
   Then the same step with each option on (streams, finger variations, noisy and delayed
   sensors, observe_scale, the learnable variant, the hardware options action_lag, joint_friction
   and gravity_angle): options off must cost nothing.
2) Batched env (FingerTrajectoryVectorEnv.step) at N = 1 ... 1024: env-steps/s with 1 thread,
   2 threads and the default, against its floor (8 abaInParallel calls) and mujoco.rollout per
   finger (one thread, the same 2 substeps), and the env with backend="lagrange" (the paper's
   closed-form equations over all fingers at once instead of ABA). Goals: default never slower
   than 1 thread, >= 3x mujoco.rollout per finger at N = 1024.

Every figure is the best of several interleaved rounds, so that other jobs on a shared machine
slow all candidates alike; the goal against the previous step is also given as the median
ratio of many short back-to-back pairs (paired_ratio), which drifts least with the load. The
actions replay one computed-torque episode on the sinusoidal path; episodes that end are reset
(single) or autoreset (batched), and that cost is included.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim import integrators, native_step
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env import FingerTrajectoryEnv
from finger_rl.tasks.reward import failure_reward, range_excess, tracking_reward
from finger_rl.tasks.vector_env import FingerTrajectoryVectorEnv

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mujoco_finger  # noqa: E402

WORLD = pin.Convention.WORLD


class PreviousEnv(FingerTrajectoryEnv):
    """An earlier step (numpy arithmetic, a closure per step), frozen here as the reference."""

    def _previous_dynamics_step(self, q, v, tau):
        dyn = self.dynamics
        model, data, k = dyn.model, dyn.data, dyn._k

        def unit_aba(qq, vv, tt):
            return pin.aba(model, data, qq, vv, tt, WORLD)

        vs = k.sqrt_s * v
        h = (tr.CONTROL_DT / dyn._substeps) / k.sqrt_s
        drive = tau * k.inv_s4

        def accel(qq, vv):
            return unit_aba(qq, vv, drive)

        # RK4 on numpy arrays through closures
        q, vs = integrators.rk4(accel, q, vs, h, dyn._substeps)
        return q, vs / k.sqrt_s

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError("bad action")
        tau = fg.EFFORT_LIMIT * a
        self._q, self._v = self._previous_dynamics_step(
            np.asarray(self._q, float), np.asarray(self._v, float), tau
        )
        self._k += 1
        k, q = self._k, self._q
        tip = fg.fingertip(q, self.dynamics.lengths)
        target = self._targets[k - 1]
        error = target - tip
        error_norm = math.hypot(error[0], error[1])
        excess = range_excess(q)
        failure = bool(excess.any())
        if failure:
            excess_norm = float(np.linalg.norm(excess))
            reward = float(failure_reward(excess_norm))
        else:
            excess_norm = 0.0
            reward = float(tracking_reward(error_norm))
        truncated = (k >= tr.EPISODE_STEPS) and not failure
        info = {
            "time": k * tr.CONTROL_DT,
            "fingertip": tip,
            "target": target.copy(),
            "error": error_norm,
            "error_vector": error,
            "desired_angles": self._desired[k - 1].copy(),
            "torque": tau,
            "failure": failure,
            "range_excess": excess_norm,
            "reward_tracking": 0.0 if failure else reward,
            "reward_failure": reward if failure else 0.0,
        }
        obs = np.concatenate([self._stream[min(k, tr.EPISODE_STEPS - 1)], self._q, self._v])
        return obs, reward, failure, truncated, info


def recorded_actions():
    env = FingerTrajectoryEnv(selector="sinusoidal")
    ctrl = ComputedTorqueController("sinusoidal")
    obs, _ = env.reset(seed=0)
    actions = []
    for _ in range(1000):
        a = ctrl(obs)
        actions.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    return np.array(actions, dtype=np.float32)


def best_of(candidates: dict, rounds: int, block_s: float) -> dict:
    """Seconds per call of each candidate (a function doing `calls` calls, returning that count),
    the best block over interleaved rounds."""
    best = {name: math.inf for name in candidates}
    for _ in range(rounds):
        for name, fn in candidates.items():
            best[name] = min(best[name], seconds_per_call(fn, block_s))
    return best


def seconds_per_call(fn, block_s: float) -> float:
    """One block: fn called for about block_s seconds; seconds per call it counted."""
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < block_s:
        calls += fn()
    return (time.perf_counter() - start) / calls


def paired_ratio(slow, fast, pairs: int, block_s: float) -> tuple:
    """Median and range over `pairs` of (seconds per call of slow) / (of fast), the two timed
    back to back in each pair (which goes first alternates): both see the same load, so the
    ratio holds on a shared machine where the best-of figures of each drift apart."""
    ratios = []
    for i in range(pairs):
        sec = {}
        for name, fn in (("slow", slow), ("fast", fast)) if i % 2 == 0 else (("fast", fast), ("slow", slow)):
            sec[name] = seconds_per_call(fn, block_s)
        ratios.append(sec["slow"] / sec["fast"])
    return statistics.median(ratios), min(ratios), max(ratios)


def env_runner(env, actions):
    """A function stepping `env` through the replayed episode, 100 steps a call."""
    state = {"k": 0, "steps": 0, "episodes": 1}
    env.reset(seed=0)

    def run():
        for _ in range(100):
            _, _, term, trunc, _ = env.step(actions[state["k"]])
            state["k"] += 1
            if term or trunc or state["k"] == len(actions):
                env.reset()
                state["k"] = 0
                state["episodes"] += 1
        state["steps"] += 100
        return 100

    run.state = state
    return run


def check_previous(actions) -> float:
    """Largest difference of observation and reward between PreviousEnv and the env's step."""
    new, old = (
        FingerTrajectoryEnv(selector="sinusoidal", scale=1.1),
        PreviousEnv(selector="sinusoidal", scale=1.1),
    )
    new.reset()
    old.reset()
    worst = 0.0
    for a in actions:
        on, rn, term, trunc, _ = new.step(a)
        oo, ro, *_ = old.step(a)
        worst = max(worst, float(np.abs(on - oo).max()), abs(rn - ro))
        if term or trunc:
            break
    return worst


def split(actions, rounds=5, block_s=0.3):
    """Where one env step's time goes: env.step on the replayed actions (resets included), its
    dynamics.step_floats on the same torques (the C++ step where it is built), and the 8 pin.aba
    calls from Python that the Python step makes (aba_floor), per step."""
    print(f"\n   the C++ step (finger_rl.sim.native_step): {native_step.status()}")
    env = FingerTrajectoryEnv(selector="sinusoidal")
    dyn = env.dynamics
    torques = [tuple(0.1 * float(x) for x in a) for a in actions]
    state = {"k": 0}

    def dynamics_only():
        for _ in range(100):
            if state["k"] % len(torques) == 0:  # the replayed episode starts again from rest
                state["q"], state["v"] = list(fg.REST), [0.0, 0.0, 0.0]
            state["q"], state["v"] = dyn.step_floats(
                state["q"], state["v"], torques[state["k"] % len(torques)]
            )
            state["k"] += 1
        return 100

    best = best_of(
        {
            "env.step": env_runner(env, actions),
            "its step_floats": dynamics_only,
            "8 pin.aba (Python)": aba_floor(dyn),
        },
        rounds,
        block_s,
    )
    print(f"\n   split of one step, us (best of {rounds} interleaved blocks of {block_s:g} s):")
    for name, sec in best.items():
        print(f"   {name:>18} {sec * 1e6:7.1f}  ({sec / best['env.step']:.0%} of the step)")


def aba_floor(dyn):
    """A function making 100 steps' worth of a step's 8 pin.aba calls (the step's floor), 100 a call."""
    q, v, tau = np.array([2.0, 0.5, 0.4]), np.array([1.0, -2.0, 3.0]), np.array([0.01, -0.005, 0.002])

    def floor():
        for _ in range(100):
            for _ in range(8):
                pin.aba(dyn.model, dyn.data, q, v, tau, WORLD)
        return 100

    return floor


def single(actions, rounds, block_s):
    print(
        "1) single env step (reward, observation and info included), default integrator",
        repr(DEFAULT_INTEGRATOR),
    )
    print(f"   the C++ step (finger_rl.sim.native_step): {native_step.status()}")
    print(
        "   this step vs the previous one, same actions, scale "
        f"1.1: max |difference| {check_previous(actions):.1e}"
    )
    dyn = dy.FingerDynamics()
    q, v, tau = (
        np.array([2.0, 0.5, 0.4]),
        np.array([1.0, -2.0, 3.0]),
        np.array([0.01, -0.005, 0.002]),
    )  # MuJoCo's state below
    python_env = FingerTrajectoryEnv(selector="sinusoidal")
    python_env.dynamics.use_native(False)
    candidates = {
        "this env.step": env_runner(FingerTrajectoryEnv(selector="sinusoidal"), actions),
        "previous env.step": env_runner(PreviousEnv(selector="sinusoidal"), actions),
        "env.step on the Python step": env_runner(python_env, actions),
        "8 pin.aba from Python": aba_floor(dyn),
    }
    loaded = mujoco_finger.load()
    if loaded is not None:
        mujoco, model = loaded
        data = mujoco.MjData(model)
        print(
            f"   MuJoCo {mujoco.__version__} on the same URDF: one control step differs by "
            f"{mujoco_finger.check_agreement(mujoco, model, dyn, np.random.default_rng(0)):.1e} (rad, rad/s)"
        )

        def mj():
            for _ in range(100):
                data.qfrc_applied[:] = tau
                mujoco.mj_step(model, data, nstep=mujoco_finger.SUBSTEPS)
            data.qpos[:], data.qvel[:] = q, v
            return 100

        candidates["MuJoCo RK4, 2 substeps"] = mj
    else:
        print("   (MuJoCo not installed: pip install -e '.[bench]'; its reference is skipped)")
    options = {
        "stream 'swing'": dict(selector="swing"),
        "mass/inertia factors + damping": dict(
            mass_factors=(1, 1, 1.2), inertia_factors=(0.9, 1, 1), damping="physiological"
        ),
        "ranges drawn at reset": dict(mass_factors=(0.8, 1.2), scale=(0.9, 1.25)),
        "noise 1 mrad + 1-step delays": dict(
            angle_noise=1e-3, velocity_noise=1e-2, observation_delay=1, action_delay=1
        ),
        "observe_scale": dict(observe_scale=True),
        "learnable variant": dict(failure_cost="steps_left", gravity_compensation=True),
        "action_lag 10 ms": dict(action_lag=10.0),
        "joint_friction 3 mN m": dict(joint_friction=3e-3),
        "gravity_angle 90 deg": dict(gravity_angle=math.pi / 2),
        "lag + friction + gravity_angle": dict(
            action_lag=10.0, joint_friction=3e-3, gravity_angle=math.pi / 2
        ),
    }
    for name, kwargs in options.items():
        candidates["  with " + name] = env_runner(
            FingerTrajectoryEnv(**{"selector": "sinusoidal", **kwargs}), actions
        )
    reset_env = FingerTrajectoryEnv(selector="sinusoidal")
    reset_env.reset(seed=0)

    def resets():
        for _ in range(20):
            reset_env.reset()
        return 20

    candidates["env.reset() (default)"] = resets
    best = best_of(candidates, rounds, block_s)
    this = best["this env.step"]
    print(f"\n   {'':<36} {'us/step':>9} {'steps/s':>9} {'this / it':>10} {'steps/episode':>14}")
    for name, sec in best.items():
        state = getattr(candidates[name], "state", None)
        per_episode = f"{state['steps'] / state['episodes']:14.0f}" if state else ""
        print(f"   {name:<36} {sec * 1e6:9.1f} {1 / sec:9.0f} {sec / this:9.2f}x {per_episode}")
    print(
        "   (the replayed actions are open loop: a changed "
        "finger leaves the range sooner, and its resets count)"
    )
    median, low, high = paired_ratio(
        candidates["previous env.step"], candidates["this env.step"], 6 * rounds, block_s / 3
    )
    print(
        f"\n   goal >= 4x the previous step: {best['previous env.step'] / this:.2f}x (best of each); "
        f"{median:.2f}x (median of {6 * rounds} back-to-back pairs, range {low:.2f}-{high:.2f}x)"
    )
    if "MuJoCo RK4, 2 substeps" in best:
        print(f"   goal >= 0.5x MuJoCo RK4-2:     {best['MuJoCo RK4, 2 substeps'] / this:.2f}x")
    print(
        "   the Python step's floor (8 pin.aba from Python) is "
        f"{best['8 pin.aba from Python'] / this:.2f}x this step's time;"
        f" the env on the Python step {best['env.step on the Python step'] / this:.2f}x"
    )


def batched(actions, sizes, rounds, block_s):
    print("\n2) batched env step, env-steps/s (thousands)")
    loaded = mujoco_finger.load()
    header = (
        f"   {'N':>5} {'1 thread':>9} {'2 threads':>10} "
        f"{'default':>8} ({'thr':>3}) {'floor':>8} {'mj.rollout':>10} "
        f"{'default/1thr':>12} {'/rollout':>9} {'own masses':>10} "
        f"{'lagrange':>9} {'lg/rollout':>10} {'C++/numpy':>9}"
    )
    print(header)
    for n in sizes:
        rng = np.random.default_rng(0)
        selectors = [("sinusoidal", "linear", "M2575", "M5050", "M7525")[i % 5] for i in range(n)]
        scales = rng.uniform(0.9, 1.25, n)
        batch = np.repeat(actions[:, None, :], n, axis=1)
        envs = {
            t: FingerTrajectoryVectorEnv(num_envs=n, selectors=selectors, scales=scales, threads=t)
            for t in (1, 2, None)
        }
        # every finger with its own masses and inertias, drawn at each reset (forest models)
        envs["own"] = FingerTrajectoryVectorEnv(
            num_envs=n,
            selectors=selectors,
            scales=scales,
            mass_factors=(0.8, 1.2),
            inertia_factors=(0.8, 1.2),
        )
        envs["lagrange"] = FingerTrajectoryVectorEnv(
            num_envs=n, selectors=selectors, scales=scales, backend="lagrange"
        )
        # the default's step without the C++ step: numpy around pin.abaInParallel (the same numbers)
        envs["numpy"] = FingerTrajectoryVectorEnv(num_envs=n, selectors=selectors, scales=scales, threads=1)
        envs["numpy"].dynamics.use_native(False)

        def runner(venv, batch=batch, n=n):
            venv.reset(seed=0)
            state = {"k": 0}

            def run():
                for _ in range(5):
                    venv.step(batch[state["k"] % len(batch)])
                    state["k"] += 1
                return 5 * n

            return run

        candidates = {t: runner(venv) for t, venv in envs.items()}
        pool = pin.ModelPool(envs[1].dynamics.model, 1)
        qT = np.asfortranarray(rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (n, 3)).T)
        vT, tT = np.asfortranarray(rng.normal(0, 1, (3, n))), np.asfortranarray(rng.normal(0, 0.01, (3, n)))

        def floor(pool=pool, qT=qT, vT=vT, tT=tT, n=n):
            for _ in range(8):
                pin.abaInParallel(1, pool, qT, vT, tT)
            return n

        candidates["floor"] = floor
        if loaded is not None:
            candidates["rollout"] = rollout_runner(*loaded, n, actions)
        # 2 threads last: their OpenMP threads spin and slow whatever runs beside them
        two = candidates.pop(2)
        best = best_of(candidates, rounds, block_s)
        best.update(best_of({2: two}, rounds, block_s))
        rate = {key: 1e-3 / sec for key, sec in best.items()}
        mj = f"{rate['rollout']:10.1f}" if "rollout" in rate else f"{'-':>10}"
        vs_mj = f"{rate[None] / rate['rollout']:8.2f}x" if "rollout" in rate else f"{'-':>9}"
        lg_mj = f"{rate['lagrange'] / rate['rollout']:9.2f}x" if "rollout" in rate else f"{'-':>10}"
        print(
            f"   {n:5d} {rate[1]:9.1f} {rate[2]:10.1f} {rate[None]:8.1f} "
            f"({envs[None].dynamics.threads:3d}) {rate['floor']:8.1f} "
            f"{mj} {rate[None] / rate[1]:11.2f}x {vs_mj} "
            f"{rate['own'] / rate[None]:9.2f}x {rate['lagrange']:9.1f} {lg_mj} "
            f"{rate[1] / rate['numpy']:8.2f}x"
        )
    print(
        "   goals: default/1thr >= 1 at every N (within timing noise); "
        '/rollout >= 3 at N = 1024 (lg/rollout: with backend="lagrange")'
    )
    print(
        "   own masses: the default env with mass and inertia "
        "factors drawn per finger, U(0.8, 1.2), against nominal"
    )
    print(
        "   C++/numpy: the 1-thread env on the C++ step "
        "(finger_rl.sim.native_step, one call for all N) against its numpy"
    )
    print(
        "   and abaInParallel step (use_native(False)), which "
        "gives the same numbers; '1 thread', 'default' (at 1"
    )
    print(
        "   thread) and 'own masses' run on the C++ step where "
        "it is built, '2 threads' and 'floor' on abaInParallel"
    )


def rollout_runner(mujoco, model, n, actions, steps=50):
    """mujoco.rollout of n fingers for `steps` control steps (2 MuJoCo steps each, one thread)."""
    from mujoco import rollout

    data = mujoco.MjData(model)
    nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state0 = np.zeros((n, nstate))
    mujoco.mj_getState(model, data, state0[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state0[:] = state0[0]
    tau = np.repeat(actions[:steps].astype(float) * fg.EFFORT_LIMIT, mujoco_finger.SUBSTEPS, axis=0)
    control = np.broadcast_to(tau, (n, steps * mujoco_finger.SUBSTEPS, 3)).copy()
    spec = mujoco.mjtState.mjSTATE_QFRC_APPLIED

    def run():
        rollout.rollout(model, data, state0, control, control_spec=spec)
        return n * steps

    return run


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="fewer, shorter rounds and N up to 64")
    parser.add_argument(
        "--batched", type=int, nargs="+", metavar="N", help="only the batched table, at these N"
    )
    parser.add_argument("--split", action="store_true", help="only where one single-env step's time goes")
    args = parser.parse_args()
    actions = recorded_actions()
    if args.split:
        split(actions)
        return
    rounds, block = (3, 0.1) if args.quick else (5, 0.3)
    if args.batched:
        batched(actions, args.batched, rounds, block)
        return
    single(actions, rounds, block)
    batched(actions, (1, 16, 64) if args.quick else (1, 16, 64, 256, 1024), rounds, block)


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        main()
