"""The executor against the real mock bridge process: stops are never lost, a timed-out step stops the robot,
and the robot must be at rest where the last trajectory ended before a gripper acts."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cell.build import Cell
from cell.demo import write_demo_cell
from cell.execute import PlanExecutor, RunStatus, at_rest_mismatch, to_driver_trajectory
from cell.planning import timing_caps
from cell.robot_link import bridge_process, connect_driver
from planner.plan_timing import robot_limits
from planner.timing import Segment, time_segment
from planner.trajectory import GripperCommand, GripperEvent, PlannedTrajectory, TimedPlan

JOINTS = tuple(f"RARM_JOINT{i}" for i in range(6))
SWING = np.array([0.7, 0.0, 0.0, 0.0, 0.0, 0.0])     # rad: a ~2 s move of the right shoulder


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """The demo cell, its mock bridge in real time (time factor 1) and a connected driver."""
    cell = Cell.load(write_demo_cell(tmp_path_factory.mktemp("execute")))
    with bridge_process(cell, "mock", time_factor=1.0) as proc:
        with connect_driver(cell, proc=proc) as driver:
            yield cell, driver


def swing_from_here(cell: Cell, driver, sign: float = 1.0):
    """A timed right-arm move from the robot's current state by ±SWING (rest to rest)."""
    q0 = driver.state().position_of(JOINTS)
    path = np.array([q0, q0 + sign * SWING])
    return time_segment(Segment("swing", JOINTS, path), robot_limits(cell.robot, timing_caps(cell)))


def settle(driver, timeout_s: float = 3.0):
    """The robot's state once it is not executing and still (bounded wait)."""
    deadline = time.monotonic() + timeout_s
    while True:
        state = driver.state()
        if state.executing is None and np.all(np.abs(state.velocities) < 1e-3):
            return state
        assert time.monotonic() < deadline, "the robot did not come to rest"
        time.sleep(0.02)


@pytest.mark.slow
def test_a_stop_while_the_trajectory_is_being_sent_stops_it(rig):
    cell, driver = rig
    traj = swing_from_here(cell, driver)
    assert traj.duration > 1.0
    plan = TimedPlan(200.0, (PlannedTrajectory(0.0, traj),))
    box = []

    def stop_just_before_sending(stage, message, data):
        # the executor emits this right before execute_async: the stop lands in the window where no handle exists
        if stage == "execute" and "name" in data:
            box[0].stop()

    executor = PlanExecutor(driver, cell.config.driver.start_tolerance_rad, on_event=stop_just_before_sending,
                            time_factor=1.0)
    box.append(executor)
    t0 = time.monotonic()
    report = executor.run(plan)
    assert report.status is RunStatus.STOPPED and report.failed_step == 0, report.message
    assert time.monotonic() - t0 < traj.duration, "the trajectory ran to its end despite the stop"
    q = settle(driver).position_of(JOINTS)
    assert abs(q[0] - traj.q[-1][0]) > 0.3, "the arm reached the trajectory's end"


@pytest.mark.slow
def test_a_step_timeout_stops_the_robot_and_says_so(rig):
    cell, driver = rig
    traj = swing_from_here(cell, driver, sign=-1.0)
    plan = TimedPlan(200.0, (PlannedTrajectory(0.0, traj),))
    # the executor believes the bridge runs 100x faster than it does: the step times out while the arm moves
    executor = PlanExecutor(driver, cell.config.driver.start_tolerance_rad, step_timeout_margin_s=0.2,
                            time_factor=100.0)
    t0 = time.monotonic()
    report = executor.run(plan)
    assert report.status is RunStatus.FAULT, report.message
    assert "timeout" in report.message and "stop sent" in report.message and "stopped" in report.message
    assert time.monotonic() - t0 < traj.duration
    state = settle(driver, timeout_s=1.0)           # stopped, not still running to the end
    assert abs(state.position_of(JOINTS)[0] - traj.q[-1][0]) > 0.3


@pytest.mark.slow
def test_unknown_time_factor_waits_for_a_slow_bridge_instead_of_timing_out(rig):
    cell, driver = rig
    traj = swing_from_here(cell, driver, sign=1.0)
    plan = TimedPlan(200.0, (PlannedTrajectory(0.0, traj),))
    # a margin far below the duration: only the bridge still reporting the trajectory keeps the executor waiting
    executor = PlanExecutor(driver, cell.config.driver.start_tolerance_rad, step_timeout_margin_s=0.05,
                            time_factor=None)
    report = executor.run(plan)
    assert report.ok, report.message
    np.testing.assert_allclose(settle(driver).position_of(JOINTS), traj.q[-1], atol=1e-3)


@pytest.mark.slow
def test_a_gripper_waits_for_the_arm_at_rest_where_the_last_trajectory_ended(rig):
    cell, driver = rig
    traj = swing_from_here(cell, driver, sign=-1.0)
    q_end = traj.q[-1]
    assert at_rest_mismatch(driver, JOINTS, q_end, 0.01) is not None     # not there yet
    handle = driver.execute_async(to_driver_trajectory(traj))
    time.sleep(0.5 * traj.duration)
    moving = at_rest_mismatch(driver, JOINTS, driver.state().position_of(JOINTS), 0.01)
    assert moving is not None and "still moves" in moving
    assert handle.wait(traj.duration + 5.0).ok
    assert at_rest_mismatch(driver, JOINTS, q_end, cell.config.driver.start_tolerance_rad) is None
    # in a plan the check passes once the arm is at rest where the trajectory ended, and the gripper acts
    back = swing_from_here(cell, driver, sign=1.0)
    plan = TimedPlan(200.0, (PlannedTrajectory(0.0, back),),
                     (GripperEvent("right", GripperCommand.CLOSE, back.duration, 0.3),))
    report = PlanExecutor(driver, cell.config.driver.start_tolerance_rad, time_factor=1.0).run(plan)
    assert report.ok, report.message
    assert [s.kind for s in report.steps] == ["trajectory", "gripper"]
    assert report.steps[-1].message == "closed"         # the gripper reply: its new state


def test_a_zero_duration_gripper_close_runs_before_the_lift_that_starts_with_it():
    """Plan clock: approach ends at 1 s, close at 1 s taking 0 s, lift from 1 s — the hand closes before it lifts."""
    from cell.execute import plan_steps
    from planner.trajectory import PathKind, TimedTrajectory

    def traj(name):
        t = np.array([0.0, 1.0])
        z = np.zeros((2, 1))
        return TimedTrajectory(name, PathKind.CARTESIAN, ("J",), t, z, z, z)

    timed = TimedPlan(200.0, (PlannedTrajectory(0.0, traj("approach")), PlannedTrajectory(1.0, traj("lift"))),
                      (GripperEvent("right", GripperCommand.CLOSE, 1.0, 0.0),))
    order = [obj.name if kind == "trajectory" else f"{obj.command.value}" for kind, obj in plan_steps(timed)]
    assert order == ["approach", "close", "lift"]
