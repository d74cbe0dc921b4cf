"""Accessible grasps (eqs. 11–14): every kept grasp re-checked independently; known-empty cases; phase 2 lines."""

from __future__ import annotations

import fcl
import numpy as np
import pytest

from planner.accessible import AccessSettings, GraspAccessibility
from planner.assembly import AssemblySettings, Reason, plan_assembly_level
from planner.errors import PlannerError
from planner.grasps import GraspSet, plan_grasps
from planner.ik import HALF_TURN_Z
from planner.robot import Arm
from tests.conftest import TABLE_HEIGHT_M


def _pose(x: float, y: float, z: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = (x, y, z)
    return X


@pytest.fixture(scope="module")
def grasps(robot, demo_parts):
    return {name: plan_grasps(part, robot.gripper) for name, part in demo_parts.items()}


@pytest.fixture(scope="module")
def access(robot, world, q_init):
    return GraspAccessibility(robot, world, q_init)


@pytest.fixture(scope="module")
def block_on_table(access, grasps):
    X_WA = _pose(0.45, 0.0, TABLE_HEIGHT_M)   # block frame = centre of its bottom face
    return access.accessible("block", X_WA, grasps["block"], others={})


def _reached(robot, arm, q, X_WG_target) -> bool:
    X = robot.fk_tcp(arm, q)
    err = min(np.abs(X - X_WG_target).max(), np.abs(X - X_WG_target @ HALF_TURN_Z).max())
    return err < 1e-3


def test_block_on_table_is_graspable_by_both_arms(block_on_table, robot, grasps):
    acc = block_on_table
    assert len(acc.ids(Arm.RIGHT)) > 10 and len(acc.ids(Arm.LEFT)) > 10
    row = {int(g): i for i, g in enumerate(grasps["block"].ids)}
    for gid, arm, q in zip(acc.grasp_ids, acc.arms, acc.q):
        assert robot.within_limits(q)
        assert _reached(robot, arm, q, acc.X_WP @ grasps["block"].X_PG[row[int(gid)]])
    counts = acc.summary()
    assert counts["input"] == len(grasps["block"])
    assert counts["input"] - sum(v for k, v in counts["removed"].items() if k.startswith("gripper")) >= counts[
        "accessible"]["any"]


def test_kept_grippers_clear_the_table_checked_with_fcl(block_on_table, robot, grasps):
    acc = block_on_table
    table = fcl.CollisionObject(fcl.Box(2.0, 2.0, 0.1), fcl.Transform(np.eye(3), [0.5, 0.0, TABLE_HEIGHT_M - 0.05]))
    row = {int(g): i for i, g in enumerate(grasps["block"].ids)}
    for gid in acc.ids():
        i = row[int(gid)]
        X_WG = acc.X_WP @ grasps["block"].X_PG[i]
        assert X_WG[2, 2] < 0.5   # nothing approaches from below the table
        opening = min(grasps["block"].widths[i] + robot.gripper.open_margin_m, robot.gripper.max_opening_m)
        for _, X_GB, size in robot.gripper.boxes(opening):
            X = X_WG @ X_GB
            box = fcl.CollisionObject(fcl.Box(*size), fcl.Transform(X[:3, :3], X[:3, 3]))
            assert not fcl.collide(box, table, fcl.CollisionRequest(), fcl.CollisionResult())


def test_kept_configurations_are_collision_free_holding_the_part(block_on_table, world, robot, grasps):
    acc = block_on_table
    assert len(acc) > 0
    ws = world.workspace()
    row = {int(g): i for i, g in enumerate(grasps["block"].ids)}
    for gid, arm, q, flipped in zip(acc.grasp_ids, acc.arms, acc.q, acc.flipped):
        X_GP = np.linalg.inv(grasps["block"].X_PG[row[int(gid)]])
        ws.attach_part("block", arm, HALF_TURN_Z @ X_GP if flipped else X_GP)
        ws.set_opening(arm, grasps["block"].widths[row[int(gid)]])
        assert not ws.check(q).colliding


def test_pre_grasp_pose_is_backed_off_along_the_approach_axis(block_on_table, robot, grasps):
    acc = block_on_table
    assert len(acc) > 0 and acc.q_approach is not None
    for gid, arm, q, q_app in zip(acc.grasp_ids, acc.arms, acc.q, acc.q_approach):
        X, X_app = robot.fk_tcp(arm, q), robot.fk_tcp(arm, q_app)
        assert X_app[:3, 3] == pytest.approx(X[:3, 3] - 0.06 * X[:3, 2], abs=1e-3)


def test_out_of_reach_pose_has_no_accessible_grasp(access, grasps):
    acc = access.accessible("block", _pose(1.4, 0.0, TABLE_HEIGHT_M), grasps["block"], others={})
    assert len(acc) == 0
    offered = acc.n_input - acc.removed["gripper_table"] - acc.removed["gripper_parts"]
    assert acc.removed["right_ik"] == acc.removed["left_ik"] == offered > 0


def test_stem_grasps_are_blocked_by_the_block_at_the_assembled_pose(robot, world, demo_parts, grasps, q_init):
    g = grasps["peg"]
    stem = np.flatnonzero((g.p0[:, 2] < 0.024) & (g.p1[:, 2] < 0.024))   # both contacts on the 25 mm stem
    assert len(stem) > 0
    stem_only = GraspSet(ids=g.ids[stem], X_PG=g.X_PG[stem], p0=g.p0[stem], p1=g.p1[stem], widths=g.widths[stem],
                         scores=g.scores[stem])
    X_AB = _pose(0, 0, 0.025)
    result = plan_assembly_level(demo_parts, X_AB, robot, world, {"block": grasps["block"], "peg": stem_only},
                                 AssemblySettings(q_rest=q_init))
    upright = next(c for c in result.candidates if c.base == "block" and c.X_WA[2, 2] > 0.999)
    # the stem sits inside the pocket: every finger on it meets the block
    assert upright.reason is Reason.NO_GRASP_ASSEMBLED
    removed = upright.assembled.removed
    assert removed["gripper_table"] + removed["gripper_parts"] == len(stem_only)


@pytest.mark.slow
def test_insertion_paths_follow_the_straight_line(robot, world, demo_parts, grasps, q_init):
    result = plan_assembly_level(demo_parts, _pose(0, 0, 0.025), robot, world, grasps, AssemblySettings(q_rest=q_init))
    c = next(c for c in result.accepted if c.base == "block")
    ins = c.insertion
    steps = ins.q_path.shape[1]
    row = {int(gid): i for i, gid in enumerate(grasps["peg"].ids)}
    for gid, arm, path in zip(ins.grasp_ids, ins.arms, ins.q_path):
        X_PG = grasps["peg"].X_PG[row[int(gid)]]
        for k, f in enumerate(np.linspace(0, 1, steps)):
            X_WP = c.X_WB_retracted.copy()
            X_WP[2, 3] += f * (c.X_WB[2, 3] - c.X_WB_retracted[2, 3])
            assert _reached(robot, arm, path[k], X_WP @ X_PG)
        assert np.abs(np.diff(robot.arm_q(arm, path), axis=0)).max() <= AccessSettings().max_joint_step_rad


def test_bad_access_input_is_a_typed_error(robot, world, access, grasps, q_init):
    with pytest.raises(PlannerError, match="finite 4x4"):
        access.accessible("block", np.full((4, 4), np.nan), grasps["block"], others={})
    with pytest.raises(PlannerError, match="unknown part"):
        access.accessible("peg", _pose(0.45, 0, TABLE_HEIGHT_M), grasps["peg"], others={"gear": np.eye(4)})
    with pytest.raises(PlannerError, match="q_rest"):
        GraspAccessibility(robot, world, q_init[:3])
