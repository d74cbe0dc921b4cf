"""Motion primitives: joint-space planning around obstacles, dense re-check, linear TCP motions, determinism."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from planner.cartesian import LinearOptions, approach_axis, plan_linear_motion
from planner.collision import BoxObstacle, CollisionWorld, TableSpec
from planner.errors import PlannerError
from planner.ik import solve_ik
from planner.motion import (
    MotionOptions,
    MotionStatus,
    _plan_rrtconnect,
    check_path,
    interpolate_path,
    plan_joint_motion,
)
from planner.robot import Arm
from tests.conftest import REPO, TABLE_HEIGHT_M

PILLAR_XY = (0.50, -0.13)


def _ik(robot, q_seed, p_W, arm=Arm.RIGHT):
    X = robot.fk_tcp(arm, q_seed)   # the init pose points the gripper down
    X[:3, 3] = p_W
    res = solve_ik(robot, arm, X, q_seed)
    assert res.success[0], p_W
    return res.q[0]


@pytest.fixture(scope="module")
def pillar_world(robot, demo_parts, q_init):
    X_WO = np.eye(4)
    X_WO[:3, 3] = [*PILLAR_XY, 0.0]
    pillar = BoxObstacle("pillar", (0.05, 0.05, 0.30), X_WO)
    return CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {n: p.mesh for n, p in demo_parts.items()},
                          obstacles=(pillar,), q_rest=q_init)


@pytest.fixture(scope="module")
def carry_pair(robot, q_init):
    """Grasp-like configurations over the table either side of the pillar (TCP 10 cm above the table)."""
    return _ik(robot, q_init, [0.40, -0.25, -0.05]), _ik(robot, q_init, [0.45, 0.0, -0.05])


def test_carry_around_pillar_passes_independent_dense_check(robot, pillar_world, carry_pair):
    qa, qb = carry_pair
    ws = pillar_world.workspace()
    assert check_path(ws, np.stack([qa, qb])) is not None, "the straight segment must hit the pillar"
    res = plan_joint_motion(ws, Arm.RIGHT, qa, qb, MotionOptions(time_limit_s=2.0))
    assert res.ok, res.reason
    assert res.method == "rrtconnect"
    np.testing.assert_allclose(res.path[0], qa)
    np.testing.assert_allclose(res.path[-1], qb)
    # independent re-check: finer than the planner's, no margin, own interpolation
    dense, _, _ = interpolate_path(res.path, 0.005)
    assert np.all(dense >= robot.lower - 1e-12) and np.all(dense <= robot.upper + 1e-12)
    fresh = pillar_world.workspace()
    assert not any(fresh.in_collision(q) for q in dense)
    # only the right arm moved
    others = np.setdiff1d(np.arange(robot.nq), robot.arm_indices[Arm.RIGHT])
    assert np.all(res.path[:, others] == qa[others])


def test_free_transit_uses_the_straight_segment(world, carry_pair):
    qa, qb = carry_pair
    res = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb)
    assert res.ok and res.method == "straight" and len(res.path) == 2
    # no tree grown: the endpoints, the margin and the line's dense states only (a work bound, not a timing)
    assert res.ompl_seed is None and res.validity_calls < 200


def test_invalid_start_and_goal_name_the_colliding_pair(robot, pillar_world, carry_pair, q_init):
    qa, _ = carry_pair
    ws = pillar_world.workspace()
    q_hit = _ik(robot, q_init, [PILLAR_XY[0], PILLAR_XY[1], -0.05])   # gripper inside the pillar
    res = plan_joint_motion(ws, Arm.RIGHT, q_hit, qa)
    assert res.status is MotionStatus.INVALID_START and not res.ok
    assert any("pillar" in pair for pair in res.pairs) and "pillar" in res.reason
    res = plan_joint_motion(ws, Arm.RIGHT, qa, q_hit)
    assert res.status is MotionStatus.INVALID_GOAL and "pillar" in res.reason


def test_other_joints_must_not_change(robot, world, carry_pair):
    qa, qb = carry_pair
    qb = robot.with_arm_q(Arm.LEFT, qb, robot.arm_q(Arm.LEFT, qb) + 0.1)
    with pytest.raises(PlannerError, match="LARM_JOINT"):
        plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb)


def test_unsolvable_in_time_returns_timeout_within_the_limit(pillar_world, carry_pair):
    # not a topologically impossible problem (see the closing note): a detour that needs ~10^4 checks at this
    # resolution, against a budget of a few hundred
    qa, qb = carry_pair
    res = plan_joint_motion(pillar_world.workspace(), Arm.RIGHT, qa, qb, MotionOptions(time_limit_s=1e-6))
    assert res.status is MotionStatus.TIMEOUT and res.path.shape[0] == 0, (res.status, res.reason)
    limit = 0.003
    t0 = time.perf_counter()
    res = plan_joint_motion(pillar_world.workspace(), Arm.RIGHT, qa, qb,
                            MotionOptions(time_limit_s=limit, resolution=0.0005))
    elapsed = time.perf_counter() - t0
    # how far RRTConnect gets in the budget (nothing, a near approach, or with a lucky draw the goal) depends on the
    # machine's speed and on the OMPL draws of earlier tests; the limit bounds the search either way
    assert res.ok or (res.status in (MotionStatus.TIMEOUT, MotionStatus.APPROXIMATE) and res.path.shape[0] == 0)
    assert elapsed < limit + 0.5     # setup, one extension and teardown add a little on a loaded 2-core machine


def test_an_approximate_solution_found_at_the_time_limit_is_reported_as_approximate(robot, pillar_world, carry_pair):
    """Regression: RRTConnect's nearest approach, kept when the time ran out, was reported as a timeout."""
    qa, qb = carry_pair
    # at this resolution the detour needs ~3·10^4 validity checks (~0.7 s unloaded); 0.02 s gets ~10^3
    options = MotionOptions(time_limit_s=0.02, resolution=0.0002)
    calls = [0]
    status, path, reason = _plan_rrtconnect(pillar_world.workspace(), robot, Arm.RIGHT, qa, qb, 0.015, options,
                                            time.perf_counter(), calls)
    assert status is MotionStatus.APPROXIMATE and path is None, (status, reason)
    assert "near the goal" in reason and "0.020 s" in reason and calls[0] > 0


