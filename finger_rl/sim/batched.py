"""N fingers stepped together: the batched counterpart of dynamics.FingerDynamics.

Threads. abaInParallel's OpenMP threads only pay when cores are free: on this 2-core machine,
shared with other jobs, 2 threads were 3-14x slower than 1 at N >= 16 (bench_env.py
prints the comparison: up to 100x when another job holds a core, as OpenMP's threads wait on
each other). So by default (threads=None) a batch of N >= MIN_PARALLEL_N fingers on a machine
with more than two cores times abaInParallel once at 1 thread and at up to 4 threads that leave
a core free, in interleaved rounds, and keeps the extra threads only if their total time is at
least PARALLEL_GAIN times smaller; the choice is remembered per N for the process. Otherwise,
and always on 1 or 2 cores, 1 thread. The thread count never changes the numbers.

Backends. backend="aba" (the default) steps every finger with Pinocchio's ABA, as the single
env does, bit for bit: on one thread through the C++ step (finger_rl.sim.native_step, one call for
all N fingers) where it is built and the integrator is RK4, else numpy around abaInParallel
(also when abaInParallel's threads are chosen: they beat one thread by PARALLEL_GAIN, and the C++
step runs at about one thread's speed, 5.3 against 5.6 us a finger at N = 1024).

backend="lagrange" evaluates the paper's own Euler-Lagrange equations (Eq. 1-4,
lagrange.BatchedChain) in closed form over all fingers at once, with the parameters read from
the same Pinocchio model: the env 2.5-3.7x faster at N = 1024 (bench_env.py --batched),
slower below about 64 fingers (numpy's per-operation cost), agreeing with ABA to about 1e-15
relative per call (so an episode's path differs from the "aba" one in the last digits, not bit
for bit; tests/sim/test_batched_lagrange.py). It needs the planar chain that urdf.py writes.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pinocchio as pin

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.sim import lagrange, native_step
from finger_rl.sim.dynamics import WORLD, Scaling, check_factors, control_step, load_model, varied_inertia
from finger_rl.sim.integrators import DEFAULT_INTEGRATOR, parse_integrator

BACKENDS = ("aba", "lagrange")  # Pinocchio's ABA (the default), or the paper's Eq. 1-4 in closed form
MIN_PARALLEL_N = 64
PARALLEL_GAIN = 1.2
_chosen_threads = {}  # N -> threads, measured once per process


def available_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def default_threads(n: int, model) -> int:
    """The thread count for a batch of n fingers (module docstring)."""
    cores = available_cores()
    if cores <= 2 or n < MIN_PARALLEL_N:
        return 1
    if n not in _chosen_threads:
        rng = np.random.default_rng(0)
        q = np.asfortranarray(rng.uniform(fg.JOINT_LOWER, fg.JOINT_UPPER, (n, 3)).T)
        v, tau = np.asfortranarray(rng.normal(0, 1, (3, n))), np.asfortranarray(rng.normal(0, 0.01, (3, n)))
        candidates = (1, min(cores - 1, 4))
        pools = {t: pin.ModelPool(model, t) for t in candidates}
        total = {t: 0.0 for t in candidates}
        for round_ in range(6):  # interleaved; the first round a warm-up. Totals, not best
            for t in candidates:  # times: a thread count that is sometimes stalled must lose
                start = time.perf_counter()
                pin.abaInParallel(t, pools[t], q, v, tau)
                total[t] += (time.perf_counter() - start) if round_ else 0.0
        _chosen_threads[n] = candidates[1] if total[candidates[1]] * PARALLEL_GAIN < total[1] else 1
    return _chosen_threads[n]


_REST = np.ascontiguousarray(fg.REST, dtype=float)
FOREST_FINGERS = 16  # fingers per forest model: faster per finger than 8, and its Data is 8 MB (32: 55 MB)


def forest_model(nominal, n: int):
    """n unit fingers side by side in one Pinocchio model, each chain on the universe, each
    body with its own inertia: one ABA call on it computes all n fingers (as n calls would, the
    chains being independent). A ModelPool's models are per thread, not per sample, so this is
    how fingers with their own masses are batched."""
    forest = pin.Model()
    forest.gravity = nominal.gravity
    for f in range(n):
        parent = 0
        for j in range(1, nominal.njoints):
            parent = forest.addJoint(
                parent, nominal.joints[j], nominal.jointPlacements[j], f"finger{f}_{nominal.names[j]}"
            )
            forest.appendBodyToJoint(parent, nominal.inertias[j], pin.SE3.Identity())
    return forest


class BatchedDynamics:
    """N fingers of one geometry, each with its own scale, stepped together.

    States are (N, 3) arrays. The step is the C++ one (finger_rl.sim.native_step), one call for all N
    fingers, where it is built, for "rk4-N" integrators and at threads == 1; otherwise ABA runs
    through pin.ModelPool and pin.abaInParallel on Pinocchio's (3, N) column layout. Either way
    the arithmetic is FingerDynamics', element by element, so a batched step equals N single
    steps bit for bit (tests/sim/test_native_step.py). Damping and stiffness are per finger,
    (N, 3). While any finger has mass or inertia factors (set_factors), ABA runs instead on
    forest models of FOREST_FINGERS fingers each (forest_model), the fingers' bodies carrying
    their own inertias: 1.1x abaInParallel's time per finger at one thread, half that of a loop
    over per-finger models (bench_env.py). With backend="lagrange" neither is used: the closed
    form takes each finger's factors directly (module docstring).
    """

    def __init__(
        self,
        n: int,
        finger: fg.Finger = fg.PAPER_FINGER,
        inertia: str | None = None,
        integrator: str = DEFAULT_INTEGRATOR,
        scales=None,
        damping=(0.0, 0.0, 0.0),
        stiffness=(0.0, 0.0, 0.0),
        threads: int | None = None,
        backend: str = "aba",
    ):
        self.n = int(n)
        self.finger = finger
        self.inertia = finger.resolve_inertia(inertia)
        self.model, self.tip_frame = load_model(finger, self.inertia)
        if backend not in BACKENDS:
            raise FingerRLError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.backend = backend
        self._chain = lagrange.BatchedChain.from_model(self.model, self.n) if backend == "lagrange" else None
        if threads is None:  # the closed form is one thread of numpy: nothing to measure
            threads = 1 if self._chain is not None else default_threads(self.n, self.model)
        self.threads = int(threads)
        if self.threads < 1:
            raise FingerRLError(f"threads must be >= 1, got {threads!r}")
        self.pool = pin.ModelPool(self.model, self.threads) if self._chain is None else None
        self.integrator = integrator
        self._method, self._substeps = parse_integrator(integrator)
        self.damping = np.tile(fg.passive_values(damping, "damping"), (self.n, 1))
        self.stiffness = np.tile(fg.passive_values(stiffness, "stiffness"), (self.n, 1))
        self.mass_factors, self.inertia_factors = np.ones((self.n, 3)), np.ones((self.n, 3))
        self._varied = np.zeros(self.n, dtype=bool)  # fingers with factors other than 1
        self._forests = None  # [(start, stop, model, data)], built when a finger first varies
        self._native = None
        self.set_scales(np.full(self.n, finger.scale) if scales is None else scales)
        self.use_native(True)

    def use_native(self, on: bool = True) -> bool:
        """Step with the C++ step (on, where it serves: class docstring) or numpy and ABA; both give
        the same numbers. Returns whether the C++ step is in use."""
        if not (on and self._chain is None and self._method == "rk4" and self.threads == 1):
            self._native = None
        elif self._native is None:
            self._native = native_step.batch_for(self.model, self.n)
            if self._native is not None:
                self._native.set_constants(self._constants, self._substeps, _REST)
                for i in np.flatnonzero(self._varied):
                    self._native.set_bodies(i, self._bodies(i))
        return self._native is not None

    def _bodies(self, i):
        """Finger i's three unit bodies (pin.Inertia) with its mass and inertia factors."""
        return [
            varied_inertia(self.model.inertias[j], fm, fi)
            for j, (fm, fi) in enumerate(
                zip(self.mass_factors[i].tolist(), self.inertia_factors[i].tolist(), strict=True), start=1
            )
        ]

    def set_factors(self, i, mass_factors, inertia_factors):
        """Finger i's phalanx mass and inertia factors (three each)."""
        self.set_finger(
            i, check_factors(mass_factors, "mass_factors"), check_factors(inertia_factors, "inertia_factors")
        )

    def set_finger(self, i, mass, inertia, damping=None, stiffness=None):
        """Finger i's factors (and passive joints), already validated arrays of 3 (a reset's
        variations.Variation): no checks, as an autoreset of many fingers calls it often."""
        if damping is not None:
            self.damping[i], self.stiffness[i] = damping, stiffness
        if np.array_equal(mass, self.mass_factors[i]) and np.array_equal(inertia, self.inertia_factors[i]):
            return
        self.mass_factors[i], self.inertia_factors[i] = mass, inertia
        if self._chain is not None:  # the closed form takes each finger's factors directly
            self._chain.set_factors(mass, inertia, rows=i)
            return
        self._varied[i] = not (np.all(mass == 1.0) and np.all(inertia == 1.0))
        bodies = self._bodies(i) if self._varied[i] or self._forests is not None else None
        if self._native is not None:
            self._native.set_bodies(i, bodies if self._varied[i] else None)
        if self._forests is None:
            if not self._varied[i]:
                return
            self._forests = self._build_forests()
        i = int(i)
        start, _, forest, _ = self._forests[i // FOREST_FINGERS]
        for j, body in enumerate(bodies, start=1):
            forest.inertias[(i - start) * (self.model.njoints - 1) + j] = body

    def _build_forests(self):
        forests, datas = [], {}
        for start in range(0, self.n, FOREST_FINGERS):
            stop = min(start + FOREST_FINGERS, self.n)
            forest = forest_model(self.model, stop - start)
            if stop - start not in datas:  # ABA rewrites its Data: one per size serves every forest
                datas[stop - start] = forest.createData()
            forests.append((start, stop, forest, datas[stop - start]))
        return forests

    def set_scales(self, scales):
        scales = np.asarray([fg.validate_scale(s) for s in np.broadcast_to(scales, (self.n,))])
        self.scales = scales
        k = Scaling(scales[:, None])
        self._k = k
        # the C++ step's per-finger constants, as control_step's: sqrt(s), 1/s^4, the substep in unit time
        self._constants = np.hstack([k.sqrt_s, k.inv_s4, k.substep(self._substeps)])
        if self._native is not None:
            self._native.set_constants(self._constants, self._substeps, _REST)
        self.lengths = (
            np.array([p.length for p in self.finger.at_scale(1.0).scaled_phalanges])[None, :]
            * scales[:, None]
        )

    def aba(self, q, v, tau):
        """Forward dynamics of every finger, (N, 3) arrays."""
        k = self._k
        return self._unit_aba(q, k.sqrt_s * v, tau * k.inv_s4) * k.inv_s

    def _unit_aba(self, q, v, tau):
        if self._chain is not None:
            return self._chain.forward_dynamics(q, v, tau)
        if self._varied.any():
            out = np.empty((self.n, 3))
            for start, stop, forest, data in self._forests:
                out[start:stop] = pin.aba(
                    forest,
                    data,
                    q[start:stop].ravel(),
                    v[start:stop].ravel(),
                    tau[start:stop].ravel(),
                    WORLD,
                ).reshape(-1, 3)
            return out
        out = pin.abaInParallel(
            self.threads, self.pool, np.asfortranarray(q.T), np.asfortranarray(v.T), np.asfortranarray(tau.T)
        )
        return out.T

    def gravity(self, q):
        """g(q) of every finger, (N, 3) in N m (g_s = s^4 g_1)."""
        if self._chain is not None:
            out = self._chain.gravity_vector(q)
        elif self._varied.any():
            out = np.empty((self.n, 3))
            for start, stop, forest, data in self._forests:
                out[start:stop] = pin.computeGeneralizedGravity(
                    forest, data, np.ascontiguousarray(q[start:stop]).ravel()
                ).reshape(-1, 3)
        else:
            zero = np.zeros((3, self.n), order="F")
            out = pin.rneaInParallel(self.threads, self.pool, np.asfortranarray(q.T), zero, zero).T
        return out * (self.scales**4)[:, None]

    def step(self, q, v, tau):
        """Hold tau (N, 3) for one 1 ms control step; returns the new (q, v), each (N, 3)."""
        if self._native is not None:
            if self.damping.any() or self.stiffness.any():  # the passive torque as control_step's
                return self._native.step(q, v, tau, *self._k.passive(self.damping, self.stiffness))
            return self._native.step(q, v, tau)
        return control_step(
            self._unit_aba,
            self._method,
            self._substeps,
            self._k,
            self.damping,
            self.stiffness,
            np.asarray(q, float),
            np.asarray(v, float),
            np.asarray(tau, float),
        )

    def fingertip(self, q):
        return fg.fingertip(q, self.lengths)
