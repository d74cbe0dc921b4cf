"""Issue 12 regressions: the timed path follows the checked one, carries keep the clearance, J0/J1 vs the column."""

from __future__ import annotations

import numpy as np
import pytest

from planner.plan import MotionSegment, PlanResult, PlanStatus, SegmentKind
from planner.plan_timing import TimingCaps, time_plan
from planner.problem import PlannerOptions
from planner.realize import MotionFailed, PathRealizer
from planner.robot import Arm
from tests.conftest import TABLE_HEIGHT_M
from tests.planner.plan_checker import UrdfKinematics
from tests.planner.test_collision import hand_down, solve


def _polyline_distance(W: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Distance (rad, Euclidean) of each row of Q to the piecewise-linear path through W."""
    best = np.full(len(Q), np.inf)
    for a, b in zip(W[:-1], W[1:]):
        d = b - a
        t = np.clip(((Q - a) @ d) / (d @ d), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(Q - (a + t[:, None] * d), axis=1))
    return best


def test_timed_free_motion_stays_on_its_checked_polyline(robot, q_init):
    """Three waypoints with a sharp corner (as RRTConnect + shortcutting give): the old spline cut the corner by
    ~0.3 rad; the timed samples must stay within 0.02 rad of the collision-checked polyline."""
    idx = robot.arm_indices[Arm.RIGHT]
    q1, q2 = q_init.copy(), q_init.copy()
    q1[idx[:3]] += [0.8, -0.6, 0.5]
    q2[idx[:3]] += [1.1, 0.3, -0.2]
    path = np.stack([q_init, q1, q2])
    seg = MotionSegment(Arm.RIGHT, SegmentKind.TRANSIT, path, None, False, opening_m=0.085)
    plan = PlanResult(PlanStatus.SOLVED, joint_names=robot.joint_names, segments=[seg], q_start=q_init)
    timed = time_plan(plan, robot, TimingCaps())
    traj = timed.motions[0].trajectory
    deviation = _polyline_distance(path[:, idx], traj.q).max()
    assert deviation <= 0.02, f"timed trajectory strays {deviation:.3f} rad from the checked path"
    np.testing.assert_allclose(traj.q[-1], q2[idx], atol=1e-9)


def test_a_segment_whose_timed_trajectory_collides_is_a_failed_motion(robot, world, q_init):
    """Inside the search, a motion whose timed samples collide raises MotionFailed (re-plan, other grasp), naming
    what to remove from the graph, instead of ending in a 'solved' plan that fails the check."""
    ws = world.workspace()
    realizer = PathRealizer(robot, ws, PlannerOptions(), lambda: None, lambda r: r)
    q_down = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, TABLE_HEIGHT_M - 0.01), q_init)
    assert ws.in_collision(q_down), "test setup: the hand must be in the table"
    seg = MotionSegment(Arm.RIGHT, SegmentKind.TRANSIT, np.stack([q_init, q_down, q_init]), None, False,
                        opening_m=0.085)
    segments: list = []
    with pytest.raises(MotionFailed) as info:
        realizer.add(segments, seg, ("a", "b"), "transit")
    assert info.value.remove == ("a", "b") and "collides" in info.value.reason and "table" in info.value.reason
    assert segments == []


def _held_peg_just_into_the_block(robot, world, q_init, depth_m: float):
    """Workspace with the peg in the right hand and the block 0.5 mm into the peg's stem from below."""
    ws = world.workspace()
    q = solve(robot, Arm.RIGHT, hand_down(0.45, -0.2, 0.05), q_init)    # hand 20 cm above the table
    X_WG = robot.fk_tcp(Arm.RIGHT, q)
    X_WP = np.eye(4)
    X_WP[:3, 3] = X_WG[:3, 3] + [0.0, 0.0, -0.10]      # peg 10 cm below the fingers, upright
    X_GP = np.linalg.inv(X_WG) @ X_WP
    X_WB = np.eye(4)
    X_WB[:3, 3] = X_WP[:3, 3] + [0.03, 0.0, -0.05 + depth_m]   # block top 0.5 mm above the stem's bottom
    ws.place_part("block", X_WB)
    ws.attach_part("peg", Arm.RIGHT, X_GP)
    return ws, q


def test_held_part_grazing_the_other_part_collides_outside_touching_motions(robot, world, q_init):
    ws, q = _held_peg_just_into_the_block(robot, world, q_init, 0.0005)
    ws.set_touching(True)             # an insertion or a set-down may touch within the contact tolerance
    assert not ws.in_collision(q), ws.check(q)
    ws.set_touching(False)            # a carry keeps the full clearance
    assert ws.in_collision(q)
    pairs = {tuple(sorted(p)) for p in ws.check(q).pairs}
    assert ("block@world", "peg@right") in pairs, pairs


def test_carry_segments_are_checked_without_the_contact_tolerance():
    assert {k for k in SegmentKind if k.touching} == {SegmentKind.LIFT, SegmentKind.DESCEND, SegmentKind.INSERT}


def test_j0_j1_against_the_waist_column_are_checked(robot, world):
    """Where the URDF's J1 box overlaps the waist column box (computed here with python-fcl on the URDF's own
    boxes and FK), the world must report a collision; the always-overlapping chest mount pairs are not kept."""
    import fcl

    kin = UrdfKinematics(robot.urdf_path)
    column_X, column_size = kin.boxes["WAIST"][1]
    rng = np.random.default_rng(3)
    Q = rng.uniform(robot.lower, robot.upper, (600, robot.nq))
    T = kin.link_poses(Q, robot.joint_names)
    ws = world.workspace()
    overlapping = 0
    for arm in ("RARM", "LARM"):
        X_L, size = kin.boxes[f"{arm}_JOINT1_Link"][0]
        for k in range(len(Q)):
            A = T[f"{arm}_JOINT1_Link"][k] @ X_L
            B = T["WAIST"][k] @ column_X
            hit = fcl.collide(fcl.CollisionObject(fcl.Box(*size), fcl.Transform(A[:3, :3], A[:3, 3])),
                              fcl.CollisionObject(fcl.Box(*column_size), fcl.Transform(B[:3, :3], B[:3, 3])),
                              fcl.CollisionRequest(), fcl.CollisionResult())
            if hit:
                overlapping += 1
                pairs = {tuple(sorted(p)) for p in ws.check(Q[k]).pairs}
                assert tuple(sorted(("WAIST_1", f"{arm}_JOINT1_Link_0"))) in pairs, \
                    f"{arm} J1 inside the waist column at sample {k} is not detected"
    assert overlapping >= 10, "test setup: some samples must put J1 into the column"
    names = {g.gid: g.name for g in world.geoms}
    pairs = {(names[a], names[b]) for a, b in world._pair_geoms}
    assert ("WAIST_1", "RARM_JOINT1_Link_0") in pairs and ("WAIST_1", "LARM_JOINT0_Link_0") in pairs
    assert not any("CHEST_JOINT0_Link_0" in p and "JOINT1_Link" in "".join(p) for p in pairs)



def test_a_part_with_no_stable_placement_is_just_not_a_base(world):
    """A thin pin stable on no face (d/h < 0.1 everywhere): no candidates with it as the base, no error."""
    import trimesh

    from planner.assembly import AssemblySettings, phase_one
    from planner.parts import PartModel
    from planner.placements import PlacementError, stable_placements

    pin = PartModel.from_mesh("peg", trimesh.creation.cylinder(radius=0.0035, height=0.08, sections=64)
                              .apply_translation((0, 0, 0.04)))
    with pytest.raises(PlacementError):
        stable_placements(pin, ratio=0.1)
    block = PartModel.from_mesh("block", world.part_meshes["block"])
    X_BA = np.eye(4)
    X_BA[2, 3] = -0.2          # any pose: with no placement there is nothing to test
    assert phase_one(pin, block, X_BA, world, AssemblySettings()) == []


@pytest.mark.slow
@pytest.mark.parametrize("opening", ["grasp_width", "full_stroke"])
def test_demo_solves_and_passes_the_timed_check_in_both_hand_opening_modes(tmp_path, opening):
    import yaml

    from cell.build import Cell
    from cell.planning import plan_cell, time_and_check, timing_caps
    from tests.conftest import ASSETS
    from tests.planner.plan_checker import PlanChecker

    raw = yaml.safe_load((ASSETS / "demo_cell.yaml").read_text())
    raw["robot"]["urdf"] = str(ASSETS / raw["robot"]["urdf"])
    for part in raw["parts"].values():
        part["mesh"] = str(ASSETS / part["mesh"])
    raw.pop("perception")
    raw["assembly"]["teach_file"] = None
    raw["gripper"]["opening"] = opening
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(raw))
    cell = Cell.load(path)
    plan = plan_cell(cell)
    assert plan.solved, plan.reason
    hand = {SegmentKind.APPROACH, SegmentKind.RETRACT}
    widths = [s.opening_m for s in plan.segments if s.kind in hand]
    if opening == "full_stroke":
        assert widths and all(w == cell.gripper.max_opening_m for w in widths)
    else:
        assert widths and all(w < cell.gripper.max_opening_m for w in widths)
    timed, _ = time_and_check(cell, plan)
    caps = timing_caps(cell)
    report = PlanChecker(cell.robot, cell.world, tuple(cell.part_names), cell.relative_pose()).check_timed(
        plan, timed, caps.velocity_rad_s, caps.acceleration_rad_s2, caps.control_rate_hz)
    assert report.ok, str(report)


@pytest.mark.slow
def test_no_candidate_names_the_decisive_assembly_level_reason_with_counts():
    """Assembly position out of reach: every base goal has no grasp. The reason must say that, with counts per
    base, not the last trace entry."""
    import dataclasses

    from cell.build import Cell
    from cell.planning import build_problem, planner_options
    from planner.integrated import plan_assembly
    from tests.conftest import ASSETS

    cell = Cell.load(ASSETS / "demo_cell.yaml")
    options = dataclasses.replace(planner_options(cell), assembly_xy_m=(0.84, 0.58))
    plan = plan_assembly(build_problem(cell), options)
    assert plan.status is PlanStatus.INFEASIBLE
    assert plan.reason.startswith("no assembly candidate passed: block as the base: "), plan.reason
    assert "no grasp at base goal x" in plan.reason and "peg as the base" in plan.reason
    assert "last failure" not in plan.reason
    assert plan.blocker["test"] in {"no_grasp_at_base_goal", "collides_with_table", "unstable"}
    assert plan.segments == [] and plan.stats.get("motion_queries", 0) == 0
