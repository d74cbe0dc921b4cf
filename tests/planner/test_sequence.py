"""N-part sequences (issue 20): assembly by disassembly on the three- and four-part meshes, the lazy search over
orders with rollback and shared steps, and the three-part demo planned, timed and checked independently."""

from __future__ import annotations

import copy
import dataclasses
import math
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cell.build import Cell
from cell.planning import build_sequence_problem, planner_options, time_and_check
from planner.assembly import AssemblyError
from planner.disassembly import (
    Disassembly,
    SequenceSettings,
    assembly_sequences,
    expected_regrasps,
)
from planner.plan import PlanResult, PlanStatus, SegmentKind
from planner.sequence import StepOutcome, plan_sequence, search_orders
from tests.conftest import ASSETS
from tests.planner.plan_checker import PlanChecker

DEMO3 = ASSETS / "demo_cell_3parts.yaml"
DEMO4 = ASSETS / "demo_cell_4parts.yaml"


@pytest.fixture(scope="module")
def cell3():
    return Cell.load(DEMO3)


@pytest.fixture(scope="module")
def cell4():
    return Cell.load(DEMO4)


def _level(cell, **kw):
    return assembly_sequences(cell.parts, cell.assembled_poses(), cell.world,
                              SequenceSettings(assembly_xy_m=tuple(cell.config.assembly.position_xy_m)), **kw)


# -- disassembly geometry --------------------------------------------------------------------------------------
def test_removal_directions_of_the_plate_spacer_pin_stack(cell3):
    """By construction: from the whole stack only the pin leaves (up) and the plate (down, away from both);
    the spacer is caught between the pin's head and the plate; without the pin it slides off up or sideways."""
    dis = Disassembly(cell3.parts, cell3.assembled_poses(), cell3.world)
    full = frozenset(cell3.parts)

    def as_set(dirs):
        return {tuple(np.round(d, 6)) for d in dirs}

    assert as_set(dis.free_directions("pin", full)) == {(0.0, 0.0, 1.0)}
    assert as_set(dis.free_directions("plate", full)) == {(0.0, 0.0, -1.0)}
    assert dis.free_directions("spacer", full) == []
    assert "hits pin" in dis.sweep("spacer", full, np.array([0.0, 0.0, 1.0]))
    assert "hits plate" in dis.sweep("spacer", full, np.array([0.0, 0.0, -1.0]))
    two = frozenset({"plate", "spacer"})
    assert as_set(dis.free_directions("spacer", two)) == {(1.0, 0, 0), (-1.0, 0, 0), (0, 1.0, 0), (0, -1.0, 0),
                                                          (0, 0, 1.0)}
    # the pin in the plate alone: the shaft, eroded by the 1 mm contact tolerance, is caught sideways by the
    # hole's wall after the 2 mm clearance plus that 1 mm (sampled at 1 mm: the first step beyond 3 mm is 4 mm)
    assert dis.tol == pytest.approx(1e-3)
    why = dis.sweep("pin", frozenset({"plate", "pin"}), np.array([1.0, 0.0, 0.0]))
    assert why is not None and why in ("hits plate after 3 mm", "hits plate after 4 mm"), why


def test_contact_normals_are_sampled_for_a_tilted_part(cell3):
    """A part whose frame is turned 30 deg about z: its axes are turned, and the contact normal (the plate's top,
    +z) is sampled too; the spacer still leaves straight up."""
    poses = cell3.assembled_poses()
    parts = {n: cell3.parts[n] for n in ("plate", "spacer")}
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    X[:3, 3] = poses["spacer"][:3, 3]
    dis = Disassembly(parts, {"plate": np.eye(4), "spacer": X}, cell3.world)
    dirs = dis.candidate_directions("spacer", frozenset(parts))
    assert any(np.allclose(d, [math.cos(math.radians(30)), math.sin(math.radians(30)), 0], atol=1e-9) for d in dirs)
    assert any(np.allclose(d, [0, 0, 1], atol=1e-9) for d in dirs)
    assert dis.sweep("spacer", frozenset(parts), np.array([0, 0, 1.0])) is None


def test_three_part_orders_with_reasons(cell3):
    level = _level(cell3, initial_poses=cell3.initial_poses())
    best = level.candidates[0]
    assert best.order == ("plate", "spacer", "pin") and best.base == "plate"
    assert [s.part for s in best.steps] == ["spacer", "pin"] and best.steps[1].into == ("plate", "spacer")
    # the order the head forbids is rejected, naming the part in the way
    bad = [r for r in level.rejected if r.order == ("plate", "pin", "spacer") and r.placement_id == best.placement_id]
    assert len(bad) == 1 and "spacer cannot be inserted" in bad[0].reason and "hits pin" in bad[0].reason
    # a plate lying on its side leaves the pin and spacer without support; upside down, the pin's head is in the
    # table
    reasons = " | ".join(r.reason for r in level.rejected if r.base == "plate")
    assert "pin has no horizontal support" in reasons and "pin intersects table" in reasons
    # every executable order puts the spacer before the pin
    for c in level.candidates:
        assert c.order.index("spacer") < c.order.index("pin") or c.base == "pin", c.order


