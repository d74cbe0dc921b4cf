"""The real Nextage Open through nextage_ros_bridge's NextageClient (hrpsys): joint groups, radians, hand DIO."""

from __future__ import annotations

import logging
import time
from typing import Callable

import numpy as np

from drivers.backends.base import Backend, BackendState, gripper_command
from drivers.base import GripperCommand, Hand, JointTrajectory
from drivers.errors import DriverError
from drivers.limits import CONTROLLER_ORDER, RobotLimits
from drivers.motion import StopProfile, plan_stop, sample

log = logging.getLogger(__name__)

# hrpsys joint groups of the NXO, each in the controller's joint order (NextageClient.Groups)
GROUPS: dict[str, tuple[str, ...]] = {
    "torso": ("CHEST_JOINT0",),
    "head": ("HEAD_JOINT0", "HEAD_JOINT1"),
    "rarm": tuple(f"RARM_JOINT{i}" for i in range(6)),
    "larm": tuple(f"LARM_JOINT{i}" for i in range(6)),
}
STOP_SAMPLE_S = 0.005            # the stop profile is sent as a 200 Hz pattern
MOVING_EPS_RAD = 1e-6            # a group whose joints move less than this is not commanded


def _default_client_factory(robotname: str, url: str) -> object:
    """A connected NextageClient; DriverError with install hints if nextage_ros_bridge is absent."""
    try:
        from nextage_ros_bridge.nextage_client import NextageClient  # noqa: PLC0415 - optional, ROS-only dependency
    except ImportError as exc:
        raise DriverError(
            "the nextage backend needs nextage_ros_bridge (ROS package rtmros_nextage, which provides NextageClient "
            "and hrpsys/OpenRTM); it is not importable here: " + str(exc) + ". Run the bridge on the robot's ROS PC "
            "with that workspace sourced, or use --backend mock") from exc
    client = NextageClient()
    client.init(robotname=robotname, url=url)
    return client


