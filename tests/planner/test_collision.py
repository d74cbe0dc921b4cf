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


def _random_configurations(robot, q_init, n, sigma, seed):
    rng = np.random.default_rng(seed)
    Q = np.tile(q_init, (n, 1))
    for arm in Arm:
        idx = robot.arm_indices[arm]
        Q[:, idx] = np.clip(q_init[idx] + rng.normal(0, sigma, (n, 6)), robot.lower[idx], robot.upper[idx])
    return Q


def _held_grasp():
    X_GP = np.eye(4)
    X_GP[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    X_GP[2, 3] = 0.03
    return X_GP


def _resting(x, y):
    X = np.eye(4)
    X[:3, 3] = [x, y, TABLE_HEIGHT_M]
    return X


def test_the_fast_check_equals_the_full_check_with_parts_placed_held_and_moved(robot, world, q_init):
    """in_collision (broad phase, fixed pairs checked once per scene) gives check()'s verdict in every scene state:
    parts resting, held, carried touching or not, task contacts skipped, a clearance, a part moved between checks."""
    ws = world.workspace()
    Q = _random_configurations(robot, q_init, 150, 0.4, 3)
    scenes = [
        lambda: (ws.place_part("block", _resting(0.40, -0.25)), ws.place_part("peg", _resting(0.45, 0.05))),
        lambda: ws.attach_part("block", Arm.RIGHT, _held_grasp()),
        lambda: ws.set_touching(False),
        lambda: ws.set_clearance(0.02),
        lambda: ws.ignore_task_contacts(True),
        lambda: (ws.ignore_task_contacts(False), ws.set_clearance(0.0), ws.set_touching(True)),
        lambda: ws.place_part("block", _resting(0.40, -0.12)),        # back on the table, near the peg
        lambda: ws.place_part("peg", _resting(0.40, -0.12) @ _up(0.022)),   # peg pushed into the block: always hit
        lambda: ws.remove_part("peg"),
        lambda: ws.attach_part("block", Arm.LEFT, _held_grasp()),
    ]
    verdicts = []
    for k, change in enumerate(scenes):
        change()
        fast = [ws.in_collision(q) for q in Q]
        full = [ws.check(q).colliding for q in Q]
        assert fast == full, f"scene {k}: {sum(a != b for a, b in zip(fast, full))} configurations differ"
        verdicts.append(sum(fast))
    assert verdicts[7] == len(Q)                     # the fixed part–part contact decides every configuration
    assert all(0 < v < len(Q) for i, v in enumerate(verdicts) if i != 7), verdicts


def _up(z):
    X = np.eye(4)
    X[2, 3] = z
    return X


def test_the_fast_check_agrees_with_python_fcl_on_parts_placed_and_held(robot, world, q_init):
    """An independent evaluation of the checked pairs: python-fcl geometry from the URDF boxes, the gripper's
    documented sizes and the part meshes, moved by forward kinematics written in the test support (not pinocchio)."""
    import fcl

    from tests.planner.plan_checker import UrdfKinematics, _bvh, _hand

    kin = UrdfKinematics(robot.urdf_path)
    X_LG, hand_boxes = _hand(robot.gripper)
    tip = {arm.value: spec.tip_link for arm, spec in robot.arms.items()}
    meshes = {name: _bvh(mesh) for name, mesh in world.part_meshes.items()}
    t = world.table
    X_WT = _resting((t.x_range_m[0] + t.x_range_m[1]) / 2, (t.y_range_m[0] + t.y_range_m[1]) / 2)
    X_WT[2, 3] = t.height_m - t.thickness_m / 2
    table = (fcl.Box(t.x_range_m[1] - t.x_range_m[0], t.y_range_m[1] - t.y_range_m[0], t.thickness_m), X_WT)
    opening = robot.gripper.max_opening_m

    def body(name, T, placed, held):
        """fcl geometry and world pose of a geometry name at link poses T (one configuration)."""
        if name == "table":
            return table
        if "@" in name:
            part, where = name.split("@")
            if where == "world":
                return meshes[part], placed[part]
            return meshes[part], T[tip[where]] @ X_LG @ held[part]
        for arm in ("right", "left"):
            for box, X_GB, size in hand_boxes(opening):
                if name == f"{arm}_{box}":
                    return fcl.Box(*size), T[tip[arm]] @ X_LG @ X_GB
        link, k = name.rsplit("_", 1)
        X_LB, size = kin.boxes[link][int(k)]
        return fcl.Box(*size), T[link] @ X_LB

    def oracle(ws, Q, placed, held):
        # task contacts (the eroded "~" copies) are left to the scene: parts rest exactly on the table and apart
        pairs = [(a, b) for a, b, _ in ws.active_pairs() if "~" not in a and "~" not in b]
        out = []
        for q in Q:
            T = {k: v[0] for k, v in kin.link_poses(q[None], robot.joint_names).items()}
            hit = False
            for a, b in pairs:
                (ga, Xa), (gb, Xb) = body(a, T, placed, held), body(b, T, placed, held)
                oa = fcl.CollisionObject(ga, fcl.Transform(Xa[:3, :3], Xa[:3, 3]))
                ob = fcl.CollisionObject(gb, fcl.Transform(Xb[:3, :3], Xb[:3, 3]))
                if fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()):
                    hit = True
                    break
            out.append(hit)
        return out

    ws = world.workspace()
    Q = _random_configurations(robot, q_init, 200, 0.4, 5)
    placed = {"block": _resting(0.40, -0.25), "peg": _resting(0.45, 0.05)}
    for name, X in placed.items():
        ws.place_part(name, X)
    assert not ws.contacts_ok().colliding
    fast = [ws.in_collision(q) for q in Q]
    assert fast == oracle(ws, Q, placed, {})
    assert 0.1 < np.mean(fast) < 0.9
    held = {"block": _held_grasp()}
    ws.attach_part("block", Arm.RIGHT, held["block"])
    ws.set_touching(False)              # a carry: the held part's exact mesh meets the table and the peg
    fast = [ws.in_collision(q) for q in Q]
    assert fast == oracle(ws, Q, placed, held)
    assert 0.1 < np.mean(fast) < 0.9


