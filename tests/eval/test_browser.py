"""A real browser opens a replay from disk: headless Chromium (Debian's `chromium`, which
`make test` installs) renders it with network access blocked and takes screenshots.

- The finger's skin colour (urdf.PHALANX_COLOR) appears where the camera should see the
  finger: at its base joint, which every pose keeps in place, and only inside the disc the
  finger can reach. The expected pixels come from a pinhole projection of the scene summary
  the file carries (camera and the finger's model-to-world transform).
- Screenshots at three virtual times a third of the 1 s loop apart are not all alike where the
  finger is, so the motion really plays. Three, not two: the paths are symmetric in time, so
  two shots can land on one pose by chance (a CI run saw 158 changed pixels where a quiet run
  sees 44,000, when each shot was a browser of its own that started the loop at its own
  moment). The three are now taken from one page on its virtual clock (conftest's
  chromium_screenshots), paused between shots, so they are exactly a third of the loop apart
  whatever the load, and the browser's start and software rendering are paid once.

Skipped only when no Chromium can be found, which `make browser` reports when it cannot
install one.
"""

from __future__ import annotations

import colorsys
import math
import shutil

import numpy as np
import pytest
from conftest import SPEC_L, chromium_screenshots

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.eval import replay
from finger_rl.model.urdf import PHALANX_COLOR

CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None
)
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium on PATH: `make browser` (run by `make "
    "test`) could not install Debian's chromium here",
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


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("browser")
    path = replay.write_replay(ComputedTorqueController(), tmp / "replay.html")
    images = chromium_screenshots(CHROMIUM, FLAGS, path, tmp, BUDGETS_MS)
    return {"images": images, "meta": replay.replay_metadata(path.read_text())}


@pytest.mark.heavy(6)
def test_finger_colour_where_the_finger_is(shots):
    meta = shots["meta"]
    (cell,) = meta["cells"]
    T = np.array(cell["model_to_world"])
    reach = SPEC_L.sum() + 0.02  # the fingertip's reach plus the widest phalanx half-width
    base = project(T[:3, 3], meta["camera"])[0]
    ring = np.array(
        [[reach * math.cos(a), reach * math.sin(a), 0.0, 1.0] for a in np.linspace(0, 2 * math.pi, 72)]
    )
    disc = project((ring @ T.T)[:, :3], meta["camera"])
    disc_radius = np.linalg.norm(disc - base, axis=1).max()
    # 6 mm on screen
    near = np.linalg.norm(project((np.array([0.006, 0, 0, 1]) @ T.T)[:3], meta["camera"]) - base)
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    dist = np.hypot(cols - base[0], rows - base[1])
    assert 0 < base[0] < WIDTH and 0 < base[1] < HEIGHT
    for img in shots["images"]:
        assert img.shape == (HEIGHT, WIDTH, 3)
        skin = skin_mask(img)
        assert skin.sum() > 2000, "the finger is (nearly) not drawn"
        # at the base joint: the proximal phalanx starts there in every pose
        assert skin[dist < max(near, 4)].mean() > 0.3, (base, skin[dist < 20].mean())
        # and nowhere the finger cannot reach
        assert skin[dist > disc_radius * 1.05].sum() < 0.01 * skin.sum()


def most_moved(images):
    """The largest number of skin pixels that change between any two of the screenshots, and
    that pair's number of changed pixels of any colour."""
    masks = [skin_mask(img) for img in images]
    pairs = [(i, j) for i in range(len(images)) for j in range(i + 1, len(images))]
    moved = [int((masks[i] ^ masks[j]).sum()) for i, j in pairs]
    i, j = pairs[int(np.argmax(moved))]
    return max(moved), int(np.abs(images[i].astype(int) - images[j].astype(int)).sum(-1).astype(bool).sum())


def test_the_motion_plays(shots):
    skin, any_colour = most_moved(shots["images"])
    assert skin > 500, "the finger is in the same place at every virtual time"
    assert any_colour > 1000
