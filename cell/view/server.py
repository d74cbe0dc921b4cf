"""The viewer's web page (viser, served on 127.0.0.1 only): robot, table and parts in 3-D, a timeline with
play/pause, the step list with the current step marked, the candidates and their verdicts, the grasp in use on
its part, and joint position/velocity plots of the current step's arm.

The page's "pose" line states the hands' positions (mm, in W) at the current time, so a browser test can see
from the page that the robot moved.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import viser
import viser.uplot
from scipy.spatial.transform import Rotation

from cell.errors import CellError
from cell.scene3d import CellScene, hand_frame
from cell.view.timeline import Timeline

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
PLAY_RATE_HZ = 20.0
GRASP_RGB = (255, 208, 0)


def _wxyz(X: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(np.asarray(X)[:3, :3]).as_quat()
    return np.array([w, x, y, z])


def _rgb(rgba) -> tuple[int, int, int]:
    return tuple(int(round(255 * c)) for c in rgba[:3])


class Viewer:
    """The viewer of one timeline: `open()` starts its web server on 127.0.0.1 and its playback thread, `close()`
    stops both; use as a context manager."""

    def __init__(self, scene: CellScene, timeline: Timeline, port: int = 8080):
        self.scene, self.timeline, self.requested_port = scene, timeline, int(port)
        self.server = None
        self.port: int | None = None
        self._playing = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._shown_step: int | None = -1
        self._thread = threading.Thread(target=self._play_loop, name="viewer-playback", daemon=True)

    def open(self) -> "Viewer":
        """Serve the page (prints nothing; `url` says where)."""
        if self.server is not None:
            return self
        try:
            self.server = viser.ViserServer(host=HOST, port=self.requested_port, verbose=False)
        except OSError as exc:
            raise CellError(f"viewer: cannot listen on {HOST}:{self.requested_port} ({exc}); pass a free "
                            f"--port") from exc
        try:
            self.port = self.server.get_port()
            self._build()
            self.show(0.0)
        except BaseException:
            self.server.stop()
            raise
        self._thread.start()
        return self

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/"

    # -- page -------------------------------------------------------------------------------------------------
    def _build(self) -> None:
        s, tl, srv = self.scene, self.timeline, self.server
        srv.scene.configure_environment_map(None)   # no HDRI download: the page needs nothing but this server
        srv.scene.set_up_direction("+z")
        # front-right of the robot, looking at the working area on the table
        table = s.table_box.X_FB[:3, 3]
        srv.initial_camera.look_at = (float(table[0]) - 0.1, 0.0, float(s.cell.table.height_m) + 0.1)
        srv.initial_camera.position = (float(table[0]) + 1.3, -1.1, float(s.cell.table.height_m) + 0.9)
        srv.scene.add_light_ambient("/light/ambient", intensity=0.6)
        srv.scene.add_light_directional("/light/sun", intensity=1.8, wxyz=_wxyz(Rotation.from_euler(
            "xy", [-0.6, 0.4]).as_matrix()))
        self.frames = {}
        links = set(s.links) | {hand_frame(a) for a in s.robot.arms}
        for link in sorted(links):
            self.frames[link] = srv.scene.add_frame(f"/robot/{link}", show_axes=False)
        for k, box in enumerate(s.robot_boxes):
            srv.scene.add_box(f"/robot/{box.frame}/box{k}", dimensions=tuple(box.size_m), color=_rgb(box.rgba),
                              wxyz=_wxyz(box.X_FB), position=box.X_FB[:3, 3])
        t = s.table_box
        srv.scene.add_box("/table", dimensions=tuple(t.size_m), color=_rgb(t.rgba), wxyz=_wxyz(t.X_FB),
                          position=t.X_FB[:3, 3])
        self.parts = {}
        for name, mesh in s.part_meshes.items():
            self.parts[name] = srv.scene.add_frame(f"/parts/{name}", show_axes=False)
            srv.scene.add_mesh_simple(f"/parts/{name}/mesh", mesh.vertices, mesh.faces, color=_rgb(mesh.rgba))
        self.grasp = srv.scene.add_line_segments("/parts/grasp", points=np.zeros((1, 2, 3)), colors=GRASP_RGB,
                                                 thickness=6.0, thickness_units="screen", visible=False)
        with srv.gui.add_folder("Timeline"):
            srv.gui.add_markdown(f"**{tl.title}**")
            self.slider = srv.gui.add_slider("time (s)", min=0.0, max=max(tl.duration_s, 0.01), step=0.04,
                                             initial_value=0.0, disabled=len(tl.t_s) < 2)
            self.play = srv.gui.add_button("Play / pause", disabled=len(tl.t_s) < 2)
            self.speed = srv.gui.add_slider("speed", min=0.25, max=4.0, step=0.25, initial_value=1.0)
            self.pose_text = srv.gui.add_markdown("pose: -")
        with srv.gui.add_folder("Steps"):
            self.step_text = srv.gui.add_markdown(self._steps_md(None))
        with srv.gui.add_folder("Joints of the current step"):
            self.plot = srv.gui.add_uplot(*self._plot_data(None), title="position (rad), velocity (rad/s)",
                                          aspect=1.6)
        if tl.candidates:
            with srv.gui.add_folder("Candidates", expand_by_default=False):
                srv.gui.add_markdown(self._candidates_md())
        self.status = srv.gui.add_markdown("scene ready")

        @self.slider.on_update
        def _(_event) -> None:
            self.show(float(self.slider.value))

        @self.play.on_click
        def _(_event) -> None:
            if self._playing.is_set():
                self._playing.clear()
            else:
                if self.slider.value >= self.timeline.duration_s - 1e-6:
                    self.slider.value = 0.0
                self._playing.set()

    def _steps_md(self, current: int | None) -> str:
        if not self.timeline.steps:
            return "_no steps: the cell at rest_"
        lines = []
        for k, st in enumerate(self.timeline.steps):
            text = f"{st.t_start_s:6.1f} s · {st.kind} · {st.words}"
            lines.append(f"- **▶ {text}**" if k == current else f"- {text}")
        return "\n".join(lines)

    def _candidates_md(self) -> str:
        rows = ["| base | # | verdict |", "|---|---|---|"]
        for c in self.timeline.candidates:
            mark = " ✔ **chosen**" if c.chosen else ""
            rows.append(f"| {c.base} | {c.index if c.index is not None else '-'} | {c.verdict}{mark} |")
        return "\n".join(rows)

    def _plot_data(self, step: int | None):
        """(data, series) of the current step's arm joints over the step's time span."""
        tl, robot = self.timeline, self.scene.robot
        st = tl.steps[step] if step is not None else None
        if st is None or st.t_end_s <= st.t_start_s:
            lo, hi = 0, len(tl.t_s)
        else:
            lo = tl.index_at(st.t_start_s)
            hi = max(tl.index_at(st.t_end_s) + 1, lo + 2)
        arm = next((a for a in robot.arms if st is not None and a.value == st.arm), next(iter(robot.arms)))
        cols = robot.arm_indices[arm]
        t = tl.t_s[lo:hi]
        if len(t) < 2:
            t = np.array([0.0, 1.0])
            q = np.zeros((2, len(cols)))
            qd = np.zeros((2, len(cols)))
        else:
            q, qd = tl.q[lo:hi][:, cols], tl.qd[lo:hi][:, cols]
        names = [robot.joint_names[c] for c in range(robot.nq) if c in set(cols)]
        series = [viser.uplot.Series(label="t (s)")]
        data = [t]
        palette = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"]
        for k, name in enumerate(names):
            series.append(viser.uplot.Series(label=f"{name} q", stroke=palette[k % 6], width=1.5))
            data.append(q[:, k])
        for k, name in enumerate(names):
            series.append(viser.uplot.Series(label=f"{name} qd", stroke=palette[k % 6], width=1.0, dash=(4, 3)))
            data.append(qd[:, k])
        return tuple(np.asarray(d, float) for d in data), tuple(series)

    # -- state ------------------------------------------------------------------------------------------------
    def show(self, t: float) -> None:
        """Put the robot, parts, grasp, step list and plot at time t (s)."""
        with self._lock:
            tl = self.timeline
            i = tl.index_at(t)
            step = tl.step_at(t)
            X_W = self._put(tl.q[i], i, step)
            self.pose_text.content = f"pose at {tl.t_s[i]:.2f} s: {self._hands(X_W)}"
            if step != self._shown_step:
                self._shown_step = step
                self.step_text.content = self._steps_md(step)
                data, _ = self._plot_data(step)
                self.plot.data = data

    def show_live(self, q: np.ndarray, stamp_ns: int) -> None:
        """Put the robot at configuration q (rad) as the robot reports it now; parts stay where the timeline starts."""
        with self._lock:
            X_W = self._put(np.asarray(q, float), 0, None)
            self.pose_text.content = f"live pose at {time.strftime('%H:%M:%S', time.gmtime(stamp_ns * 1e-9))} " \
                                     f"UTC: {self._hands(X_W)}"

    def _put(self, q: np.ndarray, i: int, step: int | None) -> dict[str, np.ndarray]:
        X_W = self.scene.link_poses(q)
        with self.server.atomic():
            for link, handle in self.frames.items():
                handle.position, handle.wxyz = X_W[link][:3, 3], _wxyz(X_W[link])
            for name, handle in self.parts.items():
                X = self.timeline.parts[name][i] if name in self.timeline.parts else np.eye(4)
                handle.position, handle.wxyz = X[:3, 3], _wxyz(X)
            self._show_grasp(step, i)
        return X_W

    def _hands(self, X_W: dict[str, np.ndarray]) -> str:
        return ", ".join(f"{a.value} hand ({', '.join(f'{1000 * v:.1f}' for v in X_W[hand_frame(a)][:3, 3])})"
                         for a in self.scene.robot.arms) + " mm"

    def _show_grasp(self, step: int | None, i: int) -> None:
        """The grasp in use as a yellow bar between the two fingertip contacts, drawn on its part."""
        st = self.timeline.steps[step] if step is not None else None
        if st is None or st.part is None or st.X_GP is None or st.part not in self.timeline.parts:
            self.grasp.visible = False
            return
        gripper = self.scene.robot.gripper
        X_PG = np.linalg.inv(st.X_GP)
        half = np.array([[0.0, -gripper.max_opening_m / 2, 0.0], [0.0, gripper.max_opening_m / 2, 0.0]])
        tips_P = half @ X_PG[:3, :3].T + X_PG[:3, 3]
        X_WP = self.timeline.parts[st.part][i]
        tips_W = tips_P @ X_WP[:3, :3].T + X_WP[:3, 3]
        self.grasp.points = tips_W[None]
        self.grasp.visible = True

    def _play_loop(self) -> None:
        period = 1.0 / PLAY_RATE_HZ
        while not self._stop.wait(period):
            if not self._playing.is_set():
                continue
            t = float(self.slider.value) + period * float(self.speed.value)
            if t >= self.timeline.duration_s:
                t = self.timeline.duration_s
                self._playing.clear()
            self.slider.value = t   # triggers show() through the slider's update callback

    def close(self) -> None:
        """Stop playback and the web server."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> "Viewer":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()


