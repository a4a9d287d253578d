"""The desired trajectories (SPEC §4), the selector and its streams, and the 40 ms waypoints.

A selector is the pair of weights (w_s, w_l), w_s + w_l = 1, that blends the sinusoidal and the
linear joint paths: theta_d(t) = w_s theta_sin(t) + w_l theta_lin(t), t in [0, 1] s. The paper's
named selectors are (1, 0) sinusoidal, (0, 1) linear and the mixtures M2575, M5050, M7525.

A selector stream (SPEC §4, moving selectors) gives the weights per control step instead:
w(k) = (w_s(k), w_l(k)) for k = 1..1000, in force at t_k = k ms, and

    theta_d(t_k) = w_s(k) theta_sin(t_k) + w_l(k) theta_lin(t_k).

A waypoint target uses the weights of its own instant t_j = 40 ms ceil(k / 40). Between the
steps (the computed-torque reference samples mid-step) the weights are interpolated linearly,
w(t) = w(k) for t <= 1 ms; the derivatives of theta_d include the weights' change:
theta_d' = w' theta + w theta', theta_d'' = 2 w' theta' + w theta'' (w'' = 0 on each segment;
at a knot t_k the segment ahead is used). A stream is one of
  - an array of shape (1000, 2), row k-1 holding w(k);
  - a named stream, STREAMS below, e.g. "ramp", "swing:linear->M5050@0.25", "step@0.3";
  - the path of a CSV file of 1000 rows "w_s,w_l" (an optional header line, '#' comments).
Each weight must be finite and >= 0, and each pair must sum to 1 within SUM_TOLERANCE.
`selector_weights` gives (2,) for a constant selector or (1000, 2) for a stream; any selector,
constant or not, as per-step weights: `selector_stream`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from finger_rl.errors import SelectorError
from finger_rl.model import finger as fg

DURATION = 1.0  # s
CONTROL_DT = 1e-3  # s, one env step
EPISODE_STEPS = 1000
JUMP = 0.05  # a selector weight change larger than this in one step is a jump of the desired path
WAYPOINT_PERIOD_STEPS = 40  # 40 ms, one sEMG window
# 40, 80, ..., 1000
WAYPOINT_STEPS = np.arange(WAYPOINT_PERIOD_STEPS, EPISODE_STEPS + 1, WAYPOINT_PERIOD_STEPS)
SUM_TOLERANCE = 1e-6  # |w_s + w_l - 1| accepted

SELECTORS = {
    "sinusoidal": (1.0, 0.0),
    "linear": (0.0, 1.0),
    "M2575": (0.25, 0.75),
    "M5050": (0.50, 0.50),
    "M7525": (0.75, 0.25),
}

# Named streams "NAME[:A->B][@T]", A and B constant selectors (names or "w_s,w_l"), T in s;
# each is w(t_k) = A + c(t_k) (B - A) with c in [0, 1], t_k = k ms:
STREAMS = {
    "ramp": "c = min(t / T, 1): from A at t = 0 to B at T, then B (default T = 1 s)",
    "swing": "c = (1 - cos(2 pi t / T)) / 2: from A to B and back every T (default T = 0.5 s)",
    "step": "c = 0 before T, 1 from T on: A, then B from step T / 1 ms (default T = 0.5 s)",
}
STREAM_DEFAULTS = {"ramp": 1.0, "swing": 0.5, "step": 0.5}  # T, s
STREAM_ENDS = ("sinusoidal", "linear")  # default A -> B


def named_stream(text: str) -> np.ndarray:
    """The (1000, 2) weights of a named stream "NAME[:A->B][@T]" (see STREAMS)."""
    head, _, period = text.partition("@")
    name, colon, ends = head.partition(":")
    if name not in STREAMS:
        raise SelectorError(f"unknown selector stream {name!r}; use one of {', '.join(STREAMS)}")
    a_name, b_name = STREAM_ENDS
    if colon:
        a_name, arrow, b_name = ends.partition("->")
        if not arrow or not a_name or not b_name:
            raise SelectorError(
                f"selector stream {text!r}: write the ends as NAME:A->B, e.g. {name}:sinusoidal->linear"
            )
    a, b = parse_selector(a_name.strip()), parse_selector(b_name.strip())
    if a.ndim != 1 or b.ndim != 1:
        raise SelectorError(f"selector stream {text!r}: its ends must be constant selectors")
    T = STREAM_DEFAULTS[name]
    if period:
        try:
            T = float(period)
        except ValueError:
            raise SelectorError(
                f"selector stream {text!r}: the time after '@' must be a number of seconds"
            ) from None
        if not math.isfinite(T) or T <= 0 or (name != "swing" and T > DURATION):
            raise SelectorError(
                f"selector stream {text!r}: T must be in (0, {DURATION:g}] s"
                + (" (any T > 0 for swing)" if name == "swing" else "")
            )
    t = np.arange(1, EPISODE_STEPS + 1) * CONTROL_DT
    if name == "ramp":
        c = np.minimum(t / T, 1.0)
    elif name == "swing":
        c = 0.5 * (1.0 - np.cos(2.0 * math.pi * t / T))
    else:  # step; compared in whole steps so that T = 0.5 switches at exactly k = 500
        c = (np.arange(1, EPISODE_STEPS + 1) >= round(T / CONTROL_DT)).astype(float)
    return a[None, :] + c[:, None] * (b - a)[None, :]


def read_stream_csv(path) -> np.ndarray:
    """The (1000, 2) weights in a CSV file: 1000 rows "w_s,w_l" (optional header, '#' comments)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SelectorError(f"selector stream file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SelectorError(f"cannot read selector stream file {path}: {exc}") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(",")]
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if not rows and all(c.replace("_", "").isalpha() for c in cells):
                continue  # a header such as "w_s,w_l"
            raise SelectorError(f"{path} line {n}: weights must be numbers, got {line!r}") from None
        if len(values) != 2:
            raise SelectorError(f"{path} line {n}: need two weights w_s,w_l, got {len(values)}")
        rows.append(values)
    if len(rows) != EPISODE_STEPS:
        raise SelectorError(
            f"{path}: a selector stream needs {EPISODE_STEPS} rows w_s,w_l (one per step), got {len(rows)}"
        )
    return np.array(rows)


def _check_weights(w: np.ndarray, what: str) -> np.ndarray:
    """w of shape (2,) or (1000, 2): finite, >= 0, each pair summing to 1 (SelectorError)."""
    if w.shape == (2,):  # the common case, checked on floats (a controller checks its selector every step)
        ws, wl = float(w[0]), float(w[1])
        if (
            math.isfinite(ws)
            and math.isfinite(wl)
            and ws >= 0.0
            and wl >= 0.0
            and abs(ws + wl - 1.0) <= SUM_TOLERANCE
        ):
            return w
    rows = w.reshape(-1, 2)
    pair = lambda i: f"({rows[i, 0]:g}, {rows[i, 1]:g})"  # noqa: E731
    where = (lambda i: "") if w.ndim == 1 else (lambda i: f" at step {i + 1}")
    bad = np.flatnonzero(~np.all(np.isfinite(rows), axis=1))
    if bad.size:
        raise SelectorError(f"{what} weights must be finite, got {pair(bad[0])}{where(bad[0])}")
    bad = np.flatnonzero(np.any(rows < 0, axis=1))
    if bad.size:
        raise SelectorError(f"{what} weights must be >= 0, got {pair(bad[0])}{where(bad[0])}")
    bad = np.flatnonzero(np.abs(rows.sum(axis=1) - 1.0) > SUM_TOLERANCE)
    if bad.size:
        raise SelectorError(
            f"{what} weights must sum to 1, got {pair(bad[0])} (sum {rows[bad[0]].sum():g}){where(bad[0])}"
        )
    return w


def selector_weights(selector) -> np.ndarray:
    """The weights of any selector: (w_s, w_l) of shape (2,) for a name or a pair of weights,
    (1000, 2) for a stream (an array, a STREAMS name or a CSV path); SelectorError if invalid."""
    if isinstance(selector, Path) or (isinstance(selector, str) and selector.lower().endswith(".csv")):
        return _check_weights(read_stream_csv(selector), f"selector stream {selector}")
    if isinstance(selector, str):
        if selector in SELECTORS:
            return np.array(SELECTORS[selector])
        if selector.partition("@")[0].partition(":")[0] in STREAMS:
            return _check_weights(named_stream(selector), f"selector stream {selector!r}")
        raise SelectorError(
            f"unknown selector {selector!r}; use one of {', '.join(SELECTORS)}, weights (w_s, w_l), "
            f"a stream ({', '.join(STREAMS)}, a (1000, 2) array or a .csv file)"
        )
    try:
        w = np.array(selector, dtype=float)
    except (TypeError, ValueError):
        raise SelectorError(
            f"selector must be a name, two weights (w_s, w_l) or a (1000, 2) stream, got {selector!r}"
        ) from None
    if w.shape == (2,):
        return _check_weights(w, "selector")
    if w.shape == (EPISODE_STEPS, 2):
        return _check_weights(w, "selector stream")
    if w.ndim == 2 and w.shape[1] == 2:
        raise SelectorError(
            f"a selector stream needs {EPISODE_STEPS} rows (one per step), got shape {w.shape}"
        )
    raise SelectorError(
        "selector weights must be two numbers (w_s, w_l) or "
        f"a ({EPISODE_STEPS}, 2) stream, got shape {w.shape}"
    )


def is_stream(weights) -> bool:
    """Whether selector_weights gave a stream (1000, 2) rather than a constant pair."""
    return np.ndim(weights) == 2


def selector_stream(selector) -> np.ndarray:
    """Per-step weights (1000, 2) of any selector (a constant one repeated), row k-1 = w(k)."""
    w = selector_weights(selector)
    return w.copy() if is_stream(w) else np.tile(w, (EPISODE_STEPS, 1))


def selector_name(weights) -> str:
    w = np.asarray(weights, dtype=float)
    if is_stream(w):
        if np.all(w == w[0]):
            return selector_name(w[0])
        return "stream"
    for name, ref in SELECTORS.items():
        if np.allclose(w, ref, atol=1e-12):
            return name
    return f"w_s={w[0]:g},w_l={w[1]:g}"


def parse_selector(text: str):
    """A CLI selector: a name, 'w_s,w_l', a named stream or a CSV path."""
    if "," in text and not text.lower().endswith(".csv") and "->" not in text:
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


def _joints(u, du, ddu, offset=1.0):
    """theta1 = offset pi/2 + pi/2 u, theta2 = theta3 = pi/2 u, and the derivatives."""
    half_pi = math.pi / 2
    theta = np.stack([offset * half_pi + half_pi * u, half_pi * u, half_pi * u], axis=-1)
    return theta, half_pi * np.stack([du, du, du], axis=-1), half_pi * np.stack([ddu, ddu, ddu], axis=-1)


def stream_at(stream, t):
    """The weights w(t) and their rate w'(t) (1/s) of a (1000, 2) stream at times t, each of
    shape t.shape + (2,): linear between the steps, w(1) before t_1 and w(1000) after t_1000."""
    x = np.asarray(t, dtype=float) / CONTROL_DT
    near = np.rint(x)
    x = np.where(np.abs(x - near) < 1e-6, near, x)  # a knot t_k exactly, despite rounding
    k = np.clip(np.floor(x), 1, EPISODE_STEPS - 1).astype(int)  # the segment [t_k, t_k+1]
    inside = (x >= 1) & (x < EPISODE_STEPS)
    frac = np.where(inside, x - k, np.where(x >= EPISODE_STEPS, 1.0, 0.0))[..., None]
    lo, hi = stream[k - 1], stream[k]
    return lo + frac * (hi - lo), np.where(inside[..., None], (hi - lo) / CONTROL_DT, 0.0)


def desired_joints(selector, t):
    """Desired (theta, theta_dot, theta_ddot), each of shape t.shape + (3,).

    Both paths share theta1 = pi/2 + pi/2 u(t), theta2 = theta3 = pi/2 u(t) (SPEC Eq. 5-10).
    A stream blends the two paths' angles with the weights in force at t (module docstring).
    """
    w = selector_weights(selector)
    (us, dus, ddus), (ul, dul, ddul) = _unit_path(t)
    if not is_stream(w):
        ws, wl = w
        return _joints(ws * us + wl * ul, ws * dus + wl * dul, ws * ddus + wl * ddul)
    wt, dwt = stream_at(w, t)
    ws, wl, dws, dwl = wt[..., 0], wt[..., 1], dwt[..., 0], dwt[..., 1]
    # theta_d = w_s theta_sin + w_l theta_lin, theta = pi/2 (1, 0, 0) + pi/2 u (1, 1, 1)
    u = ws * us + wl * ul
    du = dws * us + dwl * ul + ws * dus + wl * dul
    ddu = 2.0 * (dws * dus + dwl * dul) + ws * ddus + wl * ddul
    theta, theta_dot, theta_ddot = _joints(u, du, ddu, offset=ws + wl)
    theta_dot[..., 0] += (dws + dwl) * (math.pi / 2)  # the offset's own rate (0 when w_s + w_l = 1 exactly)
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


def waypoint_targets(selector, lengths) -> np.ndarray:
    """The target during each step k = 1..1000, shape (1000, 2): the desired fingertip at
    t_j = 40 ms ceil(k / 40)."""
    steps = np.arange(1, EPISODE_STEPS + 1)
    return desired_fingertip(selector, waypoint_time(steps), lengths)
