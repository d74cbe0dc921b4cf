"""Collision answers on constructed cases: hand in table, arm into arm, held part into table, free poses."""

from __future__ import annotations

import numpy as np
import pytest

from planner.collision import BoxObstacle, CollisionWorld, TableSpec
from planner.errors import PlannerError
from planner.ik import BatchIK
from planner.robot import Arm

from tests.conftest import TABLE_HEIGHT_M


def hand_down(x, y, z):
    X = np.eye(4)
    X[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # approach along -z_W, like the init pose
    X[:3, 3] = [x, y, z]
    return X


def solve(robot, arm, X, q_init):
    res = BatchIK(robot, arm).solve(X, q_base=q_init)
    assert res.success[0], "test setup: the pose must be reachable"
    return res.q[0]


def test_init_pose_is_free(world, q_init):
    ws = world.workspace()
    assert not ws.in_collision(q_init)
    assert not ws.check(q_init).colliding


def test_hand_pushed_into_table_names_the_table(robot, world, q_init):
    ws = world.workspace()
    q = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, TABLE_HEIGHT_M - 0.005), q_init)
    report = ws.check(q)
    assert ws.in_collision(q)
    assert any("table" in pair for pair in report.pairs)
    assert any(a.startswith("right_finger") or b.startswith("right_finger") for a, b in report.pairs)


def test_hand_just_above_table_is_free_but_not_with_clearance(robot, world, q_init):
    ws = world.workspace()
    # fingertips end pad_length/2 below the TCP: keep them 5 mm above the table
    z = TABLE_HEIGHT_M + robot.gripper.pad_length_m / 2 + 0.005
    q = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, z), q_init)
    assert not ws.in_collision(q)
    ws.set_clearance(0.01)
    assert ws.in_collision(q)


def test_arm_into_the_other_arm(robot, world, q_init):
    ws = world.workspace()
    q = solve(robot, Arm.RIGHT, hand_down(0.33, 0.17, -0.05), q_init)  # right hand onto the left hand
    report = ws.check(q)
    assert report.colliding
    assert any(("right" in a or "RARM" in a) and ("left" in b or "LARM" in b) or
               ("left" in a or "LARM" in a) and ("right" in b or "RARM" in b) for a, b in report.pairs)


def test_held_part_into_table(robot, world, q_init):
    ws = world.workspace()
    q = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, TABLE_HEIGHT_M + 0.04), q_init)
    assert not ws.in_collision(q)
    # TCP 40 mm above the table; the held block's bottom face 45 mm beyond the TCP is 5 mm into the table
    X_GP = np.eye(4)
    X_GP[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # part upright in the world while the hand points down
    X_GP[2, 3] = 0.045                        # part origin (its bottom face) 45 mm beyond the TCP
    ws.attach_part("block", Arm.RIGHT, X_GP)
    report = ws.check(q)
    assert ("table", "block@right~table") in report.pairs or ("block@right~table", "table") in report.pairs
    ws.remove_part("block")
    assert not ws.in_collision(q)


def test_part_resting_on_table_and_peg_in_pocket_are_not_collisions(world, q_init):
    ws = world.workspace()
    X_WA = np.eye(4)
    X_WA[:3, 3] = [0.45, 0.0, TABLE_HEIGHT_M]
    X_AB = np.eye(4)
    X_AB[2, 3] = 0.025
    ws.place_part("block", X_WA)
    ws.place_part("peg", X_WA @ X_AB)
    assert not ws.check(q_init).colliding
    # pushed 3 mm deeper than assembled, the peg's cap penetrates the block: a collision
    X_AB[2, 3] = 0.022
    ws.place_part("peg", X_WA @ X_AB)
    assert ("block@world~contact", "peg@world~contact") in ws.check(q_init).pairs


def test_gripper_around_a_part_on_the_table(robot, world, q_init):
    """An open hand around the block is free; closing the fingers into it is a collision until attached."""
    ws = world.workspace()
    X_WA = np.eye(4)
    X_WA[:3, 3] = [0.40, -0.2, TABLE_HEIGHT_M]
    ws.place_part("block", X_WA)
    X = hand_down(0.40, -0.2, TABLE_HEIGHT_M + 0.035)  # fingers across the 70 mm width (y)
    q = solve(robot, Arm.RIGHT, X, q_init)
    ws.set_opening(Arm.RIGHT, 0.085)
    assert not ws.in_collision(q), ws.check(q)
    ws.set_opening(Arm.RIGHT, 0.060)
    assert ws.in_collision(q)
    X_GP = np.linalg.inv(robot.fk_tcp(Arm.RIGHT, q)) @ X_WA
    ws.attach_part("block", Arm.RIGHT, X_GP)
    assert not ws.in_collision(q)


def test_static_obstacle(robot, demo_parts, q_init):
    pillar = BoxObstacle("pillar", (0.05, 0.05, 0.4), np.eye(4))
    pillar.X_WO[:3, 3] = [0.40, -0.2, 0.05]
    world = CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {n: p.mesh for n, p in demo_parts.items()},
                           obstacles=(pillar,), q_rest=q_init)
    q = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, -0.05), q_init)
    assert any("pillar" in p for pair in world.workspace().check(q).pairs for p in pair)


def test_broad_phase_agrees_with_all_pairs(robot, world, q_init):
    ws = world.workspace()
    X_WA = np.eye(4)
    X_WA[:3, 3] = [0.40, -0.25, TABLE_HEIGHT_M]
    ws.place_part("block", X_WA)
    rng = np.random.default_rng(0)
    Q = np.tile(q_init, (300, 1))
    for arm in Arm:
        idx = robot.arm_indices[arm]
        Q[:, idx] = np.clip(q_init[idx] + rng.normal(0, 0.4, (300, 6)), robot.lower[idx], robot.upper[idx])
    fast = [ws.in_collision(q) for q in Q]
    full = [ws.check(q).colliding for q in Q]
    assert fast == full
    assert 0 < sum(fast) < len(fast)


def test_bad_poses_are_typed_errors(world):
    ws = world.workspace()
    with pytest.raises(PlannerError, match="finite 4x4"):
        ws.place_part("block", np.full((4, 4), np.nan))
    with pytest.raises(PlannerError, match="not a rotation"):
        ws.place_part("block", np.diag([2.0, 1, 1, 1]))
    with pytest.raises(PlannerError, match="unknown part"):
        ws.place_part("gear", np.eye(4))
    with pytest.raises(PlannerError, match="clearance"):
        ws.set_clearance(-1)


def test_a_mesh_far_beyond_any_cell_is_refused_before_coal_fits_it(capfd):
    """coal's OBB fit of such a mesh overflows and prints "eigen: too many iterations" on fd 2 (once per node)."""
    import trimesh

    from planner.collision import convex_hull, mesh_to_bvh
    from planner.errors import PlannerError

    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.vertices = box.vertices * 1e200
    for build in (mesh_to_bvh, convex_hull):
        with pytest.raises(PlannerError, match="beyond"):
            build(box)
    assert capfd.readouterr().err == ""
    mesh_to_bvh(trimesh.creation.box((2.0, 2.0, 2.0)))            # an ordinary mesh still builds
