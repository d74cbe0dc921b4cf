"""The upside-down peg (issue 19): planned with a hand-over, re-validated independently and timed; forbidden, it is
infeasible with a reason naming the hand-over; with a regrasp spot the table regrasp (the cheaper) is kept."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from cell.build import Cell
from cell.planning import build_problem, planner_options, time_and_check
from planner.integrated import plan_assembly
from planner.plan import PlanResult, PlanStatus, SegmentKind
from planner.plan_timing import plan_checker, segment_name, time_plan
from planner.robot import Arm
from tests.conftest import ASSETS
from tests.planner.plan_checker import PlanChecker

DEMO = ASSETS / "demo_cell.yaml"
HANDOVER = ASSETS / "demo_cell_handover.yaml"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def planned():
    cell = Cell.load(HANDOVER)
    problem, options = build_problem(cell), planner_options(cell)
    return cell, problem, options, plan_assembly(problem, options)


def test_the_handover_variant_is_the_demo_with_the_peg_upside_down_and_no_regrasp_spot():
    a, b = yaml.safe_load(DEMO.read_text()), yaml.safe_load(HANDOVER.read_text())
    differs = {"cell_id", "parts", "regrasp"}
    assert a.keys() == b.keys()
    assert {k: a[k] for k in a.keys() - differs} == {k: b[k] for k in b.keys() - differs}
    assert b["parts"]["block"] == a["parts"]["block"]
    assert {k: v for k, v in b["parts"]["peg"].items() if k != "initial_pose"} == \
        {k: v for k, v in a["parts"]["peg"].items() if k != "initial_pose"}
    assert b["regrasp"]["positions_xy_m"] == []
    cell = Cell.load(HANDOVER)
    X = cell.initial_poses()["peg"]
    assert X[2, 2] < -0.999                                # the peg's axis points down
    z = (cell.parts["peg"].mesh.vertices @ X[:3, :3].T + X[:3, 3])[:, 2]
    assert abs(z.min() - cell.config.table.height_m) < 1e-6  # resting on its cap


def test_the_upside_down_peg_is_passed_between_the_hands(planned):
    cell, problem, options, plan = planned
    assert plan.status is PlanStatus.SOLVED, plan.reason
    peg = plan.parts["peg"]
    assert peg.handovers == 1 and len(set(peg.arms)) == 2 and peg.arm == peg.arms[-1]
    assert any(p.startswith("handover") for p in peg.placements)
    assert "hand-over" in plan.reason
    kinds = [(s.arm, s.kind) for s in plan.segments]
    take = next(i for i, (_, k) in enumerate(kinds) if k is SegmentKind.TAKE)
    give = next(i for i, (_, k) in enumerate(kinds) if k is SegmentKind.GIVE)
    taker, giver = plan.segments[take].arm, plan.segments[give].arm
    assert taker != giver and give == take + 1
    assert plan.segments[take].gripper_after == "close" and plan.segments[give].gripper_before == "open"
    # the taker approached while the giver held still, holding the part
    assert plan.segments[take - 1].arm == taker and plan.segments[take - 2].arm == giver
    assert plan.segments[take - 2].held and plan.segments[take - 2].part == "peg"


def test_the_hand_over_plan_passes_the_independent_replay(planned):
    cell, problem, options, plan = planned
    report = PlanChecker(cell.robot, cell.world, tuple(cell.part_names), problem.X_AB).check(plan)
    assert report.ok, str(report)
    assert report.handovers == 1 and report.grasps_closed == 3


def test_the_independent_replay_refuses_a_giver_that_opens_before_the_taker_closed(planned):
    cell, problem, options, plan = planned
    bad = PlanResult.from_dict(plan.to_dict())
    take = next(i for i, s in enumerate(bad.segments) if s.kind is SegmentKind.TAKE)
    give = take + 1
    # the giver lets go before the taker has closed: the part is released in the air
    bad.segments[take] = dataclasses.replace(bad.segments[take], gripper_after=None)
    bad.segments[give] = dataclasses.replace(bad.segments[give], gripper_after=None)
    report = PlanChecker(cell.robot, cell.world, tuple(cell.part_names), problem.X_AB).check(bad)
    assert not report.ok and any("neither on the table" in e or "holding nothing" in e for e in report.errors)


def test_the_timed_hand_over_closes_the_taker_before_opening_the_giver_and_is_collision_free(planned):
    cell, problem, options, plan = planned
    timed, report = time_and_check(cell, plan, check=True)
    assert report.ok, [str(v) for v in report.violations[:3]]
    events = [(e.arm, e.command.value) for e in timed.gripper_events]
    take = next(s for s in plan.segments if s.kind is SegmentKind.TAKE)
    giver = next(s for s in plan.segments if s.kind is SegmentKind.GIVE).arm
    i = events.index((take.arm.value, "close"), 2)
    assert events[i + 1] == (giver.value, "open")
    close, opened = timed.gripper_events[i], timed.gripper_events[i + 1]
    assert opened.t_start_s >= close.t_end_s - 1e-9
    # no motion between the two: the part is held by both only while nothing moves
    assert not any(close.t_start_s < m.t_start_s < opened.t_start_s for m in timed.motions)


def test_a_plan_file_round_trips_the_hand_over(planned, tmp_path):
    cell, problem, options, plan = planned
    back = PlanResult.load(plan.save(tmp_path / "plan.json"))
    assert back.parts["peg"].arms == plan.parts["peg"].arms
    assert [s.gripper_before for s in back.segments] == [s.gripper_before for s in plan.segments]
    assert time_plan(back, cell.robot).gripper_events == time_plan(plan, cell.robot).gripper_events
    old = plan.to_dict()
    old["schema_version"] = 1
    for s in old["segments"]:
        s.pop("gripper_before")
    for p in old["parts"].values():
        p.pop("arms"), p.pop("handovers")
    v1 = PlanResult.from_dict(old)
    assert v1.parts["peg"].arms == [] and all(s.gripper_before is None for s in v1.segments)


def test_forbidding_hand_overs_makes_the_upside_down_peg_infeasible_and_says_why(planned):
    cell, problem, options, _ = planned
    plan = plan_assembly(problem, dataclasses.replace(options, handover=False))
    assert plan.status is PlanStatus.INFEASIBLE
    assert "a hand-over between the arms would connect the regrasp graph of" in plan.reason and "peg" in plan.reason
    assert not any(s.kind in (SegmentKind.TAKE, SegmentKind.GIVE) for s in plan.segments)


def test_with_a_regrasp_spot_the_cheaper_table_regrasp_is_kept(planned):
    cell, problem, options, _ = planned
    spots = planner_options(Cell.load(DEMO)).regrasp_positions_xy_m
    plan = plan_assembly(problem, dataclasses.replace(options, regrasp_positions_xy_m=spots))
    assert plan.status is PlanStatus.SOLVED, plan.reason
    peg = plan.parts["peg"]
    assert peg.handovers == 0 and peg.regrasps == 1 and any(p.startswith("int") for p in peg.placements)
    assert {s.arm for s in plan.segments if s.part == "peg"} == {peg.arm}
    assert peg.arm in (Arm.RIGHT, Arm.LEFT)


def test_the_timed_checker_sees_the_part_in_the_giving_hand_while_the_taker_comes(planned):
    cell, problem, options, plan = planned
    checks = plan_checker(plan, cell.robot, cell.world)
    i = next(i for i, s in enumerate(plan.segments) if s.kind is SegmentKind.TAKE)
    seg = plan.segments[i]
    giver = next(s for s in plan.segments if s.kind is SegmentKind.GIVE).arm
    q = np.asarray(seg.path[-1])[cell.robot.arm_indices[seg.arm]].copy()
    check = checks[segment_name(i, seg)]
    assert check(q) is None
    q[4] -= 0.15     # the taker's wrist swings a finger into the part the giver holds up in the air
    assert f"peg@{giver.value}" in (check(q) or "")
