"""The per-arm roadmap: answers checked in the scene as it is now (parts too), deterministic, plain arrays."""

from __future__ import annotations

import numpy as np
import pytest

from planner.collision import BoxObstacle, CollisionWorld, TableSpec
from planner.errors import PlannerError
from planner.ik import solve_ik
from planner.motion import MotionOptions, check_path, interpolate_path, plan_joint_motion
from planner.roadmap import Roadmap, RoadmapSettings, bisection_order, build_roadmap
from planner.robot import Arm
from tests.conftest import TABLE_HEIGHT_M

SETTINGS = RoadmapSettings(nodes=500, seed=3)


def _ik(robot, q_seed, p_W):
    X = robot.fk_tcp(Arm.RIGHT, q_seed)
    X[:3, 3] = p_W
    res = solve_ik(robot, Arm.RIGHT, X, q_seed)
    assert res.success[0], p_W
    return res.q[0]


@pytest.fixture(scope="module")
def scene(robot, demo_parts, q_init):
    X_WO = np.eye(4)
    X_WO[:3, 3] = [0.50, -0.13, 0.0]
    world = CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {n: p.mesh for n, p in demo_parts.items()},
                           obstacles=(BoxObstacle("pillar", (0.05, 0.05, 0.30), X_WO),), q_rest=q_init)
    roadmap = build_roadmap(world.workspace(), Arm.RIGHT, q_init, SETTINGS)
    qa, qb = _ik(robot, q_init, [0.40, -0.25, -0.05]), _ik(robot, q_init, [0.45, 0.0, -0.05])
    return world, roadmap, qa, qb


def _free_densely(robot, ws, path) -> bool:
    dense, _, _ = interpolate_path(path, 0.004)    # finer than the planner's step, no margin
    inside = np.all(dense >= robot.lower - 1e-12) and np.all(dense <= robot.upper + 1e-12)
    return bool(inside) and not any(ws.in_collision(q) for q in dense)


def test_roadmap_answers_around_the_pillar_and_passes_a_dense_check(robot, scene):
    world, roadmap, qa, qb = scene
    ws = world.workspace()
    assert check_path(ws, np.stack([qa, qb])) is not None, "the straight segment must hit the pillar"
    res = plan_joint_motion(ws, Arm.RIGHT, qa, qb, MotionOptions(time_limit_s=2.0), roadmap)
    assert res.ok and res.method == "roadmap", res.reason
    np.testing.assert_array_equal(res.path[[0, -1]], np.stack([qa, qb]))
    others = np.setdiff1d(np.arange(robot.nq), robot.arm_indices[Arm.RIGHT])
    assert np.all(res.path[:, others] == qa[others])
    assert _free_densely(robot, world.workspace(), res.path)


def test_a_part_placed_after_the_roadmap_was_built_is_avoided(robot, scene):
    world, roadmap, qa, qb = scene
    first = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb, MotionOptions(), roadmap)
    # put the peg where the first answer's arm passes: at the TCP of its middle waypoint, on the table
    mid = robot.fk_tcp(Arm.RIGHT, first.path[len(first.path) // 2])
    X_WP = np.eye(4)
    X_WP[:3, 3] = [mid[0, 3], mid[1, 3], max(mid[2, 3] - 0.03, TABLE_HEIGHT_M)]
    ws = world.workspace()
    ws.place_part("peg", X_WP)
    assert not _free_densely(robot, ws, first.path), "the peg must block the first answer"
    # the roadmap (checked in this scene) or, when its edges are blocked, RRTConnect; a generous limit for loaded
    # machines
    res = plan_joint_motion(ws, Arm.RIGHT, qa, qb, MotionOptions(time_limit_s=20.0), roadmap)
    assert res.ok, res.reason
    check = world.workspace()
    check.place_part("peg", X_WP)
    assert _free_densely(robot, check, res.path)


def test_same_inputs_same_roadmap_and_answer(robot, scene, q_init):
    world, roadmap, qa, qb = scene
    again = build_roadmap(world.workspace(), Arm.RIGHT, q_init, SETTINGS)
    np.testing.assert_array_equal(again.nodes, roadmap.nodes)
    np.testing.assert_array_equal(again.neighbours, roadmap.neighbours)
    a = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb, MotionOptions(), roadmap)
    b = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb, MotionOptions(), Roadmap.from_arrays(roadmap.arrays()))
    np.testing.assert_array_equal(a.path, b.path)
    other = build_roadmap(world.workspace(), Arm.RIGHT, q_init, RoadmapSettings(nodes=500, seed=4))
    assert not np.array_equal(other.nodes, roadmap.nodes)


def test_roadmap_is_not_used_when_the_other_joints_differ(robot, scene):
    world, roadmap, qa, qb = scene
    moved = [q.copy() for q in (qa, qb)]
    left = robot.arm_indices[Arm.LEFT]
    for q in moved:
        q[left[0]] += 0.1
    assert not roadmap.applies_to(robot, moved[0])
    res = plan_joint_motion(world.workspace(), Arm.RIGHT, *moved, MotionOptions(time_limit_s=2.0), roadmap)
    assert res.method == "rrtconnect"


def test_broken_roadmap_arrays_are_refused(scene):
    _, roadmap, _, _ = scene
    arrays = roadmap.arrays()
    with pytest.raises(PlannerError, match="inconsistent"):
        Roadmap.from_arrays({**arrays, "neighbours": arrays["neighbours"] + len(roadmap.nodes)})
    with pytest.raises(PlannerError, match="version"):
        Roadmap.from_arrays({**arrays, "version": np.array(999)})
    with pytest.raises(PlannerError, match="not a roadmap"):
        Roadmap.from_arrays({k: v for k, v in arrays.items() if k != "nodes"})


def test_bisection_order_visits_every_index_once_middle_first():
    for n in (1, 2, 7, 16, 33):
        order = bisection_order(n)
        assert sorted(order.tolist()) == list(range(n))
    assert bisection_order(15)[0] == 7


def test_a_roadmap_given_as_a_callable_is_built_only_when_the_straight_segment_is_blocked(robot, scene, q_init):
    world, roadmap, qa, qb = scene
    calls = []

    def lazy():
        calls.append(1)
        return roadmap

    # a short free move: answered by the straight segment, the roadmap is never asked for
    qc = qa.copy()
    qc[robot.arm_indices[Arm.RIGHT][0]] += 0.05
    free = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qc, MotionOptions(), lazy)
    assert free.ok and free.method == "straight" and calls == []
    # around the pillar: asked for once, and the same answer as with the roadmap itself
    blocked = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb, MotionOptions(), lazy)
    direct = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb, MotionOptions(), roadmap)
    assert calls == [1] and blocked.method == "roadmap"
    np.testing.assert_array_equal(blocked.path, direct.path)


@pytest.mark.slow
def test_building_the_roadmap_on_demand_does_not_eat_the_query_time(robot, scene):
    """The roadmap's half of the time limit starts after the roadmap exists (its build is not the query's)."""
    import time

    world, roadmap, qa, qb = scene

    def slow():
        time.sleep(0.6)
        return roadmap

    res = plan_joint_motion(world.workspace(), Arm.RIGHT, qa, qb, MotionOptions(time_limit_s=1.0), slow)
    assert res.ok and res.method == "roadmap", res.reason
    assert res.planning_time_s < 0.6 + 0.5
