"""The IK tracking of straight TCP lines is kept between calls; collisions are still checked in the scene as it is."""

from __future__ import annotations

import numpy as np

from planner.cartesian import approach_axis, plan_linear_motion
from planner.ik import solve_ik
from planner.motion import MotionStatus
from planner.robot import Arm
from tests.conftest import TABLE_HEIGHT_M


def test_a_cached_line_equals_a_fresh_one_and_sees_a_new_obstacle(robot, world, q_init):
    X = robot.fk_tcp(Arm.RIGHT, q_init)
    X[:3, 3] = [0.42, -0.20, -0.05]
    q = solve_ik(robot, Arm.RIGHT, X, q_init).q[0]
    down = 0.06 * approach_axis(robot.fk_tcp(Arm.RIGHT, q))
    cache: dict = {}
    fresh = plan_linear_motion(robot, world.workspace(), Arm.RIGHT, q, down)
    first = plan_linear_motion(robot, world.workspace(), Arm.RIGHT, q, down, kinematics=cache)
    again = plan_linear_motion(robot, world.workspace(), Arm.RIGHT, q, down, kinematics=cache)
    assert fresh.ok and first.ok and again.ok and len(cache) == 1
    np.testing.assert_array_equal(first.path, fresh.path)
    np.testing.assert_array_equal(again.path, fresh.path)
    # the block put on the table where a finger ends (its side face cuts the finger): the cached tracking must not
    # hide the collision
    ws = world.workspace()
    X_WB = np.eye(4)
    end = robot.fk_tcp(Arm.RIGHT, fresh.path[-1])
    X_WB[:3, 3] = [end[0, 3], end[1, 3] + 0.03, TABLE_HEIGHT_M]
    ws.place_part("block", X_WB)
    blocked = plan_linear_motion(robot, ws, Arm.RIGHT, q, down, kinematics=cache)
    assert blocked.status is MotionStatus.COLLISION and "block" in blocked.reason
    assert len(cache) == 1
