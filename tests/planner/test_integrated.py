"""Integrated planner (issue 4): demo plans re-validated by an independent checker, base fallback, infeasible and
timeout cases, determinism across processes, reuse of cached grasps and of the planner session, bad input."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import logging
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import yaml

from cell.build import Cell
from cell.info import grasp_settings
from cell.planning import build_problem, planner_options
from planner.cache import GraspCache, cached_grasps
from planner.integrated import AssemblyProblem, PlannerSession, plan_assembly
from planner.placements import stable_placements
from planner.plan import PlanResult, PlanStatus, SegmentKind
from tests.conftest import ASSETS, REPO
from tests.planner.plan_checker import PlanChecker

DEMO = ASSETS / "demo_cell.yaml"
PEG_FIRST = ASSETS / "demo_cell_peg_first.yaml"


@pytest.fixture(scope="module")
def demo():
    """The demo cell planned once for the module: (cell, problem, options, session, plan, wall time)."""
    cell = Cell.load(DEMO)
    problem, options = build_problem(cell), planner_options(cell)
    session = PlannerSession()
    t = time.perf_counter()
    plan = plan_assembly(problem, options, session)
    return cell, problem, options, session, plan, time.perf_counter() - t


def _checker(cell, problem) -> PlanChecker:
    return PlanChecker(cell.robot, cell.world, tuple(cell.part_names), problem.X_AB)


def _expected_base_goal(cell, plan: PlanResult, options) -> np.ndarray:
    """The base's goal from first principles: its stable placement put on the table at the assembly position."""
    placement = stable_placements(cell.parts[plan.base], ratio=options.stability_ratio)[plan.base_placement_id]
    X_WT = np.eye(4)
    X_WT[:3, 3] = (*options.assembly_xy_m, cell.config.table.height_m)
    return X_WT @ placement.X_TP


def _paths_digest(plan: PlanResult) -> str:
    h = hashlib.sha256()
    for s in plan.segments:
        h.update(s.kind.value.encode() + s.arm.value.encode() + np.round(s.path, 12).tobytes())
    return h.hexdigest()


# -- the demo ---------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_demo_solved_with_a_regrasp_and_independent_check_passes(demo):
    cell, problem, options, _, plan, _ = demo
    assert plan.status is PlanStatus.SOLVED, plan.reason
    # at least one part passes through an intermediate placement on the table
    regrasped = {k: p for k, p in plan.parts.items() if p.regrasps >= 1}
    assert regrasped, {k: p.to_dict() for k, p in plan.parts.items()}
    assert any(pl.startswith("int") for p in regrasped.values() for pl in p.placements)
    assert {p.arm for p in plan.parts.values()} <= set(options.arms)
    report = _checker(cell, problem).check(plan)
    assert report.ok, str(report)
    assert report.grasps_closed == sum(len(p.grasp_ids) for p in plan.parts.values())
    assert report.max_joint_step_rad <= 0.01 + 1e-12 and report.max_tcp_step_m <= 0.005
    # final poses: the base at its goal, the other part assembled on it, both to 1e-6 m
    other = next(n for n in cell.part_names if n != plan.base)
    X_WA = _expected_base_goal(cell, plan, options)
    np.testing.assert_allclose(report.final_poses[plan.base], X_WA, atol=1e-6)
    X_rel = problem.X_AB if plan.base == cell.part_names[0] else np.linalg.inv(problem.X_AB)
    np.testing.assert_allclose(report.final_poses[other], X_WA @ X_rel, atol=1e-6)
    # the insertion is the paper's: a linear motion down from the retracted pose, then open
    insert = [s for s in plan.segments if s.kind is SegmentKind.INSERT]
    assert len(insert) == 1 and insert[0].part == other and insert[0].gripper_after == "open"


def test_plan_survives_json_round_trip_and_still_checks(demo):
    cell, problem, _, _, plan, _ = demo
    again = PlanResult.from_dict(plan.to_dict())
    assert _paths_digest(again) == _paths_digest(plan)
    assert _checker(cell, problem).check(again).ok