def test_unstable_subassembly_is_rejected_with_the_overhang(cell3):
    """The spacer moved 60 mm along x: its COM lies 15 mm beyond the plate's edge (45 mm), by hand."""
    parts = {n: cell3.parts[n] for n in ("plate", "spacer")}
    X = np.eye(4)
    X[:3, 3] = (0.060, 0.0, 0.035)
    level = assembly_sequences(parts, {"plate": np.eye(4), "spacer": X}, cell3.world)
    plate_up = [r for r in level.rejected if r.base == "plate" and r.placement_id == 0]
    assert len(plate_up) == 1 and "spacer's COM is 15.0 mm outside its support polygon" in plate_up[0].reason
    assert all(c.base != "plate" or c.placement_id != 0 for c in level.candidates)


def test_interpenetrating_assembled_poses_are_refused(cell3):
    poses = cell3.assembled_poses()
    poses["spacer"] = poses["spacer"].copy()
    poses["spacer"][2, 3] -= 0.005
    with pytest.raises(AssemblyError, match="'plate' and 'spacer' interpenetrate"):
        Disassembly(cell3.parts, poses, cell3.world)
    with pytest.raises(AssemblyError, match="no assembled pose for part"):
        Disassembly(cell3.parts, {"plate": np.eye(4)}, cell3.world)


def test_expected_regrasps_by_hand():
    s = SequenceSettings()
    up = np.eye(4)
    side = np.eye(4)
    side[:3, :3] = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    flipped = np.eye(4)
    flipped[:3, :3] = Rotation.from_euler("y", 180, degrees=True).as_matrix()
    yawed = np.eye(4)
    yawed[:3, :3] = Rotation.from_euler("z", 120, degrees=True).as_matrix()
    assert expected_regrasps(up, yawed, s) == 0
    assert expected_regrasps(side, up, s) == 1
    assert expected_regrasps(up, flipped, s) == 2


def test_ranking_prefers_fewer_regrasps_then_the_heavier_base(cell3):
    level = _level(cell3, initial_poses=cell3.initial_poses())
    keys = [c.key for c in level.candidates]
    assert keys == sorted(keys)
    by_base = {c.base: c for c in level.candidates}
    # everything starts upright: the plate as base needs nothing turned, the pin as base (on its head) turns all
    assert by_base["plate"].expected_regrasps == 0 and by_base["pin"].expected_regrasps == 6
    # with the regrasp estimate off (no initial poses), the heavier plate still comes first
    plain = _level(cell3)
    assert plain.candidates[0].base == "plate"
    assert cell3.parts["plate"].mass_kg > cell3.parts["pin"].mass_kg


@pytest.mark.slow
def test_four_part_orders(cell4):
    level = _level(cell4, initial_poses=cell4.initial_poses())
    orders = {c.order for c in level.candidates if c.base == "bar"}
    assert orders == {("bar", "peg", "spacer", "pin"), ("bar", "spacer", "peg", "pin"),
                      ("bar", "spacer", "pin", "peg")}


# -- the lazy search over orders ------------------------------------------------------------------------------
def test_orders_are_tried_lazily_with_rollback_and_shared_steps(cell4):
    """A step planner that fails one step: the orders needing it fall back to the next, the failure is planned
    once and shared, solved steps are reused, and the search stops at the first order that works."""
    level = _level(cell4, initial_poses=cell4.initial_poses())
    bar = [c for c in level.candidates if c.base == "bar"]
    calls = []

    def plan_step(cand, k):
        step = cand.steps[k]
        calls.append((step.part, step.into))
        if step.part == "pin" and "peg" in step.into:      # the pin cannot go in once the peg stands there
            return StepOutcome(False, "no accessible grasp at the goal")
        return StepOutcome(True, "", PlanResult(PlanStatus.SOLVED))

    found = search_orders(bar, plan_step, time.perf_counter() + 60)
    assert found.solved is not None and found.solved.order == ("bar", "spacer", "pin", "peg")
    outcomes = [(tuple(t["order"]), t["outcome"]) for t in found.tried]
    assert outcomes[-1] == (("bar", "spacer", "pin", "peg"), "solved")
    failed = [t for t in found.tried if t["outcome"] == "failed"]
    assert failed and all("insert pin into" in t["reason"] and "no accessible grasp" in t["reason"] for t in failed)
    # each distinct step planned once: (placed set, part) keys, whatever order placed the set
    keys = [(p, frozenset(into)) for p, into in calls]
    assert len(keys) == len(set(keys)) == found.steps_planned
    assert len(found.plans) == 3


