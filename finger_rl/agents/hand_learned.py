"""The learned hand controller: one network shared by the four long fingers, one for the thumb.

Each long finger is an independent planar chain on a fixed palm, so one network maps a finger's
own inputs to its three torques, for any of the four:

    long:  (t, w_s, w_l, theta (3), theta_dot (3), finger one-hot (4), finger scale s,
            start/end clocks (3), closeness to the lower and upper range edges (3 + 3)) -> 3 actions
    thumb: (t, w_s, w_l, theta (4), theta_dot (4), thumb scale s, start/end clocks (3)) -> 4 actions

Inputs are standardized. The clocks exp(-t / 3 ms), exp(-t / 20 ms), exp(-(1 s - t) / 20 ms) and
the edge closeness tanh(gap / 5 mrad) resolve the first and last milliseconds, where the
demonstrator's action changes within a step and the long fingers sit on their range edges;
standardized time alone moves by 0.003 standard deviations per step there. Each output is in
units of its (digit, joint)'s label spread times s^5 (the scaling law: torques grow as s^4 to
s^5), so the light distal joints and the small hands weigh as much in the loss as the rest. Both
are trained by behaviour cloning on the hand's computed-torque controller, with DART noise
(Laskey et al., "DART: Noise Injection for Robust Imitation Learning", CoRL 2017): the
demonstrator's action plus noise is executed, the clean action at the state reached is the
label. The first steps (every long finger starts on its range's lower edge) and the last 100
(its paths end on the upper edges) count more. Every `check_every` updates both nets are checked
by noiseless episodes at the goal's 8 hand scales x 2 selectors in one batched run, and the best
is kept. The training (training.py) is seeded and runs on one CPU thread; same seed, same
weights.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from finger_rl.errors import CheckpointError
from finger_rl.io import first_line, load_safe
from finger_rl.model import hand as an

POLICY_FORMAT = "finger_rl/hand-policy-v1"
SHIPPED = Path(__file__).parents[1] / "pretrained" / "hand_policy.pt"
LONG_INPUTS, THUMB_INPUTS = 23, 15
LONG_SCALE_COLUMN, THUMB_SCALE_COLUMN = 13, 11
EDGE_MRAD, CLOCKS_S = 5.0, (3e-3, 20e-3)
_T, _SEL, _Q, _V = 0, slice(1, 11), slice(11, 11 + an.NQ), slice(11 + an.NQ, 11 + 2 * an.NQ)


def _clocks(t):
    fast, slow = CLOCKS_S
    return np.column_stack([np.exp(-t / fast), np.exp(-t / slow), np.exp(-(1.0 - t) / slow)])


def long_features(obs, digit_scales):
    """(N, 43) observations and (N, 5) digit scales -> (N, 4, 23) inputs of the long-finger net."""
    obs = np.atleast_2d(obs)
    n = len(obs)
    sel = obs[:, _SEL].reshape(n, len(an.DIGITS), 2)
    clocks = _clocks(obs[:, _T])
    rows = []
    for i, d in enumerate(an.LONG_FINGERS):
        s = an.DOF_SLICES[d]
        q = obs[:, _Q][:, s]
        onehot = np.zeros((n, 4))
        onehot[:, i] = 1.0
        gaps = np.tanh(np.column_stack([q - an.LOWER[s], an.UPPER[s] - q]) * (1e3 / EDGE_MRAD))
        rows.append(
            np.column_stack(
                [obs[:, _T], sel[:, i + 1], q, obs[:, _V][:, s], onehot, digit_scales[:, i + 1], clocks, gaps]
            )
        )
    return np.stack(rows, axis=1)


def thumb_features(obs, digit_scales):
    """(N, 43), (N, 5) -> (N, 15) inputs of the thumb net."""
    obs = np.atleast_2d(obs)
    s = an.DOF_SLICES["thumb"]
    return np.column_stack(
        [obs[:, _T], obs[:, 1:3], obs[:, _Q][:, s], obs[:, _V][:, s], digit_scales[:, 0], _clocks(obs[:, _T])]
    )


class DigitNet(nn.Module):
    """MLP with standardized inputs; outputs times a per-(group, joint) scale. `groups` is the
    number of digits sharing the net (4 long fingers, 1 thumb); a long-finger input names its
    group by the one-hot at columns 9-12."""

    def __init__(self, n_in, n_out, hidden=(256, 256), groups=1, scale_column=LONG_SCALE_COLUMN):
        super().__init__()
        self.scale_column = scale_column
        layers, width = [], n_in
        for h in hidden:
            layers += [nn.Linear(width, h), nn.SiLU()]
            width = h
        layers.append(nn.Linear(width, n_out))
        self.body = nn.Sequential(*layers)
        self.groups = groups
        self.register_buffer("in_mean", torch.zeros(n_in))
        self.register_buffer("in_std", torch.ones(n_in))
        self.register_buffer("out_scale", torch.ones(groups, n_out))

    def group_scale(self, x):
        """Each row's output unit: its (digit, joint) label spread times s^5."""
        size = x[:, self.scale_column : self.scale_column + 1] ** 5
        if self.groups == 1:
            return self.out_scale[0] * size
        return (x[:, 9:13] @ self.out_scale) * size

    def normalized(self, x):
        """The net's output in label-spread units (what the loss compares)."""
        return self.body((x - self.in_mean) / self.in_std)

    def forward(self, x):
        return self.normalized(x) * self.group_scale(x)