def test_linear_approach_tracks_the_line_within_1mm(robot, world, carry_pair):
    qa, _ = carry_pair
    ws = world.workspace()
    X0 = robot.fk_tcp(Arm.RIGHT, qa)
    d = 0.06 * approach_axis(X0)
    res = plan_linear_motion(robot, ws, Arm.RIGHT, qa, d, LinearOptions(step_m=0.005))
    assert res.ok, res.reason
    assert len(res.path) >= 13   # 6 cm at ≤ 5 mm steps
    steps = []
    for q in res.path:
        X = robot.fk_tcp(Arm.RIGHT, q)
        r = X[:3, 3] - X0[:3, 3]
        s = np.dot(r, d) / np.dot(d, d)
        assert np.linalg.norm(r - s * d) < 1e-3 and -1e-6 <= s <= 1 + 1e-6
        assert np.linalg.norm(X[:3, :3] - X0[:3, :3]) < 2e-3   # orientation held
        steps.append(s)
    assert np.all(np.diff(steps) * 0.06 <= 0.005 + 1e-6)
    np.testing.assert_allclose(robot.fk_tcp(Arm.RIGHT, res.path[-1])[:3, 3], X0[:3, 3] + d, atol=1e-4)
    assert check_path(ws, res.path, 0.01) is None


def test_a_step_whose_joints_move_fast_is_split_not_rejected(robot, world, carry_pair):
    """Joints that move more than the per-step bound over 5 mm are tracked in halved steps; with no halving
    allowed the same line is refused as a possible branch flip."""
    qa, _ = carry_pair
    d = 0.03 * approach_axis(robot.fk_tcp(Arm.RIGHT, qa))
    tight = 0.004   # rad: a 5 mm TCP step of this arm moves some joint by more than this
    refused = plan_linear_motion(robot, world.workspace(), Arm.RIGHT, qa, d,
                                 LinearOptions(max_joint_step_rad=tight, max_bisections=0))
    assert refused.status is MotionStatus.JOINT_JUMP and "branch flip" in refused.reason
    split = plan_linear_motion(robot, world.workspace(), Arm.RIGHT, qa, d,
                               LinearOptions(max_joint_step_rad=tight, max_bisections=3))
    assert split.ok, split.reason
    assert len(split.path) > 7                                   # more configurations than 5 mm steps
    assert np.abs(np.diff(robot.arm_q(Arm.RIGHT, split.path), axis=0)).max() <= tight + 1e-12


