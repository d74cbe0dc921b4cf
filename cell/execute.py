"""Execute a timed plan on a robot driver, step by step, checking the robot's state before every step.

The planner's timed trajectories are converted here, at the edge, into the driver's `JointTrajectory`. Every
step (a trajectory or a gripper action) starts only if the robot reports being where the plan expects it, within
the cell's start tolerance (before a gripper action: at rest where the previous trajectory ended); any fault — a
rejection, a lost bridge, a stop, a state mismatch, a step that outlives its timeout (the robot is then stopped) —
aborts the run and the report says which step and why. Nothing moves on a trajectory the planner's validator has
not passed.

Steps run in the plan's time order; a gripper action that starts when a trajectory starts goes first (it ends at
that instant when it takes no time), and simultaneous gripper actions keep the plan's order. In a hand-over the
taking hand closes, then the giving hand opens: the open is sent only once the bridge reports the taker's
gripper closed (the state its close step ended with), so the part is never let go of by both. A trajectory that
ends with its hand closing on a part (an approach, a hand-over take) may be given a preshape: the jaws open to the
segment's planned opening before it starts, since they may still have the narrower opening of that hand's last
release.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from cell.runlog import GRIPPER_TOPIC, PRESHAPE_TOPIC, TRAJECTORY_REPLY_TOPIC, TRAJECTORY_TOPIC
from drivers.base import ExecutionStatus, GripperCommand, Hand, JointTrajectory, RobotDriver
from drivers.errors import DriverError
from planner.trajectory import GripperEvent, TimedPlan, TimedTrajectory

log = logging.getLogger(__name__)


class RunStatus(str, enum.Enum):
    """How the execution of a timed plan ended."""

    DONE = "done"
    STOPPED = "stopped"
    FAULT = "fault"
    REFUSED = "refused"      # nothing moved: the robot was not where the plan starts, or the plan is invalid


class StepKind(enum.StrEnum):
    """What one execution step does: run a trajectory or open/close a gripper."""

    TRAJECTORY = "trajectory"
    GRIPPER = "gripper"


@dataclass
class StepRecord:
    """One executed step: its plan_steps index, kind, name, how it ended (the driver's status) and how long it took."""

    index: int
    kind: StepKind
    name: str
    status: ExecutionStatus
    message: str = ""
    elapsed_s: float = 0.0

    def __post_init__(self) -> None:
        self.kind, self.status = StepKind(self.kind), ExecutionStatus(self.status)

    def to_dict(self) -> dict:
        """JSON-ready form (enums as their values)."""
        return {"index": self.index, "kind": self.kind.value, "name": self.name, "status": self.status.value,
                "message": self.message, "elapsed_s": self.elapsed_s}


@dataclass
class RunReport:
    status: RunStatus
    message: str
    steps: list[StepRecord] = field(default_factory=list)
    failed_step: int | None = None
    states_at_gripper: list[dict] = field(default_factory=list)   # joint state seen at each gripper event

    @property
    def ok(self) -> bool:
        return self.status is RunStatus.DONE

    def to_dict(self) -> dict:
        return {"status": self.status.value, "message": self.message, "failed_step": self.failed_step,
                "steps": [s.to_dict() for s in self.steps], "states_at_gripper": self.states_at_gripper}


def to_driver_trajectory(traj: TimedTrajectory) -> JointTrajectory:
    """The planner's timed trajectory as the driver's message type (same joints, samples and units)."""
    return JointTrajectory(traj.joint_names, traj.t, traj.q, traj.qd, traj.qdd)


def plan_steps(timed: TimedPlan) -> list[tuple[StepKind, object]]:
    """Trajectories and gripper events in time order; a gripper event runs before a trajectory that starts with it,
    and simultaneous gripper events keep the plan's order."""
    items = [(m.t_start_s, 1, i, StepKind.TRAJECTORY, m.trajectory) for i, m in enumerate(timed.motions)]
    items += [(g.t_start_s, 0, i, StepKind.GRIPPER, g) for i, g in enumerate(timed.gripper_events)]
    return [(kind, obj) for _, _, _, kind, obj in sorted(items, key=lambda x: x[:3])]


def handover_mismatch(event, previous: tuple | None) -> str | None:
    """Why the giver must not open yet, or None: `previous` = (event, reported state) of the gripper step right
    before; when that closed the other hand, it must have reported 'closed'."""
    if previous is None or event.command.value != "open":
        return None
    before, taker = previous
    if before.command.value != "close" or before.arm == event.arm or str(taker) == "closed":
        return None
    return (f"hand-over: the {before.arm} gripper reports {taker!r}, not 'closed'; opening the {event.arm} "
            f"gripper now would drop the part")


def state_mismatch(driver: RobotDriver, names: tuple[str, ...], q_expected: np.ndarray, tol_rad: float) -> str | None:
    """Why the robot is not at q_expected (joint, value, expected), or None when it is within tolerance."""
    state = driver.state()
    q = state.position_of(list(names))
    err = np.abs(q - q_expected)
    if np.all(err <= tol_rad):
        return None
    j = int(np.argmax(err))
    return (f"robot joint {names[j]} is at {q[j]:.4f} rad, the plan expects {q_expected[j]:.4f} rad "
            f"(tolerance {tol_rad} rad)")


REST_RAD_S = 0.02              # joint speeds below this count as at rest before a gripper action
STOP_WAIT_S = 5.0              # after a stop sent on a step timeout, wait this long at most for the end event
UNKNOWN_FACTOR_SLACK = 10.0    # unknown bridge time factor: wait up to this many durations while it still runs


def at_rest_mismatch(driver: RobotDriver, names: tuple[str, ...], q_expected: np.ndarray, tol_rad: float) -> str | None:
    """Why the robot is not at rest at q_expected (joint, value or speed), or None when it is."""
    why = state_mismatch(driver, names, q_expected, tol_rad)
    if why is not None:
        return why
    state = driver.state()
    index = {n: i for i, n in enumerate(state.names)}
    speeds = np.abs(state.velocities[[index[n] for n in names]])
    if np.all(speeds <= REST_RAD_S):
        return None
    j = int(np.argmax(speeds))
    return f"robot joint {names[j]} still moves at {speeds[j]:.4f} rad/s (at rest below {REST_RAD_S} rad/s)"


class PlanExecutor:
    """Runs a timed plan on a connected driver; `stop()` (from any thread) aborts it with a safe stop.

    `time_factor` is the bridge's simulated seconds per wall second when known (the caller started the bridge);
    None means unknown: a step may then take up to UNKNOWN_FACTOR_SLACK times its duration while the bridge
    reports it still executing, and only a step the bridge no longer runs times out at duration + margin.
    """

    def __init__(self, driver: RobotDriver, start_tolerance_rad: float = 0.01,
                 on_event: Callable[[str, str, dict], None] | None = None, step_timeout_margin_s: float = 5.0,
                 time_factor: float | None = None, runlog=None):
        self.driver = driver
        self.runlog = runlog
        self.tol = start_tolerance_rad
        self.on_event = on_event or (lambda stage, message, data: None)
        self.margin = step_timeout_margin_s
        self.time_factor = time_factor
        self._lock = threading.Lock()      # guards _stop and _handle together: a stop is never lost between them
        self._stop = threading.Event()
        self._handle = None
        self.open_widths: dict[int, float] = {}   # step index -> jaw opening (m) for that step's gripper open
        self.preshapes: dict[int, tuple[GripperEvent, float]] = {}   # trajectory step -> (open, opening m) before it

    def stop(self) -> None:
        """Abort the run: the current trajectory stops safely (ruckig on the robot side), nothing else starts."""
        with self._lock:
            self._stop.set()
            handle = self._handle
        try:
            if handle is not None:
                handle.stop()
            else:
                # between steps or while a trajectory is being sent: run() stops that one once it is accepted
                self.driver.stop()
        except DriverError as exc:
            log.warning("stop request failed: %s", exc)

    def _start(self, traj: TimedTrajectory):
        """Send one trajectory; a stop that arrived while it was being sent stops it at once."""
        handle = self.driver.execute_async(to_driver_trajectory(traj))
        with self._lock:
            self._handle = handle
            stopped = self._stop.is_set()
        if stopped:
            try:
                handle.stop()
            except DriverError as exc:
                log.warning("stop of the just-accepted %s failed: %s", traj.name, exc)
        return handle

    def _wait_end(self, handle, duration_s: float):
        """The step's end report; TIMEOUT only when the bridge neither ended it nor still runs it in time."""
        if self.time_factor is not None:
            return handle.wait(duration_s / self.time_factor + self.margin)
        deadline = time.monotonic() + UNKNOWN_FACTOR_SLACK * duration_s + self.margin
        result = handle.wait(duration_s + self.margin)
        while result.status is ExecutionStatus.TIMEOUT and time.monotonic() < deadline and self._running(handle):
            result = handle.wait(min(1.0, max(0.0, deadline - time.monotonic())))
        return result

    def _running(self, handle) -> bool:
        """True while the bridge's fresh joint state says it executes this trajectory."""
        try:
            return self.driver.state().executing == handle.trajectory_id
        except DriverError:
            return False

    def _stop_after_timeout(self, handle, name: str, message: str) -> str:
        """Safe stop of a step that outlived its timeout; the abort message says how it ended."""
        try:
            self.driver.stop()
        except DriverError as exc:
            return f"{name}: {message}; the stop request failed: {exc}"
        end = handle.wait(STOP_WAIT_S)
        if end.status is ExecutionStatus.TIMEOUT:
            return f"{name}: {message}; stop sent, no end event within {STOP_WAIT_S} s after it"
        return f"{name}: {message}; stop sent, the trajectory ended {end.status.value}"

    def run(self, timed: TimedPlan) -> RunReport:
        steps = plan_steps(timed)
        report = RunReport(RunStatus.DONE, "")
        last: TimedTrajectory | None = None       # the trajectory executed before the current step
        last_gripper = None                       # the gripper event right before this step (None after a motion)
        for i, (kind, obj) in enumerate(steps):
            with self._lock:
                if self._stop.is_set():
                    return self._abort(report, i, RunStatus.STOPPED, "stopped before step start")
            t0 = time.monotonic()
            try:
                if kind is StepKind.TRAJECTORY:
                    traj: TimedTrajectory = obj
                    why = state_mismatch(self.driver, traj.joint_names, traj.q[0], self.tol)
                    if why is not None:
                        status = RunStatus.REFUSED if i == 0 else RunStatus.FAULT
                        return self._abort(report, i, status, f"before {traj.name}: {why}")
                    if i in self.preshapes:
                        self._preshape(i, *self.preshapes[i])
                    self.on_event("execute", f"step {i + 1}/{len(steps)}: {traj.name}",
                                  {"step": i, "steps": len(steps), "name": traj.name})
                    self._log(TRAJECTORY_TOPIC, {"step": i, **traj.to_dict()})
                    handle = self._start(traj)
                    result = self._wait_end(handle, float(traj.t[-1]))
                    message = result.message
                    if result.status is ExecutionStatus.TIMEOUT:
                        message = self._stop_after_timeout(handle, traj.name, result.message)
                    with self._lock:
                        self._handle = None
                    self._log(TRAJECTORY_REPLY_TOPIC, {"step": i, "name": traj.name, "status": result.status.value,
                                                       "message": message, "elapsed_s": result.elapsed_s})
                    report.steps.append(StepRecord(i, kind, traj.name, result.status, message,
                                                   time.monotonic() - t0))
                    if result.status is not ExecutionStatus.DONE:
                        status = RunStatus.STOPPED if result.status is ExecutionStatus.STOPPED else RunStatus.FAULT
                        return self._abort(report, i, status, f"{traj.name}: {result.status.value} {message}")
                    last, last_gripper = traj, None
                else:
                    event = obj
                    if last is not None:
                        why = at_rest_mismatch(self.driver, last.joint_names, last.q[-1], self.tol)
                        if why is not None:
                            return self._abort(report, i, RunStatus.FAULT,
                                               f"before {event.arm} {event.command.value}: {why}")
                    state = self.driver.state()
                    why = handover_mismatch(event, last_gripper)
                    if why is not None:
                        return self._abort(report, i, RunStatus.FAULT,
                                           f"before {event.arm} {event.command.value}: {why}")
                    report.states_at_gripper.append({"step": i, "arm": event.arm, "command": event.command.value,
                                                     "names": list(state.names),
                                                     "positions": state.positions.tolist()})
                    self.on_event("gripper", f"step {i + 1}/{len(steps)}: {event.arm} {event.command.value}",
                                  {"step": i, "steps": len(steps), "arm": event.arm, "command": event.command.value})
                    factor = self.time_factor or 1.0 / UNKNOWN_FACTOR_SLACK
                    width = self.open_widths.get(i)
                    result = self.driver.gripper(Hand(event.arm), GripperCommand(event.command.value),
                                                 timeout_s=event.duration_s / factor + self.margin,
                                                 **({} if width is None else {"opening_m": width}))
                    self._log(GRIPPER_TOPIC, {"step": i, "arm": event.arm, "command": event.command.value,
                                              "state": str(result), "joint_state": report.states_at_gripper[-1]})
                    report.steps.append(StepRecord(i, kind, f"{event.arm} {event.command.value}", ExecutionStatus.DONE,
                                                   str(result),
                                                   time.monotonic() - t0))
                    last_gripper = (event, result)
            except DriverError as exc:
                with self._lock:
                    self._handle = None
                self._log(TRAJECTORY_REPLY_TOPIC if kind is StepKind.TRAJECTORY else GRIPPER_TOPIC,
                          {"step": i, "status": "error", "message": str(exc)})
                status = RunStatus.STOPPED if self._stop.is_set() else RunStatus.FAULT
                return self._abort(report, i, status, f"step {i + 1} ({kind.value}): {exc}")
        report.message = f"executed {len(steps)} steps"
        return report

    def _preshape(self, i: int, event: GripperEvent, opening_m: float) -> None:
        """Open `event.arm`'s jaws to opening_m (m) before trajectory step i (the robot at rest at its start)."""
        factor = self.time_factor or 1.0 / UNKNOWN_FACTOR_SLACK
        result = self.driver.gripper(Hand(event.arm), GripperCommand.OPEN, opening_m=opening_m,
                                     timeout_s=event.duration_s / factor + self.margin)
        self._log(PRESHAPE_TOPIC, {"step": i, "arm": event.arm, "command": "open", "preshape": True,
                                   "opening_m": opening_m, "state": str(result)})

    def _log(self, topic: str, obj: dict) -> None:
        if self.runlog is not None:
            self.runlog.json(topic, obj)

    def _abort(self, report: RunReport, step: int, status: RunStatus, message: str) -> RunReport:
        report.status, report.failed_step, report.message = status, step, message
        self.on_event("execute", f"stopped at step {step + 1}: {message}", {"step": step, "status": status.value})
        return report
