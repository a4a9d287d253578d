"""Pinocchio dynamics of the finger: ABA, CRBA, RNEA, fingertip kinematics and the control step.

The URDF is loaded into Pinocchio once per finger geometry and inertia source, at scale 1. A
finger at scale s is the same chain with every length times s, so D_s = s^5 D_1, C_s = s^5 C_1
and g_s = s^4 g_1. Hence, exactly,

    qdd_s(q, v, tau) = aba_1(q, sqrt(s) v, tau / s^4) / s,

and one Pinocchio model serves every scale, which is what lets the batched step give each
finger its own scale. tests/sim/test_dynamics.py checks this against URDFs generated at scale s.
Equivalently the scale-s finger is the unit finger in slowed time t' = t / sqrt(s), driven by
tau / s^4. The control step integrates in that time, with v' = sqrt(s) v, so the scaling costs
two multiplications per step instead of three per ABA call.

A control step holds the torque for 1 ms and integrates with one of:
  - "paper":  Dormand-Prince 5(4) (the paper's Runge-Kutta 5(4)) at a fixed 1e-5 s step;
  - "rk4-N":  classical Runge-Kutta 4 with N equal substeps;
  - "euler-N": semi-implicit Euler with N substeps (for the convergence study);
and DEFAULT_INTEGRATOR is what scripts/integrator_study.py chose (see the README).
"""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin

from finger_rl.errors import FingerRLError
from finger_rl.model import finger as fg
from finger_rl.model import urdf
from finger_rl.sim import native_step
from finger_rl.sim.integrators import (
    CONTROL_DT,
    DEFAULT_INTEGRATOR,
    METHODS,
    parse_integrator,
)
from finger_rl.sim.variations import VariationError

# abaInParallel runs ABA in the WORLD convention; the single step uses it too, so both agree to the bit.
WORLD = pin.Convention.WORLD
_REST = tuple(fg.REST.tolist())


@functools.lru_cache(maxsize=16)
def _unit_model(finger: fg.Finger, inertia: str):
    """The Pinocchio model of `finger` at scale 1, built from its URDF once."""
    model = pin.buildModelFromXML(urdf.urdf_string(finger.at_scale(1.0), inertia, mesh_prefix=None))
    model.gravity.linear = np.array([0.0, -fg.GRAVITY, 0.0])
    return model


def load_model(finger: fg.Finger, inertia: str | None = None):
    """(model, tip_frame_id) of the finger at scale 1 for the given inertia source."""
    model = _unit_model(finger.at_scale(1.0), finger.resolve_inertia(inertia))
    return model, model.getFrameId(urdf.FINGERTIP_FRAME)


def varied_model(nominal, mass_factors, inertia_factors, model=None):
    """`nominal` with phalanx i's mass times mass_factors[i] and its rotational inertia about
    the COM times inertia_factors[i], the COM kept; written into `model` (a copy of nominal,
    made if None). The scaling law still holds: the factors are the same at every scale."""
    model = pin.Model(nominal) if model is None else model
    for i, (fm, fi) in enumerate(zip(mass_factors, inertia_factors, strict=True), start=1):
        model.inertias[i] = varied_inertia(nominal.inertias[i], fm, fi)
    return model


def varied_inertia(body, mass_factor, inertia_factor):
    """A body's pin.Inertia with its mass and its rotational inertia about the COM scaled."""
    return pin.Inertia(body.mass * mass_factor, body.lever.copy(), body.inertia * inertia_factor)


class Scaling:
    """Per-finger constants of the scaling law; works for a scalar or an array of scales."""

    def __init__(self, scale):
        s = np.asarray(scale, dtype=float)
        self.s = s
        self.sqrt_s = np.sqrt(s)
        self.inv_s = 1.0 / s
        self.inv_s4 = 1.0 / (s * s * s * s)

    def substep(self, substeps):
        """The integrator's substep in unit time, (CONTROL_DT / substeps) / sqrt(s) s."""
        return (CONTROL_DT / substeps) / self.sqrt_s

    def passive(self, damping, stiffness):
        """The passive torque's factors in unit time, / s^4: b = damping / (s^4 sqrt(s)) on v',
        c = stiffness / s^4 on q - rest. Every step (numpy, plain floats, C++) takes these."""
        return damping * (self.inv_s4 / self.sqrt_s), stiffness * self.inv_s4