@pytest.mark.slow
def test_checker_rejects_corrupted_plans(demo):
    """The checker is only worth something if it fails: collision, a jump, a missing close, a bad close."""
    cell, problem, _, _, plan, _ = demo
    checker = _checker(cell, problem)
    robot = cell.robot

    bad = copy.deepcopy(plan)   # carry through the table: pitch the shoulder down mid-way
    i = next(k for k, s in enumerate(bad.segments) if s.kind is SegmentKind.CARRY)
    seg = bad.segments[i]
    mid = seg.path[0].copy()
    mid[robot.arm_indices[seg.arm][1]] += 0.9
    seg.path = np.vstack([seg.path[:1], mid[None], seg.path[-1:]])
    assert any("collision" in e for e in checker.check(bad).errors)

    bad = copy.deepcopy(plan)   # a segment that does not start where the last one ended
    bad.segments[3].path = bad.segments[3].path + 1e-3
    assert any("away from where the last one ended" in e for e in checker.check(bad).errors)

    bad = copy.deepcopy(plan)   # the hand never closes: the "held" part would not move with it
    j = next(k for k, s in enumerate(bad.segments) if s.gripper_after == "close")
    bad.segments[j].gripper_after = None
    errors = checker.check(bad).errors
    assert any("replay holds []" in e for e in errors)

    bad = copy.deepcopy(plan)   # closing after the retract, 6 cm away from the part
    k = next(k for k, s in enumerate(bad.segments) if s.kind is SegmentKind.RETRACT)
    bad.segments[k].gripper_after = "close"
    assert any("between the pads" in e for e in checker.check(bad).errors)

    wrong = _checker(cell, problem)   # a relative pose 1 mm off: the final pose check must fail
    wrong.X_AB = problem.X_AB.copy()
    wrong.X_AB[0, 3] += 1e-3
    assert any("assembled" in e for e in wrong.check(plan).errors)


# -- the other base ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_peg_first_variant_falls_back_to_the_block_as_base(demo):
    cell = Cell.load(PEG_FIRST)
    assert cell.part_names == ["peg", "block"]
    problem, options = build_problem(cell), planner_options(cell)
    np.testing.assert_allclose(problem.X_AB, np.linalg.inv(demo[1].X_AB), atol=1e-12)
    plan = plan_assembly(problem, options)
    assert plan.status is PlanStatus.SOLVED, plan.reason
    assert plan.base == "block"
    peg_base = [t for t in plan.trace if t.base == "peg"]
    assert any(t.outcome == "rejected" and t.reason for t in peg_base)
    # the accepted peg-base candidates failed in the regrasp search, and the trace says why
    failed = [t for t in peg_base if t.outcome == "failed"]
    assert failed and all(t.reason for t in failed)
    assert any("disconnected" in t.reason and "intermediate placements" in t.reason for t in failed)
    assert not any(t.outcome == "solved" for t in peg_base)
    assert _checker(cell, problem).check(plan).ok


def test_peg_first_variant_is_in_sync_with_the_demo():
    """Same keys and values as the demo except the documented differences."""
    a, b = yaml.safe_load(DEMO.read_text()), yaml.safe_load(PEG_FIRST.read_text())
    differs = {"cell_id", "parts", "assembly", "regrasp"}
    assert a.keys() == b.keys()
    assert {k: a[k] for k in a.keys() - differs} == {k: b[k] for k in b.keys() - differs}
    assert list(b["parts"]) == list(reversed(a["parts"]))
    assert b["parts"]["block"] == a["parts"]["block"]
    assert {k: v for k, v in b["parts"]["peg"].items() if k != "initial_pose"} == \
        {k: v for k, v in a["parts"]["peg"].items() if k != "initial_pose"}
    assert b["regrasp"]["yaw_count"] == a["regrasp"]["yaw_count"]
    assert {k: v for k, v in b["assembly"].items() if k not in ("relative_pose", "teach_file")} == \
        {k: v for k, v in a["assembly"].items() if k not in ("relative_pose", "teach_file")}


