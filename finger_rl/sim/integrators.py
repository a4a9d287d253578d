"""The integrators of the 1 ms control step: Runge-Kutta 4, semi-implicit Euler and
Dormand-Prince 5(4), each at a fixed step, on an acceleration function accel(q, v).

They work on numpy arrays of shape (3,) for one finger or (N, 3) for a batch, so the single and
the batched step share them (dynamics.control_step). FingerDynamics.step_floats and
native_step.cpp write RK4 out again on floats, with the same operations in the same order.
"""

from __future__ import annotations

from finger_rl.errors import FingerRLError

CONTROL_DT = 1e-3  # s
PAPER_DT = 1e-5  # s
DEFAULT_INTEGRATOR = "rk4-2"  # scripts/integrator_study.py: fastest within 1 um of paper


class IntegratorError(FingerRLError, ValueError):
    """An unknown integrator name."""


def parse_integrator(name: str):
    """(method, substeps) for an integrator name."""
    if name == "paper":
        return "dopri5", int(round(CONTROL_DT / PAPER_DT))
    method, _, n = str(name).partition("-")
    if method in ("rk4", "euler", "dopri5") and n.isdigit() and int(n) >= 1:
        return method, int(n)
    raise IntegratorError(
        f"unknown integrator {name!r}; use 'paper', 'rk4-N', "
        f"'euler-N' or 'dopri5-N' (default {DEFAULT_INTEGRATOR})"
    )


def rk4(accel, q, v, h, n):
    half, sixth = 0.5 * h, h / 6.0
    for _ in range(n):
        a1 = accel(q, v)
        q2, v2 = q + half * v, v + half * a1
        a2 = accel(q2, v2)
        q3, v3 = q + half * v2, v + half * a2
        a3 = accel(q3, v3)
        q4, v4 = q + h * v3, v + h * a3
        a4 = accel(q4, v4)
        q = q + sixth * (v + 2.0 * (v2 + v3) + v4)
        v = v + sixth * (a1 + 2.0 * (a2 + a3) + a4)
    return q, v


def euler(accel, q, v, h, n):
    for _ in range(n):
        v = v + h * accel(q, v)
        q = q + h * v
    return q, v


# Dormand-Prince 5(4) tableau; the 5th-order solution is propagated.
# the stages' times: unused, the finger's equations do not depend on t
_DP_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0)
_DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
_DP_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)


def dopri5(accel, q, v, h, n):
    for _ in range(n):
        kq, kv = [], []
        for row in _DP_A:
            qi, vi = q, v
            for a, dq, dv in zip(row, kq, kv, strict=True):
                if a:
                    qi = qi + (h * a) * dq
                    vi = vi + (h * a) * dv
            kq.append(vi)
            kv.append(accel(qi, vi))
        for b, dq, dv in zip(_DP_B, kq, kv, strict=True):
            if b:
                q = q + (h * b) * dq
                v = v + (h * b) * dv
    return q, v


# name in an integrator spec -> (accel, q, v, h, n) -> (q, v)
METHODS = {"rk4": rk4, "euler": euler, "dopri5": dopri5}
