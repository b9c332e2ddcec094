"""The 3-D playback (qpwbc.viz): the file's content decoded here, then the page in headless Chromium.

The decoded scene is checked against pinocchio (the placement of the right hand's mesh at the
last keyframe is its ``oMg`` at the last logged ``q``) and against the visual model (each mesh
file is stored once, also with two robots). The browser test loads the file in Debian's
``chromium`` through ``playwright-core`` (tests/browser/snapshot.mjs) and checks what a person
would see: no console error, no network request, the robot drawn (the canvas differs from the
same view with the robots hidden), and the hand moved (two screenshots at t = 0 and at the end
differ around where pinocchio puts the hand, projected by the page's camera, and not in an
empty corner). Without chromium, node or playwright-core the browser test is skipped and says
which is missing; ``.ci/run`` installs them.
"""
from __future__ import annotations

import base64
import gzip
import json
import re
import shutil
import struct
import subprocess
from functools import lru_cache

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import umsgpack

from conftest import FRAMES
from qpwbc import QPController, load_scenario
from qpwbc.sim import simulate
from qpwbc.spec import data_dir
from qpwbc.viz import visual_model, write_html
from test_cli import run_cli

REACH = data_dir("tasks") / "free_space_reach.yaml"
BROWSER = Path(__file__).resolve().parent / "browser"
HAND = FRAMES["talos"][0]


@lru_cache(maxsize=None)
def reach():
    """The default scenario's closed loop (scenario, log)."""
    scn = load_scenario(REACH)
    log = simulate(scn.robot, QPController(scn.robot, scn.stack, scn.constraints), scn.q0, scn.v0, scn.dt,
                   scn.duration, progress=False)
    return scn, log


def decode(path) -> tuple[list, list]:
    """``(blobs, commands)`` of a written page: the packed scene unpacked by its documented format."""
    text = path.read_text()
    scene = re.search(r'<script type="application/octet-stream" id="qpwbc-scene">(.*?)</script>', text, re.S).group(1)
    raw = gzip.decompress(base64.b64decode(scene))
    blobs, commands, at = [], [], 0
    while at < len(raw):
        kind, length = struct.unpack_from("<BI", raw, at)
        body = raw[at + 5:at + 5 + length]
        at += 5 + length
        (commands if kind == 2 else blobs).append(umsgpack.unpackb(body) if kind == 2 else body)
    return blobs, commands


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    scn, log = reach()
    out = tmp_path_factory.mktemp("viz")
    single = write_html(log, out / "reach.html", scn.robot, scn.stack, title="reach")
    double = write_html({"qp": log, "analytic": log}, out / "compare.html", scn.robot, scn.stack)
    return {"single": (out / "reach.html", single), "double": (out / "compare.html", double)}


def test_page_is_self_contained_and_sane_in_size(pages):
    for path, info in pages.values():
        text = path.read_text()
        assert info["bytes"] == path.stat().st_size < 8e6
        assert not re.search(r"<script[^>]+src=", text) and not re.search(r"<link[^>]+href=", text)


@pytest.mark.parametrize("which", ["single", "double"])
def test_each_mesh_file_is_stored_once(pages, which):
    robot = reach()[0].robot
    meshes = {obj.meshPath for obj in visual_model(robot).geometryObjects if obj.meshPath.lower().endswith(".stl")}
    blobs, commands = decode(pages[which][0])
    assert len(blobs) == len(meshes)
    assert sum(len(blob) for blob in blobs) == sum(len(open(m, "rb").read()) for m in meshes)

    def largest_bytes(value) -> int:   # the commands only refer to the meshes
        if isinstance(value, dict):
            value = list(value.values())
        if isinstance(value, list):
            return max(map(largest_bytes, value), default=0)
        return len(value.data) if isinstance(value, umsgpack.Ext) else len(value) if isinstance(value, bytes) else 0
    assert largest_bytes(commands) < 1024