def test_search_gives_up_at_the_deadline(cell3):
    level = _level(cell3)
    found = search_orders(level.candidates, lambda c, k: StepOutcome(False, "x"), time.perf_counter() - 1)
    assert found.timed_out and found.solved is None and found.tried == []


# -- the three-part demo end to end ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demo3(cell3):
    problem = build_sequence_problem(cell3)
    plan = plan_sequence(problem, planner_options(cell3))
    return cell3, problem, plan


def _checker(cell) -> PlanChecker:
    return PlanChecker(cell.robot, cell.world, tuple(cell.part_names), None, assembled_poses=cell.assembled_poses())


@pytest.mark.slow
def test_three_part_demo_plans_times_and_passes_the_independent_check(demo3):
    cell, _, plan = demo3
    assert plan.status is PlanStatus.SOLVED, plan.reason
    assert plan.sequence["order"] == ["plate", "spacer", "pin"]
    assert set(plan.parts) == {"plate", "spacer", "pin"}
    inserts = [s.part for s in plan.segments if s.kind is SegmentKind.INSERT]
    assert inserts == ["spacer", "pin"]
    # the base moves in the first step only: after the spacer's insertion only the pin is grasped or carried
    first_insert = next(i for i, s in enumerate(plan.segments) if s.kind is SegmentKind.INSERT)
    later = plan.segments[first_insert + 1:]
    assert {s.part for s in later if s.held or s.gripper_after == "close"} == {"pin"}
    # the report names the rejected order and its reason
    assert any(r["order"] == ["plate", "pin", "spacer"] and "hits pin" in r["reason"]
               for r in plan.sequence["rejected"])
    _, report = time_and_check(cell, plan, check=True)
    assert report.ok, [str(v) for v in report.violations[:3]]
    check = _checker(cell).check(plan, timed=True)
    assert check.ok, str(check)
    assert check.grasps_closed == 3 + sum(p.regrasps for p in plan.parts.values())
    assert check.timed_samples_checked == sum(len(m["t"]) for m in plan.timed["motions"])
    # every part at its assembled pose relative to the plate, the plate at the assembly position on the table
    X_W1 = check.final_poses["plate"]
    assert np.allclose(X_W1[:2, 3], cell.config.assembly.position_xy_m, atol=1e-6)
    assert abs(X_W1[2, 3] - cell.config.table.height_m) < 1e-6
    for name, X_1P in cell.assembled_poses().items():
        np.testing.assert_allclose(check.final_poses[name], X_W1 @ X_1P, atol=1e-6)


@pytest.mark.slow
def test_three_part_plan_round_trips_and_the_checker_catches_a_wrong_assembly(demo3):
    cell, _, plan = demo3
    again = PlanResult.from_dict(plan.to_dict())
    assert again.sequence == plan.sequence
    assert _checker(cell).check(again).ok
    wrong = _checker(cell)      # the pin's assembled pose 1 mm off: the release and the final check must fail
    wrong.assembled["pin"] = wrong.assembled["pin"].copy()
    wrong.assembled["pin"][0, 3] += 1e-3
    errors = " ".join(wrong.check(plan).errors)
    assert "pin released at a pose that is neither on the table" in errors
    bad = copy.deepcopy(plan)   # drop the pin's last segments: the pin never arrives
    cut = max(i for i, s in enumerate(bad.segments) if s.part == "pin" and s.kind is SegmentKind.CARRY)
    bad.segments = bad.segments[:cut]
    assert not _checker(cell).check(bad).ok


def test_two_part_files_and_bad_n_part_input(cell3):
    problem = build_sequence_problem(cell3)
    problem.assembled_poses = {**problem.assembled_poses, "plate": np.diag([1.0, 1, 1, 1]) + 0.1}
    plan = plan_sequence(problem, planner_options(cell3))
    assert plan.status is PlanStatus.INVALID_INPUT and "must be the identity" in plan.reason
    problem = build_sequence_problem(cell3)
    problem.grasps = {k: v for k, v in problem.grasps.items() if k != "pin"}
    plan = plan_sequence(problem, planner_options(cell3))
    assert plan.status is PlanStatus.INVALID_INPUT and "grasps missing for part(s) ['pin']" in plan.reason


@pytest.mark.slow
def test_tiny_time_limit_times_out_with_a_reason(cell3):
    options = dataclasses.replace(planner_options(cell3), time_limit_s=0.2)
    t = time.perf_counter()
    plan = plan_sequence(build_sequence_problem(cell3), options)
    assert plan.status is PlanStatus.TIMEOUT and "time limit 0.2 s reached" in plan.reason
    assert time.perf_counter() - t < 30
    assert plan.sequence["rejected"], "the sequence level's rejections are reported even on a timeout"
