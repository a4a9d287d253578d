"""The meshcat HTML replay: self-contained, small, the intended frames, nothing left running.

The replay is read back by decoding the meshcat commands the HTML carries (each a base64
msgpack blob), so the tests check the scene the browser would build, not our own bookkeeping.
"""

from __future__ import annotations

import base64
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import umsgpack
from conftest import SPEC_L, run_cli, spec_desired_joints, spec_fingertip

from finger_rl.control.controllers import ComputedTorqueController
from finger_rl.errors import FingerRLError
from finger_rl.eval import replay
from finger_rl.eval.meshcat_server import MeshcatServerError, meshcat_server

MAX_BYTES = 5_000_000
# Only XML namespace names may appear; they are identifiers, never fetched.
ALLOWED_URLS = {"http://www.w3.org/1999/xhtml"}


def commands(page):
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', page)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def server_pids():
    out = subprocess.run(
        ["pgrep", "-f", "finger_rl.eval.meshcat_local|meshcat.servers.zmqserver"],
        capture_output=True,
        text=True,
    ).stdout
    return set(out.split())


@pytest.fixture(scope="module")
def one(tmp_path_factory):
    """One 1 s replay of the computed-torque reference, sinusoidal, scale 1."""
    before = server_pids()
    path = replay.write_replay(ComputedTorqueController(), tmp_path_factory.mktemp("replay") / "replay.html")
    page = path.read_text()
    return {"path": path, "page": page, "commands": commands(page), "servers_before": before}


def test_self_contained_and_small(one):
    page = one["page"]
    assert one["path"].stat().st_size < MAX_BYTES
    assert set(re.findall(r"https?://[^\s\"'<>)]+", page)) <= ALLOWED_URLS
    # nothing is loaded from elsewhere: no src/href to another file or host, no external fetch
    assert not re.search(r"<script[^>]+src=|<link[^>]+href=|<img[^>]+src=", page)
    assert not re.search(r"""fetch\(\s*["'](?!data:)""", page)
    assert "MeshCat.Viewer" in page and len(one["commands"]) > 100


def test_scene_holds_meshes_waypoints_path_and_trace(one):
    objects = {c["path"]: c for c in one["commands"] if c["type"] == "set_object"}
    base = "/meshcat/finger_rl/sinusoidal_scale_1"
    finger = [p for p in objects if p.startswith(base + "/finger/")]
    assert len(finger) == 3
    for p in finger:  # the URDF's frustum meshes (STL), not boxes, in the URDF's skin colour
        geometry = objects[p]["object"]["geometries"][0]
        assert geometry["type"] == "_meshfile" and geometry["format"] == "stl"
        assert (
            objects[p]["object"]["materials"][0]["color"] == 0xEDC2A3
        )  # urdf.PHALANX_COLOR (0.93, 0.76, 0.64)
    waypoints = sorted(p for p in objects if p.startswith(base + "/waypoints/"))
    assert len(waypoints) == 25
    transforms = {
        c["path"]: np.array(c["matrix"]).reshape(4, 4).T
        for c in one["commands"]
        if c["type"] == "set_transform"
    }
    # the waypoints are SPEC's desired fingertip at 40, 80, ..., 1000 ms
    t = np.arange(40, 1001, 40) / 1000
    spec = spec_fingertip(spec_desired_joints(1.0, 0.0, t)[0], SPEC_L)
    drawn = np.array([transforms[p][:2, 3] for p in waypoints])
    np.testing.assert_allclose(drawn, spec, atol=1e-9)
    path = objects[base + "/desired_path"]["object"]
    assert path["object"]["type"] == "Line"
    trace = [p for p in objects if p.startswith(base + "/trace/")]
    assert len(trace) >= replay.FRAMES - 2  # one segment per frame the fingertip moved


def test_animation_frames_real_time_and_loop(one):
    (anim,) = [c for c in one["commands"] if c["type"] == "set_animation"]
    assert anim["options"]["play"] is True and math.isinf(anim["options"]["repetitions"])
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    base = "/meshcat/finger_rl/sinusoidal_scale_1"
    links = [p for p in clips if p.startswith(base + "/finger/")]
    assert len(links) == 3
    for p in links:
        clip = clips[p]
        for track in clip["tracks"]:
            times = [k["time"] for k in track["keys"]]
            assert len(times) == replay.FRAMES + 1  # the start pose and one key every 10 ms
            assert times == list(range(replay.FRAMES + 1))
            assert times[-1] / clip["fps"] == pytest.approx(1.0)  # the 1 s episode in 1 s
    # every clip lasts exactly 1 s, so all loop together; trace segments appear in order
    for p, clip in clips.items():
        assert max(k["time"] for tr in clip["tracks"] for k in tr["keys"]) / clip["fps"] == pytest.approx(
            1.0
        ), p
    seg = sorted(p for p in clips if "/trace/" in p)
    shown_at = [next(k["time"] for k in clips[p]["tracks"][0]["keys"] if k["value"]) for p in seg]
    assert shown_at == sorted(shown_at) and clips[seg[0]]["tracks"][0]["keys"][0] == {
        "time": 0,
        "value": False,
    }


