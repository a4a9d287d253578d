"""The desired trajectories (SPEC §4), the selector, and the 40 ms waypoint schedule.

A selector is the pair of weights (w_s, w_l), w_s + w_l = 1, that blends the sinusoidal and the
linear joint paths: theta_d(t) = w_s theta_sin(t) + w_l theta_lin(t), t in [0, 1] s. The paper's
named selectors are (1, 0) sinusoidal, (0, 1) linear and the mixtures M2575, M5050, M7525.
"""

from __future__ import annotations

import math

import numpy as np

from finger_rl import finger as fg
from finger_rl.errors import SelectorError

DURATION = 1.0  # s
CONTROL_DT = 1e-3  # s, one env step
EPISODE_STEPS = 1000
WAYPOINT_PERIOD_STEPS = 40  # 40 ms, one sEMG window
WAYPOINT_STEPS = np.arange(WAYPOINT_PERIOD_STEPS, EPISODE_STEPS + 1, WAYPOINT_PERIOD_STEPS)  # 40, 80, ..., 1000

SELECTORS = {
    "sinusoidal": (1.0, 0.0),
    "linear": (0.0, 1.0),
    "M2575": (0.25, 0.75),
    "M5050": (0.50, 0.50),
    "M7525": (0.75, 0.25),
}


def selector_weights(selector) -> np.ndarray:
    """(w_s, w_l) for a selector name or a pair of weights; SelectorError if invalid."""
    if isinstance(selector, str):
        if selector not in SELECTORS:
            raise SelectorError(f"unknown selector {selector!r}; use one of {', '.join(SELECTORS)} or weights (w_s, w_l)")
        return np.array(SELECTORS[selector])
    try:
        w = np.asarray(selector, dtype=float)
    except (TypeError, ValueError):
        raise SelectorError(f"selector must be a name or two weights (w_s, w_l), got {selector!r}") from None
    if w.shape != (2,):
        raise SelectorError(f"selector weights must be two numbers (w_s, w_l), got {selector!r}")
    if not np.all(np.isfinite(w)):
        raise SelectorError(f"selector weights must be finite, got {tuple(w)}")
    if np.any(w < 0):
        raise SelectorError(f"selector weights must be >= 0, got {tuple(w)}")
    if abs(w.sum() - 1.0) > 1e-9:
        raise SelectorError(f"selector weights must sum to 1, got {tuple(w)} (sum {w.sum():g})")
    return w


def selector_name(weights) -> str:
    w = np.asarray(weights, dtype=float)
    for name, ref in SELECTORS.items():
        if np.allclose(w, ref, atol=1e-12):
            return name
    return f"w_s={w[0]:g},w_l={w[1]:g}"


def parse_selector(text: str):
    """A CLI selector: a name, or 'w_s,w_l'."""
    if "," in text:
        try:
            weights = [float(x) for x in text.split(",")]
        except ValueError:
            raise SelectorError(f"selector weights must be numbers, got {text!r}") from None
        return selector_weights(weights)
    return selector_weights(text)


def _unit_path(t):
    """The shared shapes: sinusoidal u_s(t) = sin(pi t / 2), linear u_l(t) = t, with derivatives."""
    t = np.asarray(t, dtype=float)
    w = math.pi / 2
    us, dus, ddus = np.sin(w * t), w * np.cos(w * t), -w * w * np.sin(w * t)
    ul, dul, ddul = t, np.ones_like(t), np.zeros_like(t)
    return (us, dus, ddus), (ul, dul, ddul)


def desired_joints(selector, t):
    """Desired (theta, theta_dot, theta_ddot), each of shape t.shape + (3,).

    Both paths share theta1 = pi/2 + pi/2 u(t), theta2 = theta3 = pi/2 u(t) (SPEC Eq. 5-10).
    """
    ws, wl = selector_weights(selector)
    (us, dus, ddus), (ul, dul, ddul) = _unit_path(t)
    u, du, ddu = ws * us + wl * ul, ws * dus + wl * dul, ws * ddus + wl * ddul
    half_pi = math.pi / 2
    theta = np.stack([half_pi + half_pi * u, half_pi * u, half_pi * u], axis=-1)
    theta_dot = half_pi * np.stack([du, du, du], axis=-1)
    theta_ddot = half_pi * np.stack([ddu, ddu, ddu], axis=-1)
    return theta, theta_dot, theta_ddot


def desired_fingertip(selector, t, lengths):
    """Desired fingertip (x, y) in m along the continuous path."""
    return fg.fingertip(desired_joints(selector, t)[0], lengths)


def waypoint_time(step):
    """The instant whose desired position is the target during control step k (1-based):
    t_j = 40 ms * ceil(k / 40)."""
    k = np.asarray(step)
    return WAYPOINT_PERIOD_STEPS * CONTROL_DT * np.ceil(k / WAYPOINT_PERIOD_STEPS)


def waypoints(selector, lengths):
    """The 25 desired fingertip waypoints (m), at 40, 80, ..., 1000 ms; shape (25, 2)."""
    return desired_fingertip(selector, WAYPOINT_STEPS * CONTROL_DT, lengths)
