"""What a real finger adds around the dynamics step: actuator lag, gearbox Coulomb friction and a
turned gravity (the options action_lag, joint_friction and gravity_angle of
finger_rl.sim.variations, whose docstring gives their meaning).

All three act on the torque and the state handed to a control step, never inside it, so the
single and the batched step (the C++ one, abaInParallel, the closed form) stay as they are. One
class, Joints, holds them for N fingers as arrays; Joint is one finger's on plain floats, for the
single env, the same operations in the same order, so both envs give the same numbers (Joint's
friction still solves its stick-slip rule with Joints' numpy function).

Friction, per 1 ms step (coulomb_friction). A torque -f sign(v) held through an RK4 step
chatters at v = 0: a joint at rest flips the sign every step. Instead the friction torque of
the step is chosen once, at its start, as the friction of a velocity-level stick-slip rule:
with v_end = v + dt (a_free + D^-1 tau_f) the velocity the step would end with (to first order,
a_free the acceleration without friction), each joint j either sticks (v_end_j = 0, which needs
|tau_f_j| <= f_j: the other torques cannot overcome the friction) or slides with
tau_f_j = -f_j sign(v_end_j), so friction never reverses a velocity within the step. These are
the optimality conditions of the maximal-dissipation rule (tau_f in the box |tau_f| <= f
minimising the kinetic energy at the step's end), which has one solution; with three joints it
is found exactly by trying the 27 stick/slide patterns. The torque is then held through the
step with the others, and a joint that sticks ends the step where it began, at rest (the step's
own motion of it, zero to first order in dt, is dropped), so it neither drifts nor chatters.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from finger_rl.model import finger as fg
from finger_rl.sim.integrators import CONTROL_DT

# each joint sticks (0) or slides against a positive (+1) or a negative (-1) end velocity
_PATTERNS = np.array(list(itertools.product((0, 1, -1), repeat=3)), dtype=float)  # (27, 3)
_PROBE = 0.1  # N m: the torque of the columns of D^-1 measured by ABA (linear in the torque)


def lag_gain(lag_ms: float) -> float:
    """The first-order lag's step gain 1 - exp(-1 ms / tau); 1 for tau = 0 (no lag)."""
    return 1.0 if lag_ms == 0 else -math.expm1(-CONTROL_DT * 1000.0 / lag_ms)


def coulomb_friction(a_free, minv, v, friction, dt=CONTROL_DT):
    """The stick-slip friction torque (N, 3) held through the next step (module docstring), and
    which joints stick (N, 3) bool:
    a_free (N, 3) the accelerations without friction, minv (N, 3, 3) the inverse mass
    matrices, v (N, 3) the velocities, friction (N, 3) the Coulomb torques f >= 0. All 27
    stick/slide patterns are solved at once; the one whose conditions hold (the least violated,
    against round-off) is taken."""
    n = len(v)
    target = v / dt + a_free  # v_end / dt at zero friction
    stick = _PATTERNS == 0  # (27, 3)
    # a stuck joint's row: (D^-1 tau_f)_j = -target_j; a sliding one's: tau_f_j = -pattern_j f_j
    rows = np.where(stick[None, :, :, None], minv[:, None], np.eye(3)[None, None])  # (N, 27, 3, 3)
    rhs = np.where(stick[None], -target[:, None], -_PATTERNS[None] * friction[:, None])  # (N, 27, 3)
    tau = np.linalg.solve(rows, rhs[..., None])[..., 0]
    v_end = target[:, None] + np.einsum("nij,npj->npi", minv, tau)  # / dt
    diag = np.einsum("nii->ni", minv)[:, None]
    over = np.where(stick[None], np.abs(tau) - friction[:, None], 0.0)
    wrong_way = np.where(stick[None], 0.0, np.maximum(-_PATTERNS[None] * v_end, 0.0) / diag)  # N m
    best = np.argmin(np.max(np.maximum(over, wrong_way), axis=2), axis=1)
    return tau[np.arange(n), best], stick[best] & (friction > 0)