def make_nets(hidden):
    """(long-finger net, thumb net), untrained."""
    return (
        DigitNet(LONG_INPUTS, 3, hidden, groups=4, scale_column=LONG_SCALE_COLUMN),
        DigitNet(THUMB_INPUTS, 4, hidden, scale_column=THUMB_SCALE_COLUMN),
    )


class HandPolicy:
    """A deterministic hand controller: obs (43,) -> action (16,), or act(obs (N, 43), digit
    scales (N, 5)) -> (N, 16). It knows the hand's size from reset(scale=, finger_scales=), as
    a prosthesis knows its own (the env's observation does not carry it)."""

    def __init__(
        self, long_net: DigitNet, thumb_net: DigitNet, info: dict | None = None, source: str = "memory"
    ):
        self.long_net, self.thumb_net = long_net.eval(), thumb_net.eval()
        self.info = dict(info or {})
        self.source = source
        self.digit_scales = np.ones(len(an.DIGITS))

    def reset(self, selector=None, scale=None, finger_scales=None):
        if scale is not None or finger_scales is not None:
            hand = an.Hand(1.0 if scale is None else scale, finger_scales)
            self.digit_scales = np.array([hand.finger_scales[d] for d in an.DIGITS])

    @torch.no_grad()
    def act(self, obs, digit_scales):
        obs = np.atleast_2d(np.asarray(obs, float))
        n = len(obs)
        scales = np.broadcast_to(np.asarray(digit_scales, float), (n, len(an.DIGITS)))
        x_long = torch.as_tensor(long_features(obs, scales).reshape(n * 4, LONG_INPUTS), dtype=torch.float32)
        x_thumb = torch.as_tensor(thumb_features(obs, scales), dtype=torch.float32)
        out = np.empty((n, an.NQ))
        out[:, an.DOF_SLICES["thumb"]] = self.thumb_net(x_thumb).double().numpy()
        out[:, an.DOF_SLICES["index"].start :] = self.long_net(x_long).double().numpy().reshape(n, 12)
        return np.clip(out, -1.0, 1.0)

    def __call__(self, obs):
        obs = np.asarray(obs, float)
        out = self.act(obs, self.digit_scales)
        return out[0] if obs.ndim == 1 else out

    def state(self) -> dict:
        return {
            "format": POLICY_FORMAT,
            "long": self.long_net.state_dict(),
            "thumb": self.thumb_net.state_dict(),
            "hidden": list(_hidden(self.long_net)),
            "info": self.info,
        }


def _hidden(net):
    return tuple(m.out_features for m in net.body if isinstance(m, nn.Linear))[:-1]


def load(source="shipped") -> HandPolicy:
    """The shipped hand policy ("shipped") or a file written by training.train; a one-line
    CheckpointError for anything else. Never executes code from the file (io.load_safe)."""
    path = SHIPPED if str(source) == "shipped" else Path(source)
    if not path.is_file():
        raise CheckpointError(
            f"no hand policy file at {path}"
            + (" (train one: see README, 'The whole hand')" if path == SHIPPED else "")
        )
    data = load_safe(path, "hand policy file")
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        raise CheckpointError(f"{path} is not a finger_rl hand policy file")
    try:
        long_net, thumb_net = make_nets(tuple(int(h) for h in data["hidden"]))
        long_net.load_state_dict(data["long"])
        thumb_net.load_state_dict(data["thumb"])
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        why = f"{type(exc).__name__}: {first_line(exc, 100)}"
        raise CheckpointError(f"{path} does not match the hand policy's networks ({why})") from None
    return HandPolicy(long_net, thumb_net, data.get("info"), str(path))