def test_held_part_is_checked_against_the_table(robot, world, carry_pair, demo_parts):
    qa, _ = carry_pair
    ws = world.workspace()
    X_GP = np.eye(4)
    X_GP[2, 3] = 0.02   # the peg hangs 2 cm beyond the TCP along the approach axis (down)
    ws.attach_part("peg", Arm.RIGHT, X_GP)
    assert not ws.in_collision(qa)
    # the TCP starts 10 cm above the table; 12 cm down drives the peg (45 mm tall, 2 cm out) into the table
    res = plan_linear_motion(robot, ws, Arm.RIGHT, qa, np.array([0.0, 0.0, -0.12]))
    assert res.status is MotionStatus.COLLISION
    assert any(("peg" in a or "peg" in b) and "table" in (a + b) for a, b in res.pairs), res.reason
    empty = world.workspace()   # without the part, 6 cm down leaves the fingertips 4 cm above the table
    free = plan_linear_motion(robot, empty, Arm.RIGHT, qa, np.array([0.0, 0.0, -0.06]))
    assert free.ok, free.reason


@pytest.mark.slow
def test_same_seed_same_path_in_fresh_processes():
    script = textwrap.dedent(f"""
        import hashlib, numpy as np, sys
        sys.path.insert(0, {str(REPO)!r})
        from tests.conftest import *
        from planner.collision import BoxObstacle, CollisionWorld, TableSpec
        from planner.ik import solve_ik
        from planner.motion import MotionOptions, plan_joint_motion
        from planner.robot import Arm
        robot = RobotModel(URDF, GripperSpec())
        q0 = robot.q_from_named({{k: np.deg2rad(v) for k, v in INIT_POSE_DEG.items()}})
        X = np.eye(4); X[:3, 3] = [{PILLAR_XY[0]}, {PILLAR_XY[1]}, 0.0]
        world = CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {{}}, (BoxObstacle("pillar", (0.05, 0.05, 0.3), X),),
                               q_rest=q0)
        def ik(p):
            T = robot.fk_tcp(Arm.RIGHT, q0); T[:3, 3] = p
            return solve_ik(robot, Arm.RIGHT, T, q0).q[0]
        qa, qb = ik([0.40, -0.25, -0.05]), ik([0.45, 0.0, -0.05])
        h = hashlib.sha1()
        for _ in range(2):
            r = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb,
                                  MotionOptions(seed=int(sys.argv[1]), time_limit_s=5.0))
            assert r.ok, r.reason
            h.update(r.path.tobytes())
        print(h.hexdigest())
    """)
    out = [subprocess.run([sys.executable, "-c", script, seed], capture_output=True, text=True, timeout=60,
                          check=True).stdout.strip() for seed in ("3", "3")]
    assert out[0] == out[1]
    assert len(out[0]) == 40


def test_motion_clearance_inflates_only_the_robot_pairs_of_the_moving_arm(robot, world):
    """Per pair, by geometry name: a robot pair gets the margin when one side is the arm's link, gripper box or a
    part in its hand; every other pair keeps none. Twice per workspace and for a second workspace (the pair mask
    is worked out once per world and arm)."""
    from planner.collision import PairKind
    from planner.motion import set_motion_clearance

    prefix = {Arm.RIGHT: ("RARM_", "right_", "@right"), Arm.LEFT: ("LARM_", "left_", "@left")}
    for ws in (world.workspace(), world.workspace()):
        for arm in (Arm.RIGHT, Arm.LEFT, Arm.RIGHT):
            set_motion_clearance(ws, arm, 0.02)
            got = [req.security_margin for req in ws.gdata.collisionRequests]
            want = []
            for (a, b), kind in zip(world._pair_geoms, world.pair_kind):
                names = (world.geoms[a].name, world.geoms[b].name)
                mine = any(n.startswith(prefix[arm][:2]) or prefix[arm][2] in n for n in names)
                want.append(0.02 if kind is PairKind.ROBOT and mine else 0.0)
            assert got == want and ws.clearance_m == 0.02
            assert 0 < sum(m > 0 for m in got) < len(got)
