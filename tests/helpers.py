"""Helpers that several test modules share (the SPEC restatements and the process helpers are
in conftest.py): the browser tests' camera, colours and Chromium flags; the training tests'
smoke configs and their `finger-rl train` call; the hardware training's tiny config and a
single-env episode; what a hardware policy's C step (finger_rl.deploy.hwcstep.CHardware) refuses."""

from __future__ import annotations

import colorsys
import math
import shutil
from pathlib import Path

import gymnasium
import numpy as np
import torch

from finger_rl import ENV_ID
from finger_rl.cli import app as cli
from finger_rl.model.urdf import PHALANX_COLOR

TINY = (Path(__file__).resolve().parents[1] / "configs" / "smoke.toml").read_text()  # the smoke-test config
# the generalist's training shrunk to seconds (finger_rl.learn.imitation.GeneralistConfig fields)
TINY_GENERALIST = dict(
    demos=3,
    dagger_rounds=1,
    dagger_episodes=2,
    bc_updates=4,
    round_updates=2,
    batch=32,
    hidden=[8, 8],
    select_every=4,
    validation=2,
    horizon=60,
)
# the hardware policy's training shrunk to seconds (finger_rl.learn.hardware.HardwareTrainConfig fields)
TINY_HARDWARE = dict(
    fingers=4,
    horizon=25,
    teacher_batches=1,
    bc_updates=30,
    batch_size=16,
    rl_batches=1,
    critic_warmup=4,
    round_updates=10,
    validation_fingers=2,
    validation_horizon=20,
)

CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None
)
WIDTH, HEIGHT = 800, 600
BUDGETS_MS = (300, 633, 966)  # three virtual times, a third of the 1 s loop apart
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--hide-scrollbars",
    "--host-resolver-rules=MAP * ~NOTFOUND",  # no network: the file must be self-contained
    f"--window-size={WIDTH},{HEIGHT}",
]


def skin_mask(rgb):
    """Pixels of the phalanx colour under meshcat's white lights: its hue and saturation,
    any brightness from shade to full light."""
    h0, s0, _ = colorsys.rgb_to_hsv(*PHALANX_COLOR[:3])
    x = rgb.astype(float) / 255
    mx, mn = x.max(-1), x.min(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(mx > 0, (mx - mn) / mx, 0)
        r, g, b = x[..., 0], x[..., 1], x[..., 2]
        h = (
            np.where(
                mx == r,
                ((g - b) / (mx - mn)) % 6,
                np.where(mx == g, (b - r) / (mx - mn) + 2, (r - g) / (mx - mn) + 4),
            )
            / 6
        )
    return (np.abs(h - h0) < 0.02) & (np.abs(s - s0) < 0.08) & (mx > 0.3)


def project(points_world, camera):
    """Pixel (column, row) of world points for meshcat's perspective camera looking at its
    target with world z up, the image WIDTH x HEIGHT."""
    eye, target = np.array(camera["position"]), np.array(camera["target"])
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.atleast_2d(points_world) - eye
    depth = rel @ forward
    f = 1 / math.tan(math.radians(camera["fov_deg"]) / 2)
    ndc_x = (rel @ right) * f / (depth * WIDTH / HEIGHT)
    ndc_y = (rel @ up) * f / depth
    return np.stack([(ndc_x + 1) / 2 * WIDTH, (1 - ndc_y) / 2 * HEIGHT], axis=-1)


def most_moved(images):
    """The largest number of skin pixels that change between any two of the screenshots, and
    that pair's number of changed pixels of any colour."""
    masks = [skin_mask(img) for img in images]
    pairs = [(i, j) for i in range(len(images)) for j in range(i + 1, len(images))]
    moved = [int((masks[i] ^ masks[j]).sum()) for i, j in pairs]
    i, j = pairs[int(np.argmax(moved))]
    return max(moved), int(np.abs(images[i].astype(int) - images[j].astype(int)).sum(-1).astype(bool).sum())


def smoke_toml(tmp_path, extra="", name="tiny.toml"):
    """The smoke config with top-level fields `extra` (written before its tables)."""
    path = tmp_path / name
    path.write_text(extra + TINY)
    return path


def train_cli(argv):
    return cli.main(["train", "--no-progress", *map(str, argv)])


def env_episode(policy, steps, **env_options):
    """Run `policy` (reset by the caller) in the single env made with `env_options`, from
    reset(seed=0); returns (obs list, actions, terminated)."""
    env = gymnasium.make(ENV_ID, **env_options)
    obs, _ = env.reset(seed=0)
    seen, actions = [], []
    terminated = False
    for _ in range(steps):
        seen.append(obs)
        a = policy(obs)
        actions.append(a)
        obs, _, terminated, _, _ = env.step(a)
        if terminated:
            break
    env.close()
    return seen, np.array(actions), terminated


def net_weights(policy):
    """Copies of a hardware policy's net parameters."""
    return [p.detach().clone() for p in policy.net.parameters()]


def same_nets(a, b):
    for key, part in a["agent"].items():
        if key.endswith("_opt") or not isinstance(part, dict):
            continue
        assert part.keys() == b["agent"][key].keys()
        for k in part:
            assert torch.equal(part[k], b["agent"][key][k]), f"{key}.{k} differs"


# told values (scale, delay, lag) a hardware policy's C step refuses at reset
BAD_TOLD = [
    (0.3, 0, 0.0),
    (float("nan"), 0, 0.0),
    (1.0, -1, 0.0),
    (1.0, 11, 0.0),
    (1.0, 0, -1.0),
    (1.0, 0, 31.0),
    (1.0, 0, float("nan")),
    (1.0, 2.5, 0.0),
    (1.0, True, 0.0),
]


def assert_refuses_told(controller, scale, delay, lag):
    """The C step (a hwcstep.CHardware, reset once before) refuses the told values: a one-line
    FingerRLError, its state as it was, and the C's own BAD_INPUT where the types reach it."""
    import pytest

    from finger_rl.deploy.hwcsource import STATUS
    from finger_rl.errors import FingerRLError

    controller.reset(1.0, 3, 10.0)
    before = bytes(controller.state)
    with pytest.raises(FingerRLError, match="refuses"):
        controller.reset(scale, delay, lag)
    assert bytes(controller.state) == before  # the C leaves the state as it was
    if isinstance(delay, int) and not isinstance(delay, bool):  # the C's own return code
        assert controller._reset(controller._s, scale, delay, lag) == STATUS["BAD_INPUT"]


def assert_refuses_non_finite(controller, obs, index):
    """The C step refuses obs with NaN, inf or -inf at `index`: BAD_INPUT, zero torque, NaN from
    its __call__ and its features, the state unchanged; obs itself is then stepped."""
    from finger_rl.deploy.hwcsource import STATUS

    before = bytes(controller.state)
    for bad in (np.nan, np.inf, -np.inf):
        raw = np.array(obs, float)
        raw[index] = bad
        controller.raw[:] = raw
        controller.out[:] = 7.0
        assert controller.step() == STATUS["BAD_INPUT"] and np.all(controller.out == 0.0)
        assert np.all(np.isnan(controller(raw))) and np.all(np.isnan(controller.features(raw)))
        assert bytes(controller.state) == before
    assert controller.step() == STATUS["BAD_INPUT"]  # raw still holds the -inf
    controller.raw[:] = obs
    assert controller.step() == STATUS["OK"]
