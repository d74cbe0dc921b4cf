"""Executing a hand-over (issue 19): gripper events in the right order, the giver opens only after the taker
reported closed, and the upside-down peg's plan runs on the real mock bridge process."""

from __future__ import annotations

import numpy as np
import pytest

from cell.build import Cell
from cell.execute import PlanExecutor, handover_mismatch, plan_steps
from cell.pictures import plan_keyframes, plan_storyboard
from cell.planning import format_plan_summary, plan_cell, plan_summary, time_and_check
from cell.robot_link import bridge_process, connect_driver
from planner.plan import SegmentKind
from planner.trajectory import GripperCommand, GripperEvent, PathKind, PlannedTrajectory, TimedPlan, TimedTrajectory
from tests.conftest import ASSETS

HANDOVER = ASSETS / "demo_cell_handover.yaml"
TIME_FACTOR = 8.0


def _still(name: str, duration_s: float) -> TimedTrajectory:
    t = np.linspace(0.0, duration_s, 5)
    q = np.zeros((5, 1))
    return TimedTrajectory(name, PathKind.JOINT, ("J",), t, q, q, q)


def test_simultaneous_gripper_events_run_in_plan_order_before_the_motion_that_starts_then():
    # zero-time grippers: the taker's close and the giver's open both sit at t = 1 s, where the giver's motion starts
    take, give = _still("take", 1.0), _still("give", 1.0)
    timed = TimedPlan(200.0, (PlannedTrajectory(0.0, take), PlannedTrajectory(1.0, give)),
                      (GripperEvent("right", GripperCommand.CLOSE, 1.0, 0.0),
                       GripperEvent("left", GripperCommand.OPEN, 1.0, 0.0)))
    steps = plan_steps(timed)
    names = [obj.name if kind == "trajectory" else f"{obj.arm} {obj.command.value}" for kind, obj in steps]
    assert names == ["take", "right close", "left open", "give"]


def test_the_giver_opens_only_after_the_taker_reported_closed():
    close, open_ = (GripperEvent("right", GripperCommand.CLOSE, 0.0, 0.5),
                    GripperEvent("left", GripperCommand.OPEN, 0.5, 0.5))
    assert handover_mismatch(open_, (close, "closed")) is None
    why = handover_mismatch(open_, (close, "closing"))
    assert why is not None and "right gripper reports 'closing'" in why and "drop the part" in why
    assert handover_mismatch(open_, None) is None                                  # an ordinary release
    assert handover_mismatch(open_, (GripperEvent("left", GripperCommand.CLOSE, 0.0, 0.5), "closing")) is None


@pytest.fixture(scope="module")
def handover_plan():
    cell = Cell.load(HANDOVER)
    plan = plan_cell(cell)
    assert plan.solved, plan.reason
    timed, report = time_and_check(cell, plan, check=True)
    assert report.ok
    return cell, plan, timed


@pytest.mark.slow
def test_the_hand_over_plan_runs_on_the_mock_bridge(handover_plan):
    cell, plan, timed = handover_plan
    taker = next(s for s in plan.segments if s.kind is SegmentKind.TAKE).arm.value
    giver = next(s for s in plan.segments if s.kind is SegmentKind.GIVE).arm.value
    with bridge_process(cell, "mock", time_factor=TIME_FACTOR) as proc:
        with connect_driver(cell, proc=proc) as driver:
            report = PlanExecutor(driver, cell.config.driver.start_tolerance_rad, time_factor=TIME_FACTOR).run(timed)
            grippers = driver.state().grippers
    assert report.ok, report.message
    steps = [s.name for s in report.steps]
    assert len(steps) == len(timed.motions) + len(timed.gripper_events)
    i = steps.index(f"{taker} close", steps.index(f"{giver} close") + 1)
    assert steps[i + 1] == f"{giver} open"
    assert [s.message for s in report.steps[i:i + 2]] == ["closed", "open"]
    # the joint state seen when the giver opened: the taker's arm at its grasp at the hand-over
    take = next(s for s in plan.segments if s.kind is SegmentKind.TAKE)
    seen = report.states_at_gripper[[g["step"] for g in report.states_at_gripper].index(i + 1)]
    q = dict(zip(seen["names"], seen["positions"]))
    names = [n for n in plan.joint_names if n.startswith("RARM" if taker == "right" else "LARM")]
    np.testing.assert_allclose([q[n] for n in names],
                               [take.path[-1][plan.joint_names.index(n)] for n in names], atol=0.01)
    assert grippers == {"left": "open", "right": "open"}


@pytest.mark.slow
def test_the_summary_and_the_storyboard_show_the_hand_over(handover_plan, tmp_path):
    cell, plan, timed = handover_plan
    summary = plan_summary(plan)
    peg = summary["parts"]["peg"]
    assert peg["handovers"] == 1 and len(set(peg["arms"])) == 2
    text = format_plan_summary(summary)
    assert f"{peg['arms'][0]} -> {peg['arms'][-1]} arm (1 hand-over(s))" in text
    assert "handover" in next(line for line in text.splitlines() if line.strip().startswith("peg"))
    frames = plan_keyframes(plan, cell.robot)
    hand_over = [f for f in frames if "hand-over" in f.title]
    assert len(hand_over) == 1
    # the frame shows the part up in the air between the hands, not where it last rested
    z = (cell.parts["peg"].mesh.vertices @ hand_over[0].part_poses["peg"][:3, :3].T
         + hand_over[0].part_poses["peg"][:3, 3])[:, 2]
    assert z.min() > cell.config.table.height_m + 0.1
    png = plan_storyboard(cell, plan, tmp_path / "story.png")
    assert png.stat().st_size > 10_000


@pytest.mark.slow
def test_the_closed_loop_looks_after_the_hand_over_and_the_taker_opens_to_its_width(handover_plan):
    """A checkpoint right after the giver's back-off, about the taker's grasp; and before the take (as before every
    approach) the taker's jaws open to the width the take was planned with."""
    from cell.closed_loop import chunks, preshapes

    cell, plan, timed = handover_plan
    take = next(i for i, s in enumerate(plan.segments) if s.kind is SegmentKind.TAKE)
    give = next(i for i, s in enumerate(plan.segments) if s.kind is SegmentKind.GIVE)
    steps = plan_steps(timed)
    trajectory_steps = [i for i, (kind, _) in enumerate(steps) if kind == "trajectory"]
    handover = [c for c in chunks(plan, timed) if c.before == "handover"]
    assert [(c.segment, c.end) for c in handover] == [(take, trajectory_steps[give] + 1)]
    shapes = preshapes(cell, plan, steps, 0, len(steps))
    closing = [k for k, s in enumerate(plan.segments) if s.gripper_after == "close"]
    assert sorted(shapes) == [trajectory_steps[k] for k in closing] and take in closing
    event, width = shapes[trajectory_steps[take]]
    assert event.arm == plan.segments[take].arm.value and width == plan.segments[take].opening_m
    # the taker comes wider than it last let go: its previous open (after its own part's release) was narrower
    last_release = max(k for k, s in enumerate(plan.segments[:take])
                        if s.arm is plan.segments[take].arm and s.gripper_after == "open")
    assert plan.segments[last_release + 1].opening_m < width