class NextageBackend(Backend):
    """Forwards trajectories to hrpsys' SequencePlayer per joint group; joint order must be the controller's."""

    def __init__(self, limits: RobotLimits, client_factory: Callable[[], object] | None = None,
                 robotname: str = "RobotHardware0", url: str = "", gripper_open_s: float = 0.5,
                 gripper_close_s: float = 0.5) -> None:
        super().__init__(limits)
        if limits.names != CONTROLLER_ORDER:
            raise DriverError(f"nextage backend needs the 15 joints in controller order {list(CONTROLLER_ORDER)}; "
                              f"the limits have {list(limits.names)}")
        self._factory = client_factory or (lambda: _default_client_factory(robotname, url))
        # the pneumatic hand gives no feedback: assume it takes this long
        self.gripper_open_s, self.gripper_close_s = gripper_open_s, gripper_close_s
        self._client = None
        self._traj: JointTrajectory | None = None
        self._t0 = 0.0
        self._groups: tuple[str, ...] = ()          # the groups start() sent a pattern to
        self._stop: StopProfile | None = None
        self._stop_t0 = 0.0
        self._stop_reason = ""
        self._last: tuple[float, np.ndarray] | None = None
        self._grippers = {"left": "unknown", "right": "unknown"}

    def open(self) -> None:
        if self._client is not None:
            return
        self._client = self._factory()
        self._start_loop(self._watch_loop, "nextage-watch")

    def close(self) -> None:
        self._stop_loop(1.0)
        self._client = None

    def _c(self):
        if self._client is None:
            raise DriverError("nextage backend is not open")
        return self._client

    def state(self) -> BackendState:
        # getJointAngles() returns hrpsys' commanded reference of all 15 joints in degrees (StateHolder)
        deg = np.asarray(self._c().getJointAngles(), dtype=np.float64)
        if deg.shape != (15,):
            raise DriverError(f"NextageClient.getJointAngles() returned {deg.shape[0] if deg.ndim else deg} values; "
                              "expected 15 (torso, head x2, rarm x6, larm x6)")
        q, now = np.radians(deg), time.monotonic()
        with self._lock:
            if self._last is None or now - self._last[0] <= 0:
                v = np.zeros(15)
            else:
                v = (q - self._last[1]) / (now - self._last[0])
            self._last = (now, q)
            return BackendState(q, v, np.zeros(15), dict(self._grippers), time.time_ns())

    def start(self, traj: JointTrajectory) -> None:
        if traj.joint_names != CONTROLLER_ORDER:
            raise DriverError(f"nextage: trajectory joints must be all joints in controller order {CONTROLLER_ORDER}")
        with self._lock:
            if self._traj is not None or self._stop is not None:
                raise DriverError("nextage: a trajectory is already running; stop it first")
            durations = np.diff(traj.times_s).tolist()
            commanded = []
            for gname, joints in GROUPS.items():
                idx = [CONTROLLER_ORDER.index(j) for j in joints]
                rows = traj.positions[:, idx]
                if np.ptp(rows, axis=0).max() <= MOVING_EPS_RAD:
                    continue
                # playPatternOfGroup takes radians and one duration per pose (time to reach it from the previous)
                self._c().playPatternOfGroup(gname, rows[1:].tolist(), durations)
                commanded.append(gname)
            self._traj, self._t0, self._groups = traj, time.monotonic(), tuple(commanded)

    def progress_s(self) -> float:
        with self._lock:
            return time.monotonic() - self._t0 if self._traj is not None else 0.0

    def stop(self, reason: str) -> float:
        with self._lock:
            if self._stop is not None:
                return max(self._stop.duration_s - (time.monotonic() - self._stop_t0), 0.0)
            if self._traj is None:
                return 0.0
            # the commanded reference now: the sequencer follows our pattern, so sample it instead of asking hrpsys
            q, v, a = sample(self._traj, time.monotonic() - self._t0)
            lim = self.limits
            stop = plan_stop(q, v, a, lim.velocity, lim.acceleration, lim.jerk, lim.lower, lim.upper)
            ts, qs = stop.samples(STOP_SAMPLE_S)
            durations = np.diff(np.concatenate([[0.0], ts])).tolist()
            # every group we gave a pattern, resting or not: a resting group may still have motion queued later
            # in its pattern, and only clearing it (then holding the stop profile, constant for it) cancels that
            for gname in self._groups:
                idx = [CONTROLLER_ORDER.index(j) for j in GROUPS[gname]]
                self._c().clearOfGroup(gname)
                self._c().playPatternOfGroup(gname, qs[:, idx].tolist(), durations)
            self._traj, self._stop, self._stop_t0, self._stop_reason = None, stop, time.monotonic(), reason
            return stop.duration_s

    def gripper(self, hand: Hand, command: GripperCommand, timeout_s: float, opening_m: float | None = None) -> str:
        hand, command = gripper_command(hand, command)
        arm, opening = hand.value, command is GripperCommand.OPEN
        method = f"gripper_{arm[0]}_{command.value}"          # NextageClient.gripper_l_open() etc. (hand DIO)
        getattr(self._c(), method)()
        time.sleep(min(self.gripper_open_s if opening else self.gripper_close_s, timeout_s))
        state = "open" if opening else "closed"
        with self._lock:
            self._grippers[arm] = state
        return state

    def _watch_loop(self) -> None:
        while self._running.is_set():
            time.sleep(0.005)
            with self._lock:
                now = time.monotonic()
                if self._traj is not None and now - self._t0 >= self._traj.duration_s:
                    self._traj = None
                    self._notify_end("done", "pattern played to its end (hrpsys gives no completion feedback)")
                elif self._stop is not None and now - self._stop_t0 >= self._stop.duration_s:
                    self._stop = None
                    self._notify_end("stopped", self._stop_reason)