def test_margins_follow_every_clearance_change_and_the_fixed_pairs_with_them(robot, world, q_init):
    """set_clearance writes only the requests that change: after any sequence, the margins and the verdicts are
    those of a workspace given the last clearance directly. The block rests 9 mm from the waist box, so the fixed
    waist–block pair decides every configuration once the margin exceeds 9 mm."""
    from planner.collision import PairKind

    ws = world.workspace()
    X_near_waist = _resting(0.165, 0.0)       # block's back face at x = 0.120 m, the waist box ends at 0.111 m
    ws.place_part("block", X_near_waist)
    robot_pairs = np.array([k is PairKind.ROBOT for k in world.pair_kind])
    Q = _random_configurations(robot, q_init, 60, 0.3, 9)
    all_hit = []
    for clearance, mask in ((0.02, None), (0.005, robot_pairs), (0.0, None), (0.015, robot_pairs), (0.005, None)):
        ws.set_clearance(clearance, only=mask)
        fresh = world.workspace()
        fresh.place_part("block", X_near_waist)
        fresh.set_clearance(clearance, only=mask)
        got = [req.security_margin for req in ws.gdata.collisionRequests]
        want = [clearance if (mask[i] if mask is not None else world.pair_kind[i] is not PairKind.CONTACT) else 0.0
                for i in range(len(world.pair_kind))]
        assert got == want
        fast = [ws.in_collision(q) for q in Q]
        assert fast == [fresh.in_collision(q) for q in Q] == [ws.check(q).colliding for q in Q]
        all_hit.append(all(fast))
    assert all_hit == [True, False, False, True, False]
