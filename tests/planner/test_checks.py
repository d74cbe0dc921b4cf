"""The planner's one pose validator and one configuration validator, and their structured errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from planner.checks import check_configuration, check_pose, limit_violation
from planner.errors import InvalidConfiguration, InvalidPose, JointLimitViolation, PlannerError

NAMES = ("J0", "J1", "J2")
LOWER, UPPER = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 2.0, 0.5])


@given(st.integers(0, 2**32 - 1), st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))
def test_every_rigid_transform_passes(seed, x, y, z):
    X = np.eye(4)
    X[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    X[:3, 3] = (x, y, z)
    np.testing.assert_array_equal(check_pose(X.tolist(), "X"), X)


@given(st.integers(0, 2**32 - 1), st.sampled_from(["scale", "mirror", "shear", "row", "nan"]))
def test_every_non_rigid_matrix_is_an_invalid_pose_naming_it(seed, damage):
    X = np.eye(4)
    X[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    if damage == "scale":
        X[:3, :3] *= 1.001
    elif damage == "mirror":
        X[:3, 0] *= -1
    elif damage == "shear":
        X[0, 1] += 1e-3
    elif damage == "row":
        X[3, 0] = 0.1
    else:
        X[1, 3] = np.nan
    with pytest.raises(InvalidPose) as err:
        check_pose(X, "pose of part 'peg'")
    assert err.value.name == "pose of part 'peg'" and str(err.value).startswith("pose of part 'peg' ")
    assert isinstance(err.value, PlannerError)


def test_wrong_shape_pose_and_configuration_say_what_is_valid():
    with pytest.raises(InvalidPose, match=r"X_AB must be a finite 4x4 pose"):
        check_pose(np.eye(3), "X_AB")
    with pytest.raises(InvalidConfiguration, match=r"q_seed has shape \(2,\); expected \(3,\) or \(5, 3\).*J0"):
        check_configuration([0.0, 0.0], NAMES, "q_seed", batch=5)
    with pytest.raises(InvalidConfiguration, match="q contains NaN/inf"):
        check_configuration([0.0, np.inf, 0.0], NAMES, "q")
    assert check_configuration(np.zeros((5, 3)), NAMES, "q", batch=5).shape == (5, 3)


def test_joint_limit_violation_names_the_joint_value_and_limits():
    with pytest.raises(JointLimitViolation) as err:
        check_configuration([0.0, 0.1, 0.7], NAMES, "q_start", lower=LOWER, upper=UPPER)
    v = err.value
    assert (v.joint, v.value, v.lower, v.upper, v.name) == ("J2", 0.7, 0.0, 0.5, "q_start")
    assert str(v) == "q_start: joint J2 = 0.700000 rad outside [0.000000, 0.500000]"
    assert limit_violation(np.array([[0.0, 0.0, 0.1], [0.0, -2.5, 0.1]]), NAMES, LOWER, UPPER).joint == "J1"
    assert limit_violation(UPPER + 1e-10, NAMES, LOWER, UPPER) is None   # within the tolerance


def test_plan_with_q_start_outside_the_limits_names_the_joint(robot, q_init):
    """Regression: the planner said only "q_start is outside the joint limits"."""
    from cell.build import Cell
    from cell.planning import build_problem, planner_options
    from planner.integrated import plan_assembly
    from planner.plan import PlanStatus
    from tests.conftest import ASSETS

    cell = Cell.load(ASSETS / "demo_cell.yaml")
    problem = build_problem(cell)
    q = np.array(problem.q_start, float)
    j = cell.robot.joint_names.index("RARM_JOINT3")
    q[j] = cell.robot.upper[j] + 0.1
    plan = plan_assembly(dataclasses.replace(problem, q_start=q), planner_options(cell))
    assert plan.status is PlanStatus.INVALID_INPUT
    assert "q_start: joint RARM_JOINT3 = " in plan.reason and "rad outside [" in plan.reason
