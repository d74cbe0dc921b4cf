"""The viewer in a real browser: headless Chromium opens the page served on 127.0.0.1, waits for the scene,
moves the time slider and sees on the page that the robot's hands moved; nothing outside 127.0.0.1 is reached.
The screenshots stay in the test's tmp dir (`viewer-start.png`, `viewer-moved.png`)."""

from __future__ import annotations

import re
import shutil
import tempfile
import time
from urllib.parse import urlparse

import numpy as np
import pytest

from cell.build import Cell
from cell.planning import plan_cell
from cell.scene3d import CellScene
from cell.view import DEMO_CELL, open_viewer
from cell.view.timeline import plan_timeline

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-proxy-server", "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
                 "--enable-unsafe-swiftshader"]
POSE = re.compile(r"pose at ([\d.]+) s: right hand \(([-\d.]+), ([-\d.]+), ([-\d.]+)\), "
                  r"left hand \(([-\d.]+), ([-\d.]+), ([-\d.]+)\) mm")


def _pose(page) -> tuple[float, np.ndarray]:
    text = page.get_by_text("pose at").inner_text()
    m = POSE.search(" ".join(text.split()))
    assert m, f"pose line not understood: {text!r}"
    values = [float(v) for v in m.groups()]
    return values[0], np.array(values[1:])


@pytest.mark.slow
def test_viewer_in_headless_chromium_moves_the_robot_with_the_slider(tmp_path):
    if CHROMIUM is None:
        pytest.skip("no chromium on PATH: install it with `apt-get install -y chromium` (.ci/run does)")
    sync_playwright = pytest.importorskip("playwright.sync_api", reason="the `playwright` package is not "
                                          "installed (it is in the test extra)").sync_playwright
    cell = Cell.load(DEMO_CELL)
    plan = plan_cell(cell)
    assert plan.solved, plan.reason
    scene = CellScene(cell)
    timeline = plan_timeline(scene, plan)
    outside = []

    def only_loopback(route):
        if urlparse(route.request.url).hostname == "127.0.0.1":
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    with open_viewer(scene, timeline, port=0) as viewer, sync_playwright() as pw, \
            tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        assert urlparse(viewer.url).hostname == "127.0.0.1"
        context = pw.chromium.launch_persistent_context(profile, executable_path=CHROMIUM, headless=True,
                                                        args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 800})
        try:
            context.route("**/*", only_loopback)
            page = context.new_page()
            page.goto(viewer.url, timeout=60_000)
            page.get_by_text("scene ready").wait_for(timeout=60_000)
            page.locator("canvas").first.wait_for(timeout=30_000)
            time.sleep(1.0)   # let the first frames render before the screenshot
            t0, hands0 = _pose(page)
            page.screenshot(path=str(tmp_path / "viewer-start.png"))
            # click the time slider's track a tenth of the way along: about 3 s into the plan (right arm moving)
            track = page.locator(".mantine-Slider-root").first.bounding_box()
            page.mouse.click(track["x"] + 0.1 * track["width"], track["y"] + track["height"] / 2)
            deadline = time.monotonic() + 20.0
            t1, hands1 = t0, hands0
            while time.monotonic() < deadline and t1 < 1.0:
                time.sleep(0.2)
                t1, hands1 = _pose(page)
            time.sleep(1.0)
            page.screenshot(path=str(tmp_path / "viewer-moved.png"))
        finally:
            context.close()
    assert t0 == 0.0 and t1 > 1.0, (t0, t1)
    assert np.linalg.norm(hands1[:3] - hands0[:3]) > 20.0, "the right hand did not move on the page"
    # the page's numbers are the robot's: forward kinematics at the slider's time gives the same hand position
    X = scene.link_poses(timeline.q[timeline.index_at(t1)])["right_hand"]
    assert np.allclose(hands1[:3], 1000 * X[:3, 3], atol=0.2)
    assert outside == [], f"the page asked for addresses other than 127.0.0.1: {outside}"
    assert (tmp_path / "viewer-moved.png").stat().st_size > 10_000