class Joints:
    """N fingers' actuator lags, joint friction and gravity angles (one episode's variations),
    with each finger's lag state (the torque applied in its last step)."""

    def __init__(self, n: int):
        self.gain = np.ones(n)  # lag_gain of each finger
        self.applied = np.zeros((n, 3))  # N m, the lag's state
        self.friction = np.zeros((n, 3))  # N m
        self.angle = np.zeros(n)  # rad

    def set(self, i, variation):
        """Finger i's lag, friction and gravity angle from a variations.Variation."""
        self.gain[i] = lag_gain(variation.action_lag)
        self.friction[i] = variation.joint_friction
        self.angle[i] = variation.gravity_angle

    def restart(self, idx):
        """The lag of fingers idx starts again from zero torque (a reset)."""
        self.applied[idx] = 0.0

    def lagged(self, command, rows):
        """The torque (N, 3) applied in this step for the commanded one: the lag filter's new
        state for the fingers `rows` (the others keep theirs), the command itself without lag."""
        lag = self.gain < 1.0
        if not lag.any():
            return command
        state = self.applied + self.gain[:, None] * (command - self.applied)
        self.applied[rows] = state[rows]
        return np.where(lag[:, None], state, command)

    def turned(self, q):
        """The angles at which the model's dynamics are those of the finger under its turned
        gravity: theta1 - phi."""
        if not self.angle.any():
            return q
        q = np.array(q, float)
        q[:, 0] -= self.angle
        return q

    def gravity(self, gravity, q):
        """g(q) (N m) of the fingers under their gravity, from the model's `gravity` function."""
        return gravity(self.turned(q))

    def step(self, step, aba, damping, stiffness, q, v, tau):
        """One control step of every finger with friction and turned gravity: `step(q, v, tau)`
        and `aba(q, v, tau)` the dynamics' (N, 3) functions, damping and stiffness (N, 3)."""
        tau = np.array(tau, float)
        turned = self.angle.any()
        qs = self.turned(q)
        if turned:  # the joint-1 spring sees theta1 - phi in the step: give back k1 phi
            tau[:, 0] -= stiffness[:, 0] * self.angle
        if self.friction.any():
            drive = tau - damping * v - stiffness * (qs - fg.REST)  # the step's torque, passive included
            a_free = aba(qs, v, drive)
            minv = np.empty((len(v), 3, 3))
            for j in range(3):
                probe = drive.copy()
                probe[:, j] += _PROBE
                minv[:, :, j] = (aba(qs, v, probe) - a_free) / _PROBE
            friction, stuck = coulomb_friction(a_free, minv, v, self.friction)
            tau = tau + friction
        q_new, v_new = step(qs, v, tau)
        if self.friction.any() and stuck.any():  # a stuck joint stays where it was, at rest
            q_new, v_new = np.where(stuck, qs, q_new), np.where(stuck, 0.0, v_new)
        if turned:
            q_new = np.array(q_new, float)
            q_new[:, 0] += self.angle
        return q_new, v_new


class Joint:
    """One finger's lag, friction and gravity angle on plain floats, for the single env's step:
    the operations of a Joints of one finger in the same order, so the same numbers, without
    numpy around the lag and the turned gravity (tests/sim/test_hardware_options.py holds the two
    together). The step is the dynamics' own float step (the C++ one where it is built)."""

    def __init__(self, variation):
        self.gain = lag_gain(variation.action_lag)
        self.applied = (0.0, 0.0, 0.0)  # N m, the lag's state
        friction = np.asarray(variation.joint_friction, float)
        self.friction = friction if friction.shape == (3,) else np.full(3, friction)  # N m
        self.rough = any(self.friction.tolist())
        self.angle = float(variation.gravity_angle)

    def lagged(self, t0, t1, t2):
        """The torque applied in this step for the commanded one (Joints.lagged)."""
        g = self.gain
        if g == 1.0:
            return t0, t1, t2
        a0, a1, a2 = self.applied
        self.applied = applied = (a0 + g * (t0 - a0), a1 + g * (t1 - a1), a2 + g * (t2 - a2))
        return applied

    def turned(self, q):
        """Joints.turned of one finger's q (a list of 3)."""
        return [q[0] - self.angle, q[1], q[2]] if self.angle else q

    def step(self, dynamics, q, v, tau):
        """Joints.step of one finger: q, v, tau lists of 3, `dynamics` a FingerDynamics; (q, v) lists."""
        phi = self.angle
        qs = self.turned(q)
        t0, t1, t2 = tau
        if phi:  # the joint-1 spring sees theta1 - phi in the step: give back k1 phi
            t0 = t0 - float(dynamics.stiffness[0]) * phi
        tau = [t0, t1, t2]
        stuck = None
        if self.rough:
            friction, stuck = self._friction(dynamics, qs, v, tau)
            tau = (np.array(tau) + friction).tolist()
        q_new, v_new = dynamics.step_floats(qs, v, tau)
        if stuck is not None and stuck.any():  # a stuck joint stays where it was, at rest
            for j in np.flatnonzero(stuck).tolist():
                q_new[j], v_new[j] = qs[j], 0.0
        if phi:
            q_new[0] = q_new[0] + phi
        return q_new, v_new

    def _friction(self, dynamics, qs, v, tau):
        """coulomb_friction's torque (3,) and stuck joints (3,) for one finger, its accelerations
        and inverse mass matrix measured by ABA as in Joints.step."""
        qs, v = np.array(qs), np.array(v)
        drive = np.array(tau) - dynamics.damping * v - dynamics.stiffness * (qs - fg.REST)
        a_free = dynamics.aba(qs, v, drive)
        probed = np.empty((3, 3))  # row j: ABA with _PROBE more on joint j
        for j in range(3):
            probe = drive.copy()
            probe[j] += _PROBE
            probed[j] = dynamics.aba(qs, v, probe)
        minv = ((probed - a_free) / _PROBE).T
        friction, stuck = coulomb_friction(a_free[None], minv[None], v[None], self.friction[None])
        return friction[0], stuck[0]