# -- infeasible, timeout ----------------------------------------------------------------------------------------
def test_part_out_of_reach_is_infeasible_within_the_time_limit(demo):
    cell, problem, options, session, _, _ = demo
    far = problem.initial_poses["peg"].copy()
    far[:2, 3] = (0.85, 0.55)
    options = dataclasses.replace(options, time_limit_s=10.0)
    t = time.perf_counter()
    plan = plan_assembly(dataclasses.replace(problem, initial_poses={**problem.initial_poses, "peg": far}),
                         options, session)
    elapsed = time.perf_counter() - t
    assert plan.status is PlanStatus.INFEASIBLE, plan.reason
    assert elapsed < options.time_limit_s
    # decided before any motion (issue 12): the part, the pose, both arms and the counts are named
    assert plan.reason.startswith("peg: at its start pose no grasp is reachable by either arm"), plan.reason
    assert "beyond the" in plan.reason and "/442 grasps" in plan.reason
    assert plan.blocker["part"] == "peg" and set(plan.blocker["arms"]) == {"right", "left"}
    assert not plan.segments and not plan.stats.get("motion_queries")


def test_tiny_time_limit_times_out_with_a_reason(demo):
    _, problem, options, session, _, _ = demo
    t = time.perf_counter()
    plan = plan_assembly(problem, dataclasses.replace(options, time_limit_s=1e-3), session)
    assert plan.status is PlanStatus.TIMEOUT
    assert "time limit" in plan.reason
    assert time.perf_counter() - t < 1.0   # the assembly level comes from the session; the search stops at once