class FingerDynamics:
    """One finger: its Pinocchio model and data, and the 1 ms control step.

    Joint damping b (N m s/rad) and stiffness k (N m/rad, about rest) add the passive torque
    -b qd - k (q - rest) to the applied one; both default to zero, as in the paper. Each takes
    three values or a preset name from finger.PASSIVE_PRESETS ("none", "physiological").
    mass_factors and inertia_factors (three each, default 1) make the phalanges heavier or
    lighter than the model (varied_model); the finger then has its own copy of the model.
    """

    def __init__(
        self,
        finger: fg.Finger = fg.PAPER_FINGER,
        inertia: str | None = None,
        integrator: str = DEFAULT_INTEGRATOR,
        damping=(0.0, 0.0, 0.0),
        stiffness=(0.0, 0.0, 0.0),
        mass_factors=(1.0, 1.0, 1.0),
        inertia_factors=(1.0, 1.0, 1.0),
    ):
        self.finger = finger
        self.inertia = finger.resolve_inertia(inertia)
        self.nominal_model, self.tip_frame = load_model(finger, self.inertia)
        self._own_model = None
        self.integrator = integrator
        self._method, self._substeps = parse_integrator(integrator)
        self._lean = self._method == "rk4"  # step_floats' own RK4 (and the C++ step's); else generic_step
        self.damping = _passive(damping, "damping")
        self.stiffness = _passive(stiffness, "stiffness")
        self.mass_factors, self.inertia_factors = np.ones(3), np.ones(3)
        self._python_step = _LeanStep()  # step_floats' own RK4 on plain floats
        self._native, self._native_on = None, True
        self.set_scale(finger.scale)
        self.set_factors(mass_factors, inertia_factors)

    def set_factors(self, mass_factors, inertia_factors):
        """Phalanx mass and inertia factors (three each); all 1 is the model itself."""
        mass, inertia = (
            check_factors(x, what)
            for x, what in ((mass_factors, "mass_factors"), (inertia_factors, "inertia_factors"))
        )
        self.mass_factors, self.inertia_factors = mass, inertia
        if np.all(mass == 1.0) and np.all(inertia == 1.0):
            self.set_model(self.nominal_model)
        else:
            self._own_model = varied_model(self.nominal_model, mass, inertia, self._own_model)
            self.set_model(self._own_model)

    @property
    def model(self):
        """The Pinocchio model stepped (at scale 1): change it through set_model or set_factors.
        Do not edit it in place: the nominal model is shared by every finger of its geometry,
        and the C++ step keeps its own copy, read when the model is set."""
        return self._model

    @model.setter
    def model(self, model):
        # refused rather than taken: the C++ step copies the model when it is set, so an edit
        # made after an assignment (as in `d.model = m; d.model.gravity...`) would not reach it
        raise FingerRLError("FingerDynamics.model is set with set_model(model), after editing the model")

    def set_model(self, model):
        """Step `model` from now on: a pin.Model of this chain, such as a copy with gravity off.
        Edit a model before passing it in, since the C++ step copies it here."""
        self._model, self.data = model, model.createData()
        # the same step in C++ (its model reloaded in place where it has one), or None
        if not (self._native_on and self._lean):
            self._native = None
        elif self._native is None or not self._native.load(model):
            self._native = native_step.chain_for(model)
        self._lean_constants()

    def use_native(self, on: bool = True) -> bool:
        """Step with the C++ step (on, where it is built: native_step) or the Python one; both give
        the same numbers. Returns whether the C++ one is in use."""
        self._native_on = bool(on)
        self.set_model(self._model)
        return self._native is not None

    def set_passive(self, damping, stiffness):
        self.damping, self.stiffness = _passive(damping, "damping"), _passive(stiffness, "stiffness")
        self._lean_constants()

    @property
    def scale(self) -> float:
        return float(self._k.s)

    def set_scale(self, scale):
        """Change the finger's size without rebuilding the model."""
        self.finger = self.finger.at_scale(scale)
        self._k = Scaling(self.finger.scale)
        self.lengths = self.finger.lengths
        self._lean_constants()

    def _lean_constants(self):
        """The lean step's plain-float constants for this scale and passive torque, given to the
        C++ step too where it is in use."""
        lean = self._python_step
        lean.set_constants(self._k, self._substeps, self.damping, self.stiffness)
        native = self._native  # (None unless the integrator is RK4)
        if (
            native is not None and type(self).step_floats is FingerDynamics.step_floats
        ):  # (a subclass's own stays)
            # the C++ step takes this method's place on the instance: the same numbers, bit for
            # bit (tests/sim/test_native_step.py); FingerDynamics.step_floats(self, ...) is the Python one
            native.set_constants(
                lean.sqrt_s, lean.inv_s4, lean.h, self._substeps, lean.passive_on, lean.b, lean.c, _REST
            )
            self.step_floats = native.step
        else:
            self.__dict__.pop("step_floats", None)

    # -- the algorithms, at the finger's scale -------------------------------------------------
    def aba(self, q, v, tau):
        """Forward dynamics qdd = D^-1 (tau - C qd - g), by the articulated-body algorithm."""
        k = self._k
        return pin.aba(self.model, self.data, q, k.sqrt_s * v, tau * k.inv_s4, WORLD) * k.inv_s

    def mass_matrix(self, q):
        """D(q), by the composite-rigid-body algorithm."""
        s = self.scale
        return pin.crba(self.model, self.data, np.asarray(q, float)) * s**5

    def rnea(self, q, v, a):
        """Inverse dynamics tau = D a + C v + g, by the recursive Newton-Euler algorithm."""
        k = self._k
        return pin.rnea(self.model, self.data, q, k.sqrt_s * v, k.s * a) * (k.s**4)

    def bias(self, q, v):
        """C(q, v) v + g(q)."""
        return self.rnea(q, v, np.zeros(3))

    def gravity(self, q):
        """g(q)."""
        return pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q, float)) * self.scale**4

    def fingertip(self, q):
        """Fingertip (x, y) in m, from Pinocchio's frame placement."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        return self.data.oMf[self.tip_frame].translation[:2] * self.scale

    def energy(self, q, v, gravity: bool = True):
        """Kinetic plus (optionally) gravitational energy, J."""
        v = np.asarray(v, float)
        kinetic = 0.5 * v @ self.mass_matrix(q) @ v
        if not gravity:
            return kinetic
        pin.centerOfMass(self.model, self.data, np.asarray(q, float))
        mass = sum(self.model.inertias[i].mass for i in range(1, self.model.njoints)) * self.scale**3
        return kinetic + mass * fg.GRAVITY * self.data.com[0][1] * self.scale

    # -- the control step -------------------------------------------------------------------------
    def step(self, q, v, tau):
        """Hold tau (N m) for one 1 ms control step and integrate; returns the new (q, v)."""
        if self._lean:
            q, v = self.step_floats(
                np.asarray(q, float).tolist(), np.asarray(v, float).tolist(), np.asarray(tau, float).tolist()
            )
            return np.array(q), np.array(v)
        return self.generic_step(q, v, tau)

    def generic_step(self, q, v, tau):
        """The control step through control_step, on numpy arrays (any integrator; the
        reference the lean step is tested against)."""
        model, data = self.model, self.data

        def unit_aba(qq, vv, tt):
            return pin.aba(model, data, qq, vv, tt, WORLD)

        return control_step(
            unit_aba,
            self._method,
            self._substeps,
            self._k,
            self.damping,
            self.stiffness,
            np.asarray(q, float),
            np.asarray(v, float),
            np.asarray(tau, float),
        )

    def step_floats(self, q, v, tau):
        """The control step on plain floats: q, v, tau sequences of 3, returns (q, v) lists.

        For "rk4-N" this is _LeanStep's RK4, the numbers of generic_step written out per
        component (its docstring says how); the C++ step takes this method's place where it is
        built (_lean_constants). Other integrators go through generic_step."""
        if not self._lean:
            q, v = self.generic_step(q, v, tau)
            return q.tolist(), v.tolist()
        return self._python_step.step(self.model, self.data, q, v, tau)


class _LeanStep:
    """FingerDynamics.step_floats' RK4 for "rk4-N" on plain floats: integrators.rk4 in
    control_step written out per component, the same operations in the same order (so the
    same numbers), with Pinocchio's ABA reading three preallocated arrays: no numpy
    temporaries, no closures, one Python call per ABA. native_step.NativeChain is the same step
    in C++, with the same set_constants arguments."""

    def __init__(self):
        self.qa, self.va, self.ta = np.empty(3), np.empty(3), np.empty(3)  # the ABA arguments
        self.qm, self.vm = memoryview(self.qa), memoryview(self.va)

    def set_constants(self, k: Scaling, substeps, damping, stiffness):
        """The constants for the scaling k, substeps and the passive torque (N m s/rad, N m/rad)."""
        self.sqrt_s, self.inv_s4 = float(k.sqrt_s), float(k.inv_s4)
        self.h = float(k.substep(substeps))
        self.substeps = substeps
        self.passive_on = bool(damping.any() or stiffness.any())
        b, c = k.passive(damping, stiffness)
        self.b, self.c = b.tolist(), c.tolist()

    def step(self, model, data, q, v, tau):
        """One control step of `model` (at scale 1, with its data) for the finger at the set
        scale: q, v, tau sequences of 3 (rad, rad/s, N m); returns (q, v) lists."""
        s, inv_s4, h = self.sqrt_s, self.inv_s4, self.h
        half, sixth = 0.5 * h, h / 6.0
        aba, qa, va, ta = pin.aba, self.qa, self.va, self.ta
        qm, vm = self.qm, self.vm  # memoryviews of qa, va: setting an element costs half numpy's
        passive = self._passive_torque if self.passive_on else None
        d0, d1, d2 = tau[0] * inv_s4, tau[1] * inv_s4, tau[2] * inv_s4
        ta[0], ta[1], ta[2] = d0, d1, d2
        q0, q1, q2 = q
        v0, v1, v2 = s * v[0], s * v[1], s * v[2]  # unit time: v' = sqrt(s) v
        for _ in range(self.substeps):
            # the four stages: set the ABA arguments (with the passive torque), then combine
            qm[0], qm[1], qm[2] = q0, q1, q2
            vm[0], vm[1], vm[2] = v0, v1, v2
            if passive:
                passive(d0, d1, d2)
            a0, a1, a2 = aba(model, data, qa, va, ta, WORLD).tolist()
            qm[0], qm[1], qm[2] = q0 + half * v0, q1 + half * v1, q2 + half * v2
            vm[0], vm[1], vm[2] = V0, V1, V2 = v0 + half * a0, v1 + half * a1, v2 + half * a2
            if passive:
                passive(d0, d1, d2)
            b0, b1, b2 = aba(model, data, qa, va, ta, WORLD).tolist()
            qm[0], qm[1], qm[2] = q0 + half * V0, q1 + half * V1, q2 + half * V2
            vm[0], vm[1], vm[2] = U0, U1, U2 = v0 + half * b0, v1 + half * b1, v2 + half * b2
            if passive:
                passive(d0, d1, d2)
            c0, c1, c2 = aba(model, data, qa, va, ta, WORLD).tolist()
            qm[0], qm[1], qm[2] = q0 + h * U0, q1 + h * U1, q2 + h * U2
            vm[0], vm[1], vm[2] = T0, T1, T2 = v0 + h * c0, v1 + h * c1, v2 + h * c2
            if passive:
                passive(d0, d1, d2)
            e0, e1, e2 = aba(model, data, qa, va, ta, WORLD).tolist()
            q0 = q0 + sixth * (v0 + 2.0 * (V0 + U0) + T0)
            q1 = q1 + sixth * (v1 + 2.0 * (V1 + U1) + T1)
            q2 = q2 + sixth * (v2 + 2.0 * (V2 + U2) + T2)
            v0 = v0 + sixth * (a0 + 2.0 * (b0 + c0) + e0)
            v1 = v1 + sixth * (a1 + 2.0 * (b1 + c1) + e1)
            v2 = v2 + sixth * (a2 + 2.0 * (b2 + c2) + e2)
        return [q0, q1, q2], [v0 / s, v1 / s, v2 / s]

    def _passive_torque(self, d0, d1, d2):
        """The ABA torque of a lean stage with the passive joints: drive - b v - c (q - rest), in
        unit time, as control_step's accel, from the stage's (q, v) already in the arguments."""
        (q0, q1, q2), (v0, v1, v2) = self.qa.tolist(), self.va.tolist()
        (b0, b1, b2), (c0, c1, c2), (r0, r1, r2) = self.b, self.c, _REST
        ta = self.ta
        ta[0] = d0 - b0 * v0 - c0 * (q0 - r0)
        ta[1] = d1 - b1 * v1 - c1 * (q1 - r1)
        ta[2] = d2 - b2 * v2 - c2 * (q2 - r2)


def control_step(unit_aba, method, substeps, k, damping, stiffness, q, v, tau):
    """One control step of the scale-s finger, integrated as the unit finger in slowed time.

    With v' = sqrt(s) v and t' = t / sqrt(s), the unit model driven by (tau + passive) / s^4
    reproduces the scale-s finger exactly. The same code serves one finger (arrays of shape (3,))
    and a batch (shape (N, 3), with per-finger constants of shape (N, 1))."""
    vs = k.sqrt_s * v
    h = k.substep(substeps)
    drive = tau * k.inv_s4
    if damping.any() or stiffness.any():
        # passive torque -b v - c (q - rest) in unit time: -b v' / sqrt(s) - c (q - rest), / s^4
        b, c = k.passive(damping, stiffness)

        def accel(qq, vv):
            return unit_aba(qq, vv, drive - b * vv - c * (qq - fg.REST))
    else:

        def accel(qq, vv):
            return unit_aba(qq, vv, drive)

    q, vs = METHODS[method](accel, q, vs, h, substeps)
    return q, vs / k.sqrt_s


def _passive(values, what):
    """Three values >= 0 from numbers or a finger.PASSIVE_PRESETS name (fg.PassiveError otherwise)."""
    return fg.passive_values(values, what)


def check_factors(values, what):
    arr = np.broadcast_to(np.asarray(values, float), (3,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise VariationError(f"{what} must be three finite factors > 0, got {values!r}")
    return arr