def test_link_poses_follow_the_rollout(one):
    """The distal link's animated origin at each frame is SPEC's joint-3 position for the
    rollout's angles at that step."""
    from finger_rl.eval import evaluate as ev

    ro = ev.rollout(ComputedTorqueController(), "sinusoidal", 1.0)
    (anim,) = [c for c in one["commands"] if c["type"] == "set_animation"]
    clip = next(a["clip"] for a in anim["animations"] if a["path"].endswith("/finger/distal_0"))
    positions = np.array(
        [k["value"] for k in next(t for t in clip["tracks"] if t["name"] == ".position")["keys"]]
    )
    steps = np.arange(0, 1001, 1000 // replay.FRAMES)
    q = np.vstack([[math.pi / 2, 0, 0], ro["q"]])[steps]
    phi = np.cumsum(q, axis=1)
    joint3 = np.stack(
        [
            SPEC_L[0] * np.cos(phi[:, 0]) + SPEC_L[1] * np.cos(phi[:, 1]),
            SPEC_L[0] * np.sin(phi[:, 0]) + SPEC_L[1] * np.sin(phi[:, 1]),
        ],
        axis=1,
    )
    np.testing.assert_allclose(positions[:, :2], joint3, atol=1e-9)


def test_view_faces_the_default_camera(one):
    meta = replay.replay_metadata(one["page"])
    cam = np.array(meta["camera"]["position"])
    T = np.array(meta["cells"][0]["model_to_world"])
    normal = T[:3, :3] @ [0, 0, 1]  # the model's z, the normal of its x-y plane
    np.testing.assert_allclose(np.cross(normal, cam / np.linalg.norm(cam)), 0, atol=1e-12)
    assert normal @ cam > 0
    np.testing.assert_allclose(np.cross(cam, [3, 0, 1]), 0, atol=1e-12)  # on meshcat's default camera ray
    # seen from the camera (world z up): the model's x points right and its y (up) points up
    right = np.cross(-cam, [0, 0, 1])
    assert (T[:3, :3] @ [1, 0, 0]) @ right > 0.99 * np.linalg.norm(right)
    assert (T[:3, :3] @ [0, 1, 0])[2] > 0.9
    assert meta["frames"] == replay.FRAMES + 1


def test_no_server_survives(one):
    assert server_pids() <= one["servers_before"]
    with meshcat_server() as (vis, proc):
        assert proc.poll() is None
        assert str(proc.pid) in server_pids()
    assert proc.poll() is not None
    assert str(proc.pid) not in server_pids()


def test_server_that_fails_to_start_is_a_clear_error(tmp_path):
    with pytest.raises(MeshcatServerError, match="could not start the meshcat server: it exited with code 1"):
        with meshcat_server(command=["/bin/false"]):
            pass
    sleeper = "import time; time.sleep(30)  # finger-rl-test-silent-server"
    with pytest.raises(MeshcatServerError, match="did not answer within 0.5 s"):
        with meshcat_server(command=[sys.executable, "-c", sleeper], timeout_s=0.5):
            pass
    # the process that never answered was ended too
    assert subprocess.run(["pgrep", "-f", "finger-rl-test-silent-server"], capture_output=True).stdout == b""
    with pytest.raises(MeshcatServerError, match="could not start the meshcat server"):
        with meshcat_server(command=[str(tmp_path / "no-such-program")]):
            pass
    assert issubclass(MeshcatServerError, FingerRLError)


def test_cli_two_selectors_side_by_side(tmp_path):
    before = server_pids()
    out = tmp_path / "two.html"
    r = run_cli(
        "replay", "--controller", "computed-torque", "--selector", "sinusoidal", "linear", "--out", out
    )
    assert r.returncode == 0, r.stderr
    assert "wrote" in r.stdout and out.is_file()
    meta = replay.replay_metadata(out.read_text())
    cells = {(c["selector"], c["column"], c["row"]) for c in meta["cells"]}
    assert cells == {("sinusoidal", 0, 0), ("linear", 1, 0)}
    assert all(c["steps"] == 1000 and not c["failure"] for c in meta["cells"])
    assert out.stat().st_size < MAX_BYTES
    assert server_pids() <= before


@pytest.mark.parametrize(
    "args, message",
    [
        (["--controller", "computed-torque", "--out", "/proc/no-such-dir/replay.html"], "cannot write"),
        (["/no/such/run", "--out", "{tmp}/r.html"], "no run directory or checkpoint"),
        (
            ["--controller", "computed-torque", "--selector", "sinusoidl", "--out", "{tmp}/r.html"],
            "unknown selector",
        ),
        (["--out", "{tmp}/r.html"], "give exactly one of"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, args, message, capsys):
    from finger_rl.cli import app as cli

    assert cli.main(["replay", *[a.replace("{tmp}", str(tmp_path)) for a in args]]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "r.html").exists()
