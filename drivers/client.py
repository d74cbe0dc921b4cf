"""ZenohRobotDriver: the RobotDriver that talks to a bridge over the zenoh robot protocol."""

from __future__ import annotations

import logging
import threading
import time
import uuid
from dataclasses import replace

import zenoh

from drivers import messages as m
from drivers.base import (ExecutionHandle, ExecutionReport, ExecutionStatus, GripperCommand, Hand, JointTrajectory,
                          RobotDriver, RobotState)
from drivers.errors import ConnectionLost, DriverError, NoReply, TrajectoryRejected
from drivers.keys import RobotKeys
from drivers.zenoh_config import CLOSE_TIMEOUT_S, DEFAULT_LEASE_MS, open_session, session_config, teardown

log = logging.getLogger(__name__)
JSON = zenoh.Encoding.APPLICATION_JSON
_END = {"done": ExecutionStatus.DONE, "stopped": ExecutionStatus.STOPPED, "fault": ExecutionStatus.FAULT}
ZENOH_TIMEOUT = b"Timeout"            # the err reply zenoh itself delivers when a get's timeout passes
LOST_CLOSE_TIMEOUT_S = 0.1            # how long closing waits once the bridge is lost (frozen or gone)
END_WAIT_MARGIN_S = 1.0               # after a lost trajectory reply: extra wait for the end event (bounded)


class _Handle(ExecutionHandle):
    """One trajectory in flight; completed by the event subscriber or by the loss of the bridge."""

    def __init__(self, driver: "ZenohRobotDriver", trajectory_id: str, duration_s: float) -> None:
        self.trajectory_id, self.duration_s = trajectory_id, duration_s
        self._driver = driver
        self._done = threading.Event()
        self._report: ExecutionReport | None = None
        self._accepted_at = time.monotonic()

    def _finish(self, status: ExecutionStatus, message: str) -> None:
        if self._done.is_set():
            return
        self._report = ExecutionReport(self.trajectory_id, status, message, self.duration_s,
                                       time.monotonic() - self._accepted_at, self._driver.last_state)
        self._done.set()

    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout_s: float) -> ExecutionReport:
        if self._done.wait(timeout_s):
            if self._report.status is not ExecutionStatus.LOST:
                # states and events arrive on different subscribers: let the end tick's state land too (bounded)
                deadline = time.monotonic() + 0.2
                while self._driver.last_state is not None and self._driver.last_state.executing == self.trajectory_id \
                        and time.monotonic() < deadline:
                    time.sleep(0.001)
                self._report = replace(self._report, final_state=self._driver.last_state)
            return self._report
        return ExecutionReport(self.trajectory_id, ExecutionStatus.TIMEOUT,
                               f"no end event within {timeout_s} s; the trajectory may still be running",
                               self.duration_s, time.monotonic() - self._accepted_at, self._driver.last_state)

    def stop(self) -> None:
        self._driver.stop()


