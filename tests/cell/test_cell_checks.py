"""The cell's pose and configuration checks: one-line CellErrors naming what was checked (hand-made inputs)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cell.checks import cell_configuration, cell_pose
from cell.errors import CellError

JOINTS = ("J0", "J1", "J2")


def test_a_rigid_pose_and_a_finite_configuration_pass_as_float_arrays():
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", [0.3, -1.2, 2.0]).as_matrix()
    X[:3, 3] = (0.1, -0.2, 0.9)
    out = cell_pose(X.tolist(), "pose of 'peg'")
    assert out.dtype == np.float64 and np.array_equal(out, X)
    assert np.array_equal(cell_configuration([0, 1, -1], JOINTS, "q"), [0.0, 1.0, -1.0])


@pytest.mark.parametrize("value, phrase", [
    (None, "finite 4x4"), ([[1, 0], [0]], "not an array of numbers"), ("eye", "not an array of numbers"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "rotation block"), (np.diag([1.0, 1.0, 1.0, 2.0]), "last row"),
    (np.full((4, 4), np.nan), "finite 4x4"),
])
def test_bad_poses_name_the_pose(value, phrase):
    with pytest.raises(CellError, match=phrase) as exc:
        cell_pose(value, "pose of 'peg'")
    assert str(exc.value).startswith("pose of 'peg'") and "\n" not in str(exc.value)


@pytest.mark.parametrize("value, phrase", [
    ([0.0, 1.0], r"shape \(2,\); expected \(3,\)"), ([0.0, np.inf, 1.0], "NaN/inf"), ([[0], [1, 2]], "numbers"),
])
def test_bad_configurations_name_the_configuration_and_its_joints(value, phrase):
    with pytest.raises(CellError, match=phrase) as exc:
        cell_configuration(value, JOINTS, "plan q_start")
    assert str(exc.value).startswith("plan q_start") and "\n" not in str(exc.value)
