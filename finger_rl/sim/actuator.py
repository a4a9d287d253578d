"""What a real finger adds around the dynamics step: actuator lag, gearbox Coulomb friction and a
turned gravity (the options action_lag, joint_friction and gravity_angle of
finger_rl.sim.variations, whose docstring gives their meaning).

All three act on the torque and the state handed to a control step, never inside it, so the
single and the batched step (the C++ one, abaInParallel, the closed form) stay as they are. One
class, Joints, holds them for N fingers as arrays; the single env is a batch of one, so both
envs run the same arithmetic and give the same numbers.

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