class LiveFeed:
    """Streams the robot's joint states from the cell's bridge into a viewer (read-only: it never commands)."""

    def __init__(self, viewer: Viewer, rate_hz: float = PLAY_RATE_HZ, connect_timeout_s: float = 30.0):
        self.viewer, self.period, self.connect_timeout_s = viewer, 1.0 / rate_hz, connect_timeout_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="viewer-live", daemon=True)
        self.error: str | None = None
        self.states_shown = 0

    def start(self) -> "LiveFeed":
        self._thread.start()
        return self

    def _loop(self) -> None:
        from cell.robot_link import connect_driver

        cell = self.viewer.scene.cell
        deadline = time.monotonic() + self.connect_timeout_s
        driver = None
        while driver is None and not self._stop.is_set() and time.monotonic() < deadline:
            try:
                driver = connect_driver(cell, timeout_s=min(5.0, max(0.5, deadline - time.monotonic())))
            except CellError as exc:
                self.error = str(exc)
        if driver is None:
            self.viewer.status.content = f"live: no robot bridge ({self.error})"
            return
        self.viewer.status.content = "scene ready · live robot state"
        last = None
        try:
            while not self._stop.wait(self.period):
                state = driver.last_state
                if state is None or state.stamp_ns == last:
                    continue
                last = state.stamp_ns
                q = self.viewer.scene.q_from_joint_state(list(state.names), state.positions)
                self.viewer.show_live(q, state.stamp_ns)
                self.states_shown += 1
        finally:
            driver.disconnect()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)


def serve_until(viewer: Viewer, seconds: float | None) -> None:
    """Keep the viewer up for `seconds` (None: until Ctrl-C)."""
    deadline = None if seconds is None else time.monotonic() + seconds
    try:
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
