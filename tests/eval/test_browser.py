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

import math

import numpy as np
import pytest
from conftest import SPEC_L, chromium_screenshots
from helpers import BUDGETS_MS, CHROMIUM, FLAGS, HEIGHT, WIDTH, most_moved, project, skin_mask

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.eval import replay

pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium on PATH: `make browser` (run by `make "
    "test`) could not install Debian's chromium here",
)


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


def test_the_motion_plays(shots):
    skin, any_colour = most_moved(shots["images"])
    assert skin > 500, "the finger is in the same place at every virtual time"
    assert any_colour > 1000