def test_keyframes_are_the_logged_placements_in_real_time(pages):
    scn, log = reach()
    _, commands = decode(pages["single"][0])
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in animation["animations"]}
    geometry = visual_model(scn.robot)
    gid = next(i for i, obj in enumerate(geometry.geometryObjects) if obj.parentFrame == scn.robot.model.getFrameId(HAND))
    clip = clips[f"/meshcat/talos/visuals/{geometry.geometryObjects[gid].name}"]
    position = next(track for track in clip["tracks"] if track["name"] == ".position")
    times = np.array([key["time"] for key in position["keys"]]) / clip["fps"]
    assert times[0] == 0 and times[-1] == pytest.approx(log.t[-1], abs=1e-6)   # plays at the log's own time
    assert 25 < (len(times) - 1) / times[-1] < 35                                  # decimated to ~30 fps
    data, geometry_data = scn.robot.model.createData(), geometry.createData()
    pin.forwardKinematics(scn.robot.model, data, log.q[-1])
    pin.updateGeometryPlacements(scn.robot.model, data, geometry, geometry_data)
    assert np.abs(np.array(position["keys"][-1]["value"]) - geometry_data.oMg[gid].translation).max() < 1e-6


def test_cli_html_unwritable_path_fails_before_the_run_with_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for command in ("run", "compare"):
        proc = run_cli(command, "--html", blocker / "out.html", "--quiet")
        assert proc.returncode == 2
        assert proc.stdout == ""                                     # nothing ran
        assert len(proc.stderr.strip().splitlines()) == 1 and "--html" in proc.stderr
        assert "Traceback" not in proc.stderr


def test_cli_run_writes_the_html(tmp_path):
    proc = run_cli("run", "--duration", "0.1", "--html", tmp_path / "run.html", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "run.html").stat().st_size > 1e6
    assert "wrote" in proc.stdout and "MB" in proc.stdout


def browser_missing() -> str:
    """Why the browser test cannot run here ('' when it can)."""
    if shutil.which("chromium") is None:
        return "Debian's chromium is not installed (apt-get install -y chromium; .ci/run does it)"
    if shutil.which("node") is None:
        return "node is not installed"
    if not (BROWSER / "node_modules" / "playwright-core").is_dir():
        return "playwright-core is not installed (npm ci --prefix tests/browser; .ci/run does it)"
    return ""


def pixels(path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"), dtype=int)


@pytest.mark.skipif(bool(browser_missing()), reason=browser_missing() or "-")
def test_page_in_headless_chromium(pages, tmp_path):
    scn, log = reach()
    model, data = scn.robot.model, scn.robot.model.createData()
    hand = []
    for q in (log.q[0], log.q[-1]):
        pin.framesForwardKinematics(model, data, q)
        hand.append(data.oMf[model.getFrameId(HAND)].translation.tolist())
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"times": [0.0, log.t[-1]], "points": hand}))
    proc = subprocess.run(["node", str(BROWSER / "snapshot.mjs"), shutil.which("chromium"), str(pages["single"][0]),
                           str(tmp_path), str(plan)], capture_output=True, text=True, timeout=240, cwd=BROWSER)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["errors"] == [] and report["network"] == []
    assert report["duration"] == pytest.approx(log.t[-1], rel=1e-6)
    start, end, hidden = (pixels(p) for p in (*report["shots"], report["hidden"]))
    changed = lambda a, b: np.abs(a - b).sum(axis=2) > 30                     # noqa: E731
    assert changed(start, hidden).mean() > 0.02                             # the robot is drawn
    (x0, y0), (x1, y1) = report["pixels"]
    assert np.hypot(x1 - x0, y1 - y0) > 20                                  # the hand moved on screen
    left, right = int(min(x0, x1)) - 30, int(max(x0, x1)) + 30
    top, bottom = int(min(y0, y1)) - 30, int(max(y0, y1)) + 30
    assert changed(start, end)[top:bottom, left:right].mean() > 0.1         # ... and the picture there
    assert not changed(start, end)[100:250, 0:150].any()                    # an empty corner did not change