# -- determinism, caches ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_same_seed_gives_the_same_plan_in_fresh_processes():
    script = textwrap.dedent(f"""
        import hashlib, sys
        import numpy as np
        sys.path.insert(0, {str(REPO)!r})
        from cell.build import Cell
        from cell.planning import plan_cell
        plan = plan_cell(Cell.load({str(DEMO)!r}))
        h = hashlib.sha256()
        for s in plan.segments:
            h.update(s.kind.value.encode() + s.arm.value.encode() + np.round(s.path, 12).tobytes())
        print(plan.status.value, plan.base, len(plan.segments), h.hexdigest())
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, cwd=REPO) for _ in range(2)]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=60)
        assert p.returncode == 0, err
        outs.append(out.strip().splitlines()[-1])
    assert outs[0].startswith("solved")
    assert outs[0] == outs[1]


@pytest.mark.slow
def test_moved_part_replans_from_cached_grasps_and_session_faster(tmp_path, caplog):
    cell = Cell.load(DEMO)
    cache = GraspCache(tmp_path)

    def problem_with(poses) -> AssemblyProblem:
        grasps = {n: cached_grasps(p, cell.gripper, grasp_settings(cell), cache=cache) for n, p in cell.parts.items()}
        return AssemblyProblem(cell.robot, cell.world, cell.parts, grasps, cell.relative_pose(), poses,
                               cell.q_rest, cell.config.table.height_m)

    options, session = planner_options(cell), PlannerSession()
    with caplog.at_level(logging.INFO, logger="planner.cache"):
        first = plan_assembly(problem_with(cell.initial_poses()), options, session)
        assert first.status is PlanStatus.SOLVED, first.reason
        assert sum("grasp cache miss" in r.message for r in caplog.records) == 2
        caplog.clear()
        moved = cell.initial_poses()
        yaw = np.deg2rad(15.0)
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        moved["block"][:3, :3] = R @ moved["block"][:3, :3]
        moved["block"][:2, 3] += (0.03, -0.02)
        problem = problem_with(moved)
        second = plan_assembly(problem, options, session)
    assert sum("grasp cache hit" in r.message for r in caplog.records) == 2
    assert not any("grasp cache miss" in r.message for r in caplog.records)
    assert second.status is PlanStatus.SOLVED, second.reason
    assert session.hits["assembly_level"] >= 1         # the assembly level does not depend on initial poses
    assert second.timings_s["assembly_level"] < 0.05
    # only the block's start is new: the peg is planned against the same base pose as before (not the reached
    # pose's 1e-9 m noise), so none of its layers is tested again
    assert second.stats["accessible_cache_misses"] <= 2, second.stats
    assert PlanChecker(cell.robot, cell.world, tuple(cell.part_names), problem.X_AB).check(second).ok


# -- invalid input ----------------------------------------------------------------------------------------------
def test_invalid_input_is_reported_not_raised(demo):
    _, problem, options, session, _, _ = demo
    nan = problem.initial_poses["block"].copy()
    nan[0, 3] = np.nan
    plan = plan_assembly(dataclasses.replace(problem, initial_poses={**problem.initial_poses, "block": nan}),
                         options, session)
    assert plan.status is PlanStatus.INVALID_INPUT and "block" in plan.reason and "finite" in plan.reason

    plan = plan_assembly(dataclasses.replace(problem, grasps={"block": problem.grasps["block"]}), options, session)
    assert plan.status is PlanStatus.INVALID_INPUT and "grasps" in plan.reason and "peg" in plan.reason

    empty = dataclasses.replace(problem.grasps["peg"], **{f.name: getattr(problem.grasps["peg"], f.name)[:0]
                                                          for f in dataclasses.fields(problem.grasps["peg"])})
    plan = plan_assembly(dataclasses.replace(problem, grasps={**problem.grasps, "peg": empty}), options, session)
    # a part with no grasp at all (e.g. wider than the stroke) makes the plan infeasible, naming the part (issue 12)
    assert plan.status is PlanStatus.INFEASIBLE and plan.reason.startswith("peg: no grasp fits the gripper")

    X_AB = problem.X_AB.copy()
    X_AB[2, 3] = 0.0   # the peg sunk into the block
    plan = plan_assembly(dataclasses.replace(problem, X_AB=X_AB), options, session)
    assert plan.status is PlanStatus.INVALID_INPUT and "interpenetrate" in plan.reason


def test_a_bad_grasp_found_in_the_search_is_an_invalid_input_result_not_an_exception(demo):
    """Regression: a grasp whose X_PG is no rigid transform raised InvalidPose out of plan_assembly."""
    _, problem, options, session, _, _ = demo
    g = problem.grasps["block"]
    X_PG = g.X_PG.copy()
    X_PG[:, :3, :3] *= 1.01
    bad = dataclasses.replace(g, X_PG=X_PG)
    plan = plan_assembly(dataclasses.replace(problem, grasps={**problem.grasps, "block": bad}), options, session)
    assert plan.status is PlanStatus.INVALID_INPUT
    assert plan.reason == "grasp of part 'block' has a rotation block that is not a rotation matrix"


@pytest.mark.slow
def test_a_path_through_an_intermediate_placement_without_regrasp_re_picks_the_part(demo):
    """start(h) -> int(h) -> goal(h): the part is placed at the intermediate spot and picked again with the same
    hold, so it ends at the goal and the hand ends empty (the path a failed direct carry leaves)."""
    from planner.integrated import _Planner
    from planner.realize import grasp_of
    from planner.regrasp import LayerKind, RegraspGraph, RemoveEdge, RemoveNode
    from planner.robot import Arm

    cell, problem, options, session, _, _ = demo
    planner = _Planner(problem, options, session)
    candidate = planner._assembly_level().accepted[0]
    part, others = candidate.base, {candidate.other: problem.initial_poses[candidate.other]}
    arm = Arm.RIGHT
    X_start = problem.initial_poses[part]
    start = planner._layer("start", LayerKind.START, part, X_start, planner._accessible(
        part, X_start, problem.grasps[part], others, planner._grasp_keys[part]), arm)
    goal = planner._goal_layers(candidate, base=True)[arm]
    layers = planner._intermediate_layers(part, arm, others, start, goal, True,
                                          planner._intermediate_poses(part, arm)[:16])
    graph = RegraspGraph(part, arm, cell.robot.arm_indices[arm], start, goal, layers, problem.q_start)
    for h in start.hold_ids:                        # the direct carries "failed"
        graph.remove(RemoveEdge(("start", int(h)), ("goal", int(h))))
    for layer in layers:                            # and no regrasp: only transfers are left
        graph.remove(RemoveNode((layer.key, -1)))
    path = graph.shortest_path()
    assert path is not None and len(path) == 3 and graph.layers[path[1][0]].kind is LayerKind.INTERMEDIATE
    assert path[0][1] == path[2][1]
    segments, part_plan, X_final = planner._realize(part, arm, graph, path, others, problem.q_start, False)
    assert part_plan.grasp_ids == [int(grasp_of(path[0][1]))] * 2   # the same grasp, picked twice
    assert [s.gripper_after for s in segments if s.gripper_after] == ["close", "open", "close", "open"]
    np.testing.assert_allclose(X_final, goal.X_WP, atol=1e-6)
    for a, b in zip(segments, segments[1:]):
        np.testing.assert_allclose(a.path[-1], b.path[0], atol=1e-9)



def test_hold_ids_say_which_way_round_the_hand_holds_each_grasp(demo):
    """Each layer's hold id (2·grasp + turned, from the IK's hand turn) must give the TCP pose the arm really has
    at the layer's configuration: X_WP @ X_PG(hold) = FK, the turned grasp's closing axis y_G reversed."""
    from planner.integrated import _Planner
    from planner.realize import PathRealizer, is_turned
    from planner.regrasp import LayerKind

    cell, problem, options, session, _, _ = demo
    planner = _Planner(problem, options, session)
    candidate = planner._assembly_level().accepted[0]
    layers = [(candidate.base, arm, layer) for arm, layer in planner._goal_layers(candidate, base=True).items()]
    layers += [(candidate.other, arm, layer) for arm, layer in planner._goal_layers(candidate, base=False).items()]
    for part in cell.part_names:
        X = problem.initial_poses[part]
        others = {k: v for k, v in problem.initial_poses.items() if k != part}
        acc = planner._accessible(part, X, problem.grasps[part], others, planner._grasp_keys[part])
        layers += [(part, arm, planner._layer("start", LayerKind.START, part, X, acc, arm)) for arm in options.arms]
    turns = []
    for part, arm, layer in layers:
        for hold, q in zip(layer.hold_ids, layer.q):
            X_WG = cell.robot.fk_tcp(arm, q)
            np.testing.assert_allclose(layer.X_WP @ PathRealizer.X_PG(problem.grasps[part], hold), X_WG, atol=2e-3)
            turns.append(bool(is_turned(hold)))
    assert len(turns) > 50 and any(turns) and not all(turns)   # both hand turns occur on the demo


def test_session_caches_are_keyed_by_content_not_object_identity(demo):
    """A cell loaded again (new robot and world objects, same content) reuses the session's tester and assembly
    level; a changed world (another obstacle) does not."""
    from planner.collision import BoxObstacle, CollisionWorld
    from planner.integrated import _Planner

    cell, problem, options, session, _, _ = demo
    again = build_problem(Cell.load(DEMO))
    assert again.world is not problem.world and again.robot is not problem.robot
    first, second = _Planner(problem, options, session), _Planner(again, options, session)
    assert second.world_key == first.world_key and second.access is first.access
    hits = session.hits["assembly_level"]
    second._assembly_level()
    assert session.hits["assembly_level"] == hits + 1
    X = np.eye(4)
    X[:3, 3] = (0.3, 0.4, 0.0)
    w = problem.world
    other = CollisionWorld(w.robot, w.table, w.part_meshes, obstacles=(BoxObstacle("box", (0.05, 0.05, 0.05), X),),
                           contact_tolerance_m=w.contact_tolerance_m, q_rest=problem.q_start)
    third = _Planner(dataclasses.replace(problem, world=other), options, session)
    assert third.world_key != first.world_key and third.access is not first.access
