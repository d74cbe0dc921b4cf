"""The teach-then-run workflow: perceive → plan → time → check → execute, every stage logged to the run log.

`run_cell` is what `cell run`, `cell demo` and the remote-control service call. It never moves the robot on a
trajectory the validator has not passed, refuses a saved plan whose start no longer matches the robot or the
parts (perceived, or the cell file's initial poses when nothing is perceived), and on any fault stops and reports
the stage, the step and the reason.
"""

from __future__ import annotations

import enum
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from cell.build import Cell
from cell.errors import CellError
from cell.execute import PlanExecutor, RunReport
from cell.plan_meaning import check_plan_meaning
from cell.provenance import PROVENANCE_TOPIC, provenance
from cell.planning import plan_cell, plan_summary, time_and_check
from cell.runlog import PLAN_TOPIC, POSES_TOPIC, RunLog
from cell.runlog_scene import HoldFollower, frame_logger, start_scene
from perception.parts import pose_error
from planner.errors import PlannerError
from planner.plan import PlanResult

EventSink = Callable[[str, str, dict], None]


class Outcome(enum.StrEnum):
    """How a run ended."""

    DONE = "done"                 # executed open loop
    PLANNED = "planned"           # dry run: planned and checked, nothing moved
    STOPPED = "stopped"
    FAULT = "fault"
    REFUSED = "refused"           # nothing moved: invalid plan, or the robot/parts are not where it starts
    FAILED = "failed"             # perception or planning found no answer
    ASSEMBLED = "assembled"       # closed loop: executed and the final X_AB verified
    ASSEMBLED_OUT_OF_TOLERANCE = "assembled_out_of_tolerance"
    SLIPPED = "slipped"           # closed loop: a part was not in the hand after its lift


@dataclass
class RunOutcome:
    """How a run ended, with the stage it reached and what it produced."""

    status: Outcome
    stage: str
    message: str
    plan: PlanResult | None = None
    report: RunReport | None = None
    summary: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.status = Outcome(self.status)

    @property
    def ok(self) -> bool:
        """True when the run did what was asked (executed, assembled, or planned on a dry run)."""
        return self.status in (Outcome.DONE, Outcome.PLANNED, Outcome.ASSEMBLED)

    def to_dict(self) -> dict:
        """JSON-ready form (the status as its value)."""
        return {"status": self.status.value, "stage": self.stage, "message": self.message, "summary": self.summary,
                "timings_s": self.timings_s, "report": None if self.report is None else self.report.to_dict()}


def check_plan_still_valid(plan: PlanResult, poses: dict[str, np.ndarray] | None, q_robot: dict[str, float] | None,
                           tol_m: float = 0.005, tol_deg: float = 2.0, tol_rad: float = 0.01,
                           poses_from: str = "perceived") -> None:
    """Refuse a saved plan when the parts' poses (`poses_from` says where they come from) or the robot's state
    no longer match its start."""
    if poses is not None:
        for name, X in poses.items():
            if name not in plan.initial_poses:
                raise CellError(f"the plan knows no part {name!r}; it plans {list(plan.initial_poses)}")
            dt, dr = pose_error(plan.initial_poses[name], X)
            if dt > tol_m or dr > tol_deg:
                raise CellError(f"part {name} ({poses_from}) is {dt * 1000:.1f} mm / {dr:.1f} deg away from where "
                                f"the plan expects it (tolerance {tol_m * 1000:.0f} mm / {tol_deg:.0f} deg): "
                                "plan again")
    if q_robot is not None:
        for i, name in enumerate(plan.joint_names):
            if name in q_robot and abs(q_robot[name] - plan.q_start[i]) > tol_rad:
                raise CellError(f"robot joint {name} is at {q_robot[name]:.4f} rad, the plan starts at "
                                f"{plan.q_start[i]:.4f} rad (tolerance {tol_rad} rad): move home or plan again")


class _StateRecorder:
    """Logs the driver's joint states to the run log at a fixed rate while a run executes."""

    def __init__(self, driver, runlog: RunLog | None, rate_hz: float = 50.0):
        self.driver, self.runlog, self.period = driver, runlog, 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self):
        if self.runlog is not None:
            self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)   # one write at most; a write after close is ignored by _loop

    def _loop(self):
        last = None
        while not self._stop.wait(self.period):
            state = getattr(self.driver, "last_state", None)
            if state is None or state.stamp_ns == last:
                continue
            last = state.stamp_ns
            try:
                self.runlog.joint_state(state.stamp_ns, list(state.names), state.positions, state.velocities)
            except CellError:
                if self._stop.is_set() or self.runlog.closed:   # the log closed at the end of the run: nothing lost
                    return
                raise


