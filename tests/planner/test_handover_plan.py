"""The upside-down peg (issue 19): planned with a hand-over, re-validated independently and timed; forbidden, it is
infeasible with a reason naming the hand-over; with regrasp spots the cheaper of a table regrasp and a hand-over
by the graph's cost is chosen."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
import yaml

from cell.build import Cell
from cell.planning import build_problem, planner_options, time_and_check
from planner.integrated import plan_assembly
from planner.plan import PlanResult, PlanStatus, SegmentKind
from planner.plan_timing import plan_checker, segment_name, time_plan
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


def _cost_by_hand(plan: PlanResult, part: str, idx: dict, q_rest: np.ndarray, handover_cost: float) -> float:
    """The part's path cost on the regrasp graph, re-derived from the plan's motions with the graph's edge rules:
    the pick (rest to the first pre-grasp), per held stretch the joint distance from grasping to letting go + 0.5,
    5 per table regrasp, and per hand-over its cost plus both arms' joint distances from rest to the hand-over."""
    dist = lambda arm, a, b: float(np.linalg.norm(np.asarray(a)[idx[arm]] - np.asarray(b)[idx[arm]]))  # noqa: E731
    segs = [s for s in plan.segments if s.part == part]
    cost = dist(segs[0].arm, segs[0].path[-1], q_rest)          # source -> start: rest to the pre-grasp
    grasped, given = {}, {}
    for s in segs:
        end = s.path[-1]
        if s.kind in (SegmentKind.APPROACH, SegmentKind.TAKE):
            if s.kind is SegmentKind.TAKE:
                giver = next(a for a in given)
                cost += handover_cost + dist(s.arm, end, q_rest) + dist(giver, given.pop(giver), q_rest)
            grasped[s.arm] = end
        elif s.kind in (SegmentKind.DESCEND, SegmentKind.INSERT):
            cost += dist(s.arm, end, grasped[s.arm]) + 0.5
            cost += 5.0 if "int" in s.label else 0.0              # set down on the table to regrasp
        elif s.kind is SegmentKind.CARRY and "give" in s.label:   # carried into the hand-over
            cost += dist(s.arm, end, grasped[s.arm]) + 0.5
            given[s.arm] = end
    return cost


def _trace_costs(plan: PlanResult, part: str) -> list[float]:
    return [float(x) for t in plan.trace if t.part == part for x in re.findall(r"cost (\d+\.\d+)", t.reason)]


def test_when_both_solve_the_cheaper_by_the_graph_cost_is_chosen(planned):
    """With the demo's regrasp spots the upside-down peg can be set on its side or passed between the hands: the
    default hand-over cost (8) makes the table regrasp cheaper, a free hand-over (0) makes the hand-over cheaper."""
    cell, problem, options, _ = planned
    spots = planner_options(Cell.load(DEMO)).regrasp_positions_xy_m
    idx, q_rest = cell.robot.arm_indices, problem.q_start
    table = plan_assembly(problem, dataclasses.replace(options, regrasp_positions_xy_m=spots))
    free = plan_assembly(problem, dataclasses.replace(options, regrasp_positions_xy_m=spots, handover_cost=0.0))
    assert table.status is PlanStatus.SOLVED and free.status is PlanStatus.SOLVED, (table.reason, free.reason)
    peg_t, peg_h = table.parts["peg"], free.parts["peg"]
    assert peg_t.handovers == 0 and any(p.startswith("int") for p in peg_t.placements)   # the table regrasp
    assert {s.arm for s in table.segments if s.part == "peg"} == {peg_t.arm}
    assert peg_h.handovers == 1 and len(set(peg_h.arms)) == 2                             # the hand-over
    # the costs, by hand from the motions
    c_table = _cost_by_hand(table, "peg", idx, q_rest, 8.0)
    c_hand0 = _cost_by_hand(free, "peg", idx, q_rest, 0.0)
    c_hand8 = c_hand0 + 8.0                   # the same hand-over path at the default cost
    assert c_hand0 < c_table < c_hand8        # so the choice flips between the two runs
    # the search saw the same numbers: the one-arm path, then the hand-over it compared against
    t_costs, h_costs = _trace_costs(table, "peg"), _trace_costs(free, "peg")
    assert t_costs[0] == pytest.approx(c_table, abs=0.02) and t_costs[-1] == pytest.approx(c_hand8, abs=0.02)
    assert h_costs[0] == pytest.approx(c_table, abs=0.02) and h_costs[-1] == pytest.approx(c_hand0, abs=0.02)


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
