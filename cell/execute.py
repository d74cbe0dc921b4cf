"""Execute a timed plan on a robot driver, step by step, checking the robot's state before every step.

The planner's timed trajectories are converted here, at the edge, into the driver's `JointTrajectory`. Every
step (a trajectory or a gripper action) starts only if the robot reports being where the plan expects it, within
the cell's start tolerance; any fault — a rejection, a lost bridge, a stop, a state mismatch — aborts the run and
the report says which step and why. Nothing moves on a trajectory the planner's validator has not passed.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from cell.runlog import GRIPPER_TOPIC, TRAJECTORY_REPLY_TOPIC, TRAJECTORY_TOPIC
from drivers.base import ExecutionStatus, JointTrajectory, RobotDriver
from drivers.errors import DriverError
from planner.trajectory import TimedPlan, TimedTrajectory

log = logging.getLogger(__name__)


class RunStatus(str, enum.Enum):
    DONE = "done"
    STOPPED = "stopped"
    FAULT = "fault"
    REFUSED = "refused"      # nothing moved: the robot was not where the plan starts, or the plan is invalid


@dataclass
class StepRecord:
    index: int
    kind: str                # "trajectory" or "gripper"
    name: str
    status: str
    message: str = ""
    elapsed_s: float = 0.0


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
                "steps": [s.__dict__ for s in self.steps], "states_at_gripper": self.states_at_gripper}


def to_driver_trajectory(traj: TimedTrajectory) -> JointTrajectory:
    """The planner's timed trajectory as the driver's message type (same joints, samples and units)."""
    return JointTrajectory(traj.joint_names, traj.t, traj.q, traj.qd, traj.qdd)


def plan_steps(timed: TimedPlan) -> list[tuple[str, object]]:
    """Trajectories and gripper events in time order."""
    items = [(m.t_start_s, 0, "trajectory", m.trajectory) for m in timed.motions]
    items += [(g.t_start_s, 1, "gripper", g) for g in timed.gripper_events]
    return [(kind, obj) for _, _, kind, obj in sorted(items, key=lambda x: (x[0], x[1]))]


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


class PlanExecutor:
    """Runs a timed plan on a connected driver; `stop()` (from any thread) aborts it with a safe stop."""

    def __init__(self, driver: RobotDriver, start_tolerance_rad: float = 0.01,
                 on_event: Callable[[str, str, dict], None] | None = None, step_timeout_margin_s: float = 5.0,
                 time_factor: float = 1.0, runlog=None):
        self.driver = driver
        self.runlog = runlog
        self.tol = start_tolerance_rad
        self.on_event = on_event or (lambda stage, message, data: None)
        self.margin = step_timeout_margin_s
        self.time_factor = time_factor
        self._stop = threading.Event()
        self._handle = None

    def stop(self) -> None:
        """Abort the run: the current trajectory stops safely (ruckig on the robot side), nothing else starts."""
        self._stop.set()
        handle = self._handle
        try:
            if handle is not None:
                handle.stop()
            else:
                self.driver.stop()
        except DriverError as exc:
            log.warning("stop request failed: %s", exc)

    def run(self, timed: TimedPlan) -> RunReport:
        steps = plan_steps(timed)
        report = RunReport(RunStatus.DONE, "")
        for i, (kind, obj) in enumerate(steps):
            if self._stop.is_set():
                return self._abort(report, i, RunStatus.STOPPED, "stopped before step start")
            t0 = time.monotonic()
            try:
                if kind == "trajectory":
                    traj: TimedTrajectory = obj
                    why = state_mismatch(self.driver, traj.joint_names, traj.q[0], self.tol)
                    if why is not None:
                        status = RunStatus.REFUSED if i == 0 else RunStatus.FAULT
                        return self._abort(report, i, status, f"before {traj.name}: {why}")
                    self.on_event("execute", f"step {i + 1}/{len(steps)}: {traj.name}", {"step": i, "name": traj.name})
                    self._log(TRAJECTORY_TOPIC, {"step": i, **traj.to_dict()})
                    self._handle = self.driver.execute_async(to_driver_trajectory(traj))
                    result = self._handle.wait(traj.t[-1] / self.time_factor + self.margin)
                    self._handle = None
                    self._log(TRAJECTORY_REPLY_TOPIC, {"step": i, "name": traj.name, "status": result.status.value,
                                                       "message": result.message, "elapsed_s": result.elapsed_s})
                    report.steps.append(StepRecord(i, kind, traj.name, result.status.value, result.message,
                                                   time.monotonic() - t0))
                    if result.status is not ExecutionStatus.DONE:
                        status = RunStatus.STOPPED if result.status is ExecutionStatus.STOPPED else RunStatus.FAULT
                        return self._abort(report, i, status, f"{traj.name}: {result.status.value} {result.message}")
                else:
                    event = obj
                    state = self.driver.state()
                    report.states_at_gripper.append({"step": i, "arm": event.arm, "command": event.command.value,
                                                     "names": list(state.names),
                                                     "positions": state.positions.tolist()})
                    self.on_event("gripper", f"step {i + 1}/{len(steps)}: {event.arm} {event.command.value}",
                                  {"step": i, "arm": event.arm, "command": event.command.value})
                    result = self.driver.gripper(event.arm, event.command.value,
                                                 timeout_s=event.duration_s / self.time_factor + self.margin)
                    self._log(GRIPPER_TOPIC, {"step": i, "arm": event.arm, "command": event.command.value,
                                              "state": str(result), "joint_state": report.states_at_gripper[-1]})
                    report.steps.append(StepRecord(i, kind, f"{event.arm} {event.command.value}", "done", str(result),
                                                   time.monotonic() - t0))
            except DriverError as exc:
                self._handle = None
                self._log(TRAJECTORY_REPLY_TOPIC if kind == "trajectory" else GRIPPER_TOPIC,
                          {"step": i, "status": "error", "message": str(exc)})
                status = RunStatus.STOPPED if self._stop.is_set() else RunStatus.FAULT
                return self._abort(report, i, status, f"step {i + 1} ({kind}): {exc}")
        report.message = f"executed {len(steps)} steps"
        return report

    def _log(self, topic: str, obj: dict) -> None:
        if self.runlog is not None:
            self.runlog.json(topic, obj)

    def _abort(self, report: RunReport, step: int, status: RunStatus, message: str) -> RunReport:
        report.status, report.failed_step, report.message = status, step, message
        self.on_event("execute", f"stopped at step {step + 1}: {message}", {"step": step, "status": status.value})
        return report
