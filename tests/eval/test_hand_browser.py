"""A real browser opens the hand's replay from disk: headless Chromium (`make browser`) renders
it with network access blocked, as tests/eval/test_browser.py does for the finger (its camera
projection, skin-colour mask and flags are reused from there).

- The skin colour appears where the camera should see the index finger's base (its MCP
  joint, which every pose keeps in place), from a pinhole projection of the scene summary the
  file carries.
- Of three screenshots a third of the loop apart, some two differ: the motion plays.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import chromium_screenshots
from helpers import BUDGETS_MS, CHROMIUM, FLAGS, HEIGHT, WIDTH, most_moved, project, skin_mask

from finger_rl.control.hand_controllers import HandComputedTorqueController
from finger_rl.eval import hand_replay, replay

pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium on PATH: `make browser` (run by `make "
    "test`) could not install Debian's chromium here",
)


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hand-browser")
    path = hand_replay.write_replay(HandComputedTorqueController(), tmp / "hand.html", frames=20)
    images = chromium_screenshots(CHROMIUM, FLAGS, path, tmp, BUDGETS_MS)
    return {"images": images, "meta": replay.replay_metadata(path.read_text())}


@pytest.mark.heavy(8)
def test_skin_where_the_index_finger_starts(shots):
    (cell,) = shots["meta"]["cells"]
    T = np.array(cell["model_to_world"])
    camera = shots["meta"]["camera"]
    index_base = np.array(cell["bases"][1] + [1.0])
    base = project((T @ index_base)[:3], camera)[0]
    up = project((T @ (index_base + [0.0, 0.006, 0.0, 0.0]))[:3], camera)[0]  # 6 mm along the finger at rest
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    assert 0 < base[0] < WIDTH and 0 < base[1] < HEIGHT
    near = np.hypot(cols - base[0], rows - base[1]) < max(np.linalg.norm(up - base), 4)
    for img in shots["images"]:
        skin = skin_mask(img)
        assert skin.sum() > 2000, "the hand is (nearly) not drawn"
        assert skin[near].mean() > 0.3, (base, skin[near].mean())


def test_the_hand_moves(shots):
    skin, _ = most_moved(shots["images"])
    assert skin > 500, "the hand is in the same place at every virtual time"