class ZenohRobotDriver(RobotDriver):
    """Client of the robot bridge of cell `cell_id`, reached at the `connect` endpoints (or a deployment config
    file)."""

    def __init__(self, cell_id: str, connect: list[str] | tuple[str, ...] = (),
                 listen: list[str] | tuple[str, ...] = (),
                 zenoh_config_file: str | None = None, lease_ms: int = DEFAULT_LEASE_MS,
                 state_max_age_s: float = 0.5, query_timeout_s: float = 3.0) -> None:
        self.keys = RobotKeys(cell_id)
        self._connect, self._listen, self._config_file = list(connect), list(listen), zenoh_config_file
        self._lease_ms, self.state_max_age_s, self.query_timeout_s = lease_ms, state_max_age_s, query_timeout_s
        self.client_id = uuid.uuid4().hex[:16]
        self._session: zenoh.Session | None = None
        self._entities: list = []
        self._lock = threading.Lock()
        self._handles: dict[str, _Handle] = {}
        self._state: RobotState | None = None
        self._state_rx = 0.0
        self._state_fresh = threading.Event()  # set by each joint state received
        self._bridge_alive = threading.Event()
        self.on_connection_lost = None         # optional callable(message) run on zenoh's thread

    # ---- lifecycle -------------------------------------------------------------------------------------------
    def connect(self, timeout_s: float = 5.0) -> None:
        if self._session is not None:
            return
        if not self._connect and not self._config_file:
            raise DriverError("ZenohRobotDriver needs connect endpoints, e.g. ['tcp/127.0.0.1:7447'], or a config file")
        conf = session_config(self._listen, self._connect, self._lease_ms, self._config_file)
        self._session = s = open_session(conf, require_loopback=self._config_file is None)
        k = self.keys
        try:
            self._entities = [
                s.declare_subscriber(k.state, self._on_state),
                s.declare_subscriber(k.events, self._on_event),
                s.liveliness().declare_subscriber(k.alive, self._on_bridge_liveliness, history=True),
                s.liveliness().declare_token(k.client(self.client_id)),
            ]
        except BaseException as exc:
            self.disconnect()          # __exit__ does not run when __enter__ raises; closing the session frees all
            if isinstance(exc, Exception) and not isinstance(exc, DriverError):
                raise DriverError(f"could not declare the robot protocol keys on {k.root}: {exc}") from exc
            raise
        deadline = time.monotonic() + timeout_s
        if not self._bridge_alive.wait(timeout_s):
            self.disconnect()
            raise DriverError(f"no robot bridge for cell {k.cell_id!r} at {self._connect or self._config_file} "
                              f"within {timeout_s} s (is `cell bridge` running on that endpoint?)")
        while self._state is None and time.monotonic() < deadline:
            time.sleep(0.005)

    def disconnect(self) -> None:
        # bounded: a frozen peer would hold zenoh's close for 10 s; once the bridge is lost, waiting is futile
        teardown(self._session, self._entities,
                 CLOSE_TIMEOUT_S if self._bridge_alive.is_set() else LOST_CLOSE_TIMEOUT_S)
        self._entities, self._session = [], None
        self._bridge_alive.clear()

    @property
    def is_connected(self) -> bool:
        return self._session is not None and self._bridge_alive.is_set()

    @property
    def client_token(self) -> str:
        """The liveliness key this client declares; the bridge stops our trajectories if it disappears."""
        return self.keys.client(self.client_id)

    # ---- callbacks (zenoh threads) ---------------------------------------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            self._state = m.state_from_msg(m.decode(m.JointStateMsg, sample.payload.to_bytes()))
            self._state_rx = time.monotonic()
            self._state_fresh.set()
        except DriverError as exc:
            log.warning("ignoring bad joint state: %s", exc)

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            ev = m.decode(m.EventMsg, sample.payload.to_bytes())
        except DriverError as exc:
            log.warning("ignoring bad event: %s", exc)
            return
        if ev.kind in _END:
            with self._lock:
                handle = self._handles.pop(ev.id, None)
            if handle is not None:
                handle._finish(_END[ev.kind], ev.message)

    def _on_bridge_liveliness(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._bridge_alive.set()
            return
        self._bridge_alive.clear()
        msg = f"robot bridge of cell {self.keys.cell_id!r} lost (its liveliness token disappeared)"
        log.error(msg)
        with self._lock:
            handles, self._handles = list(self._handles.values()), {}
        for h in handles:
            h._finish(ExecutionStatus.LOST, msg)
        if self.on_connection_lost is not None:
            self.on_connection_lost(msg)

    # ---- commands --------------------------------------------------------------------------------------------
    @property
    def last_state(self) -> RobotState | None:
        """The last joint state received, however old (None before the first)."""
        return self._state

    def _require(self) -> zenoh.Session:
        if self._session is None:
            raise DriverError("not connected: call connect() (or use the driver as a context manager)")
        if not self._bridge_alive.is_set():
            raise ConnectionLost(f"robot bridge of cell {self.keys.cell_id!r} is not alive")
        return self._session

    def state(self) -> RobotState:
        self._require()
        if self._state is None:
            raise DriverError("no joint state received yet from the bridge")
        age = time.monotonic() - self._state_rx
        if age > self.state_max_age_s:
            # a caller that held Python's lock (planning, perception) kept the state callback from running: give the
            # feed one more limit to deliver a sample before declaring it lost
            self._state_fresh.clear()
            self._state_fresh.wait(self.state_max_age_s)
            age = time.monotonic() - self._state_rx
        if age > self.state_max_age_s:
            raise DriverError(f"joint state is {age:.2f} s old (limit {self.state_max_age_s} s): state feedback lost")
        return self._state

    def _query(self, key: str, msg: m.BaseModel, reply_type: type, timeout_s: float):
        s = self._require()
        urgent = {"priority": zenoh.Priority.REAL_TIME, "express": True} if key == self.keys.stop else {}
        replies = list(s.get(key, payload=m.encode(msg), encoding=JSON, timeout=timeout_s, **urgent))
        for r in replies:
            if r.ok is not None:
                return m.decode(reply_type, r.ok.payload.to_bytes())
            err = r.err.payload.to_bytes()
            if err != ZENOH_TIMEOUT:       # zenoh's own timeout arrives as an err reply; the bridge sent nothing
                raise DriverError(f"{key}: bridge replied with an error: {err.decode(errors='replace')}")
        if not self._bridge_alive.is_set():
            raise ConnectionLost(f"{key}: robot bridge lost before it replied")
        raise NoReply(f"{key}: no reply from the bridge within {timeout_s} s (bridge overloaded or frozen?)")

    def execute_async(self, trajectory: JointTrajectory) -> ExecutionHandle:
        traj_id = uuid.uuid4().hex[:16]
        msg = m.trajectory_to_msg(trajectory, traj_id, self.client_token)
        handle = _Handle(self, traj_id, trajectory.duration_s)
        with self._lock:                # registered before sending: the end event may beat the reply
            self._handles[traj_id] = handle
        try:
            reply = self._query(self.keys.trajectory, msg, m.TrajectoryReply, self.query_timeout_s)
        except ConnectionLost:
            with self._lock:
                self._handles.pop(traj_id, None)
            raise
        except NoReply as exc:             # the type says what happened: the bridge did not answer in time
            raise NoReply(self._abandon(handle, exc)) from exc
        except DriverError as exc:
            raise DriverError(self._abandon(handle, exc)) from exc
        if reply.status != "accepted":
            with self._lock:
                self._handles.pop(traj_id, None)
            reasons = "; ".join(v.message for v in reply.violations[:20])
            more = f" (+{len(reply.violations) - 20} more)" if len(reply.violations) > 20 else ""
            raise TrajectoryRejected(f"trajectory rejected: {reply.message}: {reasons}{more}", reply.violations)
        handle._accepted_at = time.monotonic()
        return handle

    def _abandon(self, handle: _Handle, exc: DriverError) -> str:
        """No usable reply to a trajectory: the bridge may run it anyway, so stop it and await its end (bounded)."""
        text = f"trajectory {handle.trajectory_id} failed: {exc}"
        try:
            reply = self._query(self.keys.stop, m.StopMsg(reason=f"client {self.client_id} got no usable reply to "
                                                          f"trajectory {handle.trajectory_id}"), m.StopReply, 2.0)
            wait_s = reply.stop_duration_s + END_WAIT_MARGIN_S if reply.stopped_id == handle.trajectory_id else 0.0
            text += f"; sent robot/stop ({reply.message})"
        except DriverError as stop_exc:   # still wait: the end event may come even if the stop reply did not
            wait_s = END_WAIT_MARGIN_S
            text += f"; robot/stop failed too ({stop_exc})"
        if handle._done.wait(wait_s):
            r = handle._report
            return f"{text}; the bridge then reported it {r.status.value}: {r.message}"
        with self._lock:
            self._handles.pop(handle.trajectory_id, None)
        if wait_s == 0.0:
            return f"{text}; the bridge is not running it"
        return f"{text}; no end event within {wait_s:.1f} s: the robot's state is unknown"

    def gripper(self, arm: Hand | str, command: GripperCommand | str, timeout_s: float = 5.0,
                opening_m: float | None = None, while_moving: bool = False) -> str:
        try:
            msg = m.GripperMsg(arm=Hand(arm).value, command=GripperCommand(command).value, opening_m=opening_m,
                               client_token=self.client_token, while_moving=bool(while_moving))
        except ValueError as exc:
            raise DriverError(f"gripper({arm!r}, {command!r}, opening_m={opening_m!r}): arm must be left/right, "
                              "command open/close, opening_m None or in (0, 0.5] m") from exc
        reply = self._query(self.keys.gripper, msg, m.GripperReply, timeout_s)
        if not reply.ok:
            raise DriverError(f"gripper {msg.arm} {msg.command} failed: {reply.message}")
        return reply.state

    def stop(self, timeout_s: float = 2.0) -> None:
        reply = self._query(self.keys.stop, m.StopMsg(reason=f"stop from client {self.client_id}"), m.StopReply,
                            timeout_s)
        if not reply.ok:
            raise DriverError(f"stop failed: {reply.message}")
