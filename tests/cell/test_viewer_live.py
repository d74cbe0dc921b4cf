"""The viewer with the robot's state streamed live from the (mock) bridge: the page's pose line follows the robot."""

from __future__ import annotations

import re
import time

import pytest
import numpy as np

from cell.build import Cell
from cell.demo import write_demo_cell
from cell.robot_link import bridge_process, connect_driver
from cell.scene3d import CellScene
from cell.view import open_viewer
from cell.view.server import LiveFeed
from cell.view.timeline import static_timeline
from drivers.base import JointTrajectory

HAND = re.compile(r"right hand \(([-\d.]+), ([-\d.]+), ([-\d.]+)\)")


def _right_hand_mm(text: str) -> np.ndarray:
    return np.array([float(v) for v in HAND.search(text).groups()])


@pytest.mark.slow
def test_live_viewer_follows_the_robot_moved_by_another_client(tmp_path):
    cell = Cell.load(write_demo_cell(tmp_path))
    scene = CellScene(cell)
    with bridge_process(cell, "mock", time_factor=4.0) as proc, \
            open_viewer(scene, static_timeline(scene, cell.initial_poses(), "live"), port=0) as viewer:
        feed = LiveFeed(viewer).start()
        try:
            with connect_driver(cell, proc=proc) as driver:
                deadline = time.monotonic() + 20.0
                while feed.states_shown == 0 and time.monotonic() < deadline:
                    time.sleep(0.05)
                assert viewer.pose_text.content.startswith("live pose at"), (viewer.pose_text.content, feed.error)
                before = _right_hand_mm(viewer.pose_text.content)
                state = driver.state()
                names = [f"RARM_JOINT{i}" for i in range(6)]
                q0 = np.array([state.positions[list(state.names).index(n)] for n in names])
                q1 = q0 + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
                t = np.linspace(0.0, 2.0, 201)
                s = 10 * (t / 2) ** 3 - 15 * (t / 2) ** 4 + 6 * (t / 2) ** 5
                ds = (30 * (t / 2) ** 2 - 60 * (t / 2) ** 3 + 30 * (t / 2) ** 4) / 2.0
                dds = (60 * (t / 2) - 180 * (t / 2) ** 2 + 120 * (t / 2) ** 3) / 4.0
                d = q1 - q0
                traj = JointTrajectory(tuple(names), t, q0 + s[:, None] * d, ds[:, None] * d, dds[:, None] * d)
                assert driver.execute_async(traj).wait(10.0).status.value == "done"
                time.sleep(0.5)   # a few live updates after the end
                after = _right_hand_mm(viewer.pose_text.content)
                final = driver.state()
        finally:
            feed.stop()
    assert np.linalg.norm(after - before) > 50.0, (before, after)   # J0 turned 0.4 rad: the hand swung
    q = scene.q_from_joint_state(list(final.names), final.positions)
    assert np.allclose(after, 1000 * scene.link_poses(q)["right_hand"][:3, 3], atol=0.2)


@pytest.mark.slow
def test_serve_with_a_view_port_serves_the_live_viewer_on_loopback(tmp_path, capsys):
    import threading
    import urllib.request

    from cell.demo import free_port
    from cell.remote import serve

    cell = Cell.load(write_demo_cell(tmp_path))
    ready, quit_event = threading.Event(), threading.Event()
    with bridge_process(cell, "mock", time_factor=4.0):
        thread = threading.Thread(target=serve, args=(cell.path,), daemon=True,
                                  kwargs=dict(listen=f"tcp/127.0.0.1:{free_port()}", log_dir=tmp_path / "runs",
                                              ready=ready, quit_event=quit_event, view_port=0))
        thread.start()
        try:
            assert ready.wait(30.0)
            url = re.search(r"viewer: (http://127\.0\.0\.1:\d+/)", capsys.readouterr().err).group(1)
            direct = urllib.request.build_opener(urllib.request.ProxyHandler({}))   # never via a proxy
            with direct.open(url, timeout=10) as page:
                assert page.status == 200 and b"<html" in page.read(2000).lower()
        finally:
            quit_event.set()
            thread.join(timeout=30.0)
    assert not thread.is_alive()