def run_cell(cell: Cell, driver=None, *, runlog: RunLog | None = None, scene=None, plan_file: str | Path | None = None,
             X_AB: np.ndarray | None = None, dry_run: bool = False, on_event: EventSink | None = None,
             executor_box: list | None = None, time_factor: float | None = None,
             time_limit_s: float | None = None, look=None, loop_tolerances=None) -> RunOutcome:
    """Perceive (if `scene` is a frame source), plan (or load `plan_file`), time, check, then execute on `driver`.

    `executor_box`, if given, receives the PlanExecutor so another thread can stop the run. `time_factor` is the
    bridge's (simulated s per wall s) when the caller knows it; None lets the executor wait generously.
    `look(n)`, if given, is a camera on the cell now (a FrameSource of n frames): execution is then closed-loop
    (cell.closed_loop) and the outcome `assembled`, `assembled_out_of_tolerance` or the failing stage.
    """
    timings: dict[str, float] = {}
    if runlog is not None:             # what produced this log: version, effective cell config, planner options
        runlog.json(PROVENANCE_TOPIC, provenance(cell, time_limit_s))
    scene3d = start_scene(runlog, cell) if runlog is not None else None
    holds: list[HoldFollower] = []      # set once the plan is known; follows the parts through gripper actions

    def emit(event_stage: str, message: str, **data):
        if runlog is not None:
            runlog.event(event_stage, message, **data)
            if event_stage == "gripper" and holds:
                if driver is not None:   # the robot's state right now (at rest): the part is released there
                    state = driver.state()
                    runlog.joint_state(state.stamp_ns, list(state.names), state.positions, state.velocities)
                holds[0].on_gripper(data["arm"], data["command"])
        if on_event is not None:
            on_event(event_stage, message, data)

    def fail(stage: str, status: Outcome | str, message: str, **kw) -> RunOutcome:
        status = Outcome(status)
        emit("abort", f"{stage}: {message}", failed_stage=stage, status=status.value)
        return RunOutcome(status, stage, message, timings_s=timings, **kw)

    # -- perceive ------------------------------------------------------------------------------------------------
    poses = None
    if scene is not None:
        from cell.vision import perceive

        t = time.perf_counter()
        emit("perceive", "finding the parts")
        found = perceive(cell, scene, on_frame=None if runlog is None else frame_logger(runlog, scene3d))
        timings["perceive"] = time.perf_counter() - t
        if runlog is not None:
            runlog.json(POSES_TOPIC, {n: {"found": p.X_WP is not None, "reason": p.reason,
                                                   "X_WP": None if p.X_WP is None else np.asarray(p.X_WP).tolist()}
                                               for n, p in found.items()})
        missing = {n: p.reason for n, p in found.items() if p.X_WP is None}
        if missing:
            return fail("perceive", Outcome.FAILED,
                        "part not found: " + "; ".join(f"{n} ({r})" for n, r in missing.items()))
        poses = {n: np.asarray(p.X_WP) for n, p in found.items()}
        for name, X_WP in poses.items():
            if runlog is not None:
                runlog.place_part(name, X_WP)
        emit("perceive", "found " + ", ".join(f"{n} at ({X[0, 3]:.3f}, {X[1, 3]:.3f})" for n, X in poses.items()))
    # -- plan ----------------------------------------------------------------------------------------------------
    t = time.perf_counter()
    if plan_file is not None:
        try:
            plan = PlanResult.load(plan_file)
            two = len(cell.config.part_names) == 2
            check_plan_meaning(plan, cell.robot, cell.config.part_names, X_AB if X_AB is not None or not two else
                               cell.relative_pose(), cell.config.assembly.position_xy_m)
        except (PlannerError, CellError) as exc:
            return fail("plan", Outcome.REFUSED, f"plan file {plan_file}: {exc}")
        emit("plan", f"loaded plan {plan_file}")
        q_robot = None
        if driver is not None and not dry_run:
            state = driver.state()
            q_robot = dict(zip(state.names, state.positions.tolist()))
        poses_from = "perceived"
        if poses is None:        # nothing perceived: the parts must still stand where the cell file puts them
            poses_from = f"cell file {cell.path.name} initial_pose, nothing perceived"
        try:
            check_plan_still_valid(plan, poses if poses is not None else cell.initial_poses(), q_robot,
                                   tol_rad=cell.config.driver.start_tolerance_rad, poses_from=poses_from)
        except CellError as exc:
            return fail("plan", Outcome.REFUSED, str(exc), plan=plan)
    else:
        emit("plan", "planning")
        plan = plan_cell(cell, initial_poses=poses, X_AB=X_AB, time_limit_s=time_limit_s)
    timings["plan"] = time.perf_counter() - t
    if not plan.solved:
        if runlog is not None:
            runlog.json(PLAN_TOPIC, plan.to_dict())
        return fail("plan", Outcome.FAILED, f"{plan.status.value}: {plan.reason}", plan=plan,
                    summary=plan_summary(plan))
    # -- time and check ------------------------------------------------------------------------------------------
    t = time.perf_counter()
    timed, check = time_and_check(cell, plan, check=True)
    timings["time_and_check"] = time.perf_counter() - t
    summary = plan_summary(plan)
    if runlog is not None:
        runlog.json(PLAN_TOPIC, plan.to_dict())
        for name, X_WP in plan.initial_poses.items():
            runlog.place_part(name, X_WP)
        holds.append(HoldFollower(runlog, plan))
    emit("plan", f"planned: {plan.reason}; robot cycle time {timed.cycle_time_s:.1f} s", summary=summary)
    if not check.ok:
        return fail("check", Outcome.REFUSED, "the timed plan failed validation: " +
                    "; ".join(str(v) for v in check.violations[:5]), plan=plan, summary=summary)
    if dry_run or driver is None:
        emit("done", "dry run: planned and checked, nothing executed")
        return RunOutcome(Outcome.PLANNED, "check", "planned and checked (dry run)", plan, summary=summary,
                          timings_s=timings)
    # -- execute -------------------------------------------------------------------------------------------------
    t = time.perf_counter()
    executor = PlanExecutor(driver, cell.config.driver.start_tolerance_rad, on_event=lambda s, m, d: emit(s, m, **d),
                            time_factor=time_factor, runlog=runlog)
    if executor_box is not None:
        executor_box.append(executor)
    emit("execute", f"executing {len(timed.motions)} trajectories and {len(timed.gripper_events)} gripper actions")
    if look is not None:
        return _run_closed_loop(cell, driver, executor, look, plan, timed, summary, timings, t, emit, runlog,
                                X_AB if X_AB is not None else cell.relative_pose(), loop_tolerances, time_limit_s)
    from cell.closed_loop import set_jaw_openings

    with _StateRecorder(driver, runlog):
        set_jaw_openings(cell, driver, executor, plan, timed)
        report = executor.run(timed)
    timings["execute"] = time.perf_counter() - t
    if runlog is not None:
        runlog.json("/cell/execution", report.to_dict(), schema_name="assembly_cell.ExecutionReport")
    if not report.ok:
        return fail("execute", report.status.value, report.message, plan=plan, report=report, summary=summary)
    emit("done", f"assembled: {report.message}")
    return RunOutcome(Outcome.DONE, "execute", report.message, plan, report, summary, timings)


def _run_closed_loop(cell, driver, executor, look, plan, timed, summary, timings, t0, emit, runlog, X_AB, tol,
                     time_limit_s) -> RunOutcome:
    """Execute with re-perception, re-planning and the final X_AB check (cell.closed_loop)."""
    from cell.closed_loop import ClosedLoop, loop_tolerances

    loop = ClosedLoop(cell, driver, executor, look, X_AB, emit, runlog, tol or loop_tolerances(cell), time_limit_s)
    with _StateRecorder(driver, runlog):
        out = loop.run(plan, timed)
    timings["execute"] = time.perf_counter() - t0
    if runlog is not None:
        runlog.json("/cell/execution", out.report.to_dict(), schema_name="assembly_cell.ExecutionReport")
    summary = {**plan_summary(out.plan), "closed_loop": {
        "replans": out.replans, "looks": len(out.looks),
        "assembled_error_mm": None if out.error_m is None else round(1000 * out.error_m, 3),
        "assembled_error_deg": None if out.error_deg is None else round(out.error_deg, 3)}}
    status = Outcome(out.status)
    if status is Outcome.ASSEMBLED:
        emit("done", out.message)
    elif status is Outcome.ASSEMBLED_OUT_OF_TOLERANCE:
        emit("abort", out.message, failed_stage="verify", status=out.status)
    return RunOutcome(status, out.stage, out.message, out.plan, out.report, summary, timings)
