"""The Nextage model: FK facts from the robot's documentation, IK round trips, batched vs single IK."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import PlannerError
from planner.ik import BatchIK, IKOptions, solve_ik
from planner.robot import Arm, RobotModel
from planner.gripper import GripperSpec

from tests.conftest import URDF


def j5_origin(robot, q, arm):
    return robot.fk_frame(f"{'R' if arm == Arm.RIGHT else 'L'}ARM_JOINT5_Link", q)[:3, 3]


def test_init_pose_wrist_origins_match_hrpsys(robot, q_init):
    """At goInitial the J5 origins are (0.3256, ∓0.1824, 0.0676) m (hironx_client docstring), within 1 mm."""
    assert np.allclose(j5_origin(robot, q_init, Arm.RIGHT), [0.3256, -0.1824, 0.0676], atol=1e-3)
    assert np.allclose(j5_origin(robot, q_init, Arm.LEFT), [0.3256, 0.1824, 0.0676], atol=1e-3)


def test_zero_pose_wrist_origin(robot):
    q = np.zeros(robot.nq)
    assert np.allclose(j5_origin(robot, q, Arm.RIGHT), [-0.0770, -0.0879, -0.2097], atol=1e-3)
    assert np.allclose(j5_origin(robot, q, Arm.LEFT), [-0.0770, 0.0879, -0.2097], atol=1e-3)


def test_tcp_points_down_at_init(robot, q_init):
    """The hand points straight down at goInitial: the approach axis z_G is -z_W."""
    X = robot.fk_tcp(Arm.RIGHT, q_init)
    assert X[:3, 2] @ np.array([0, 0, -1.0]) > 0.999


def test_independent_urdf_parser_loads_the_file():
    import yourdfpy

    urdf = yourdfpy.URDF.load(str(URDF), load_meshes=False, build_collision_scene_graph=False)
    assert len(urdf.actuated_joints) == 15
    assert urdf.base_link == "WAIST"
    urdf.update_cfg({"RARM_JOINT2": np.deg2rad(-100)})
    assert np.isfinite(urdf.get_transform("RARM_JOINT5_Link", "WAIST")).all()


def random_reachable_targets(robot, arm, n, seed):
    """TCP poses of random joint configurations inside the limits: reachable by construction."""
    rng = np.random.default_rng(seed)
    idx = robot.arm_indices[arm]
    Q = np.zeros((n, robot.nq))
    Q[:, idx] = rng.uniform(robot.lower[idx], robot.upper[idx], (n, 6))
    return np.array([robot.fk_tcp(arm, q) for q in Q])


@pytest.mark.parametrize("arm", list(Arm))
def test_batched_ik_round_trip_200_random_reachable_poses(robot, arm):
    targets = random_reachable_targets(robot, arm, 200, seed=3)
    res = BatchIK(robot, arm).solve(targets)
    assert res.success.mean() >= 0.99
    for q, X, ok in zip(res.q, targets, res.success):
        if not ok:
            continue
        assert robot.within_limits(q)
        X_got = robot.fk_tcp(arm, q)  # verified with pinocchio, not the solver's own FK
        assert np.linalg.norm(X_got[:3, 3] - X[:3, 3]) < 1e-4
        # the hand is symmetric about its approach axis: compare z_G exactly and y_G up to sign
        R_err = X[:3, :3].T @ X_got[:3, :3]
        angle = np.degrees(np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1)))
        flipped_angle = np.degrees(np.arccos(np.clip((np.trace(np.diag([-1, -1, 1.0]) @ R_err) - 1) / 2, -1, 1)))
        assert min(angle, flipped_angle) < 0.06


@pytest.mark.slow
@pytest.mark.parametrize("arm", list(Arm))
def test_single_ik_round_trip(robot, arm):
    targets = random_reachable_targets(robot, arm, 30, seed=5)
    ok = 0
    for X in targets:
        r = solve_ik(robot, arm, X)
        if r.success[0]:
            ok += 1
            assert r.position_error[0] < 1e-4 and np.degrees(r.rotation_error[0]) < 0.06
            assert robot.within_limits(r.q[0])
    assert ok >= 29


def test_batched_agrees_with_single(robot, q_init):
    """Both solvers land on the same TCP pose (not necessarily the same joint branch) for the same targets."""
    targets = random_reachable_targets(robot, Arm.RIGHT, 20, seed=11)
    batch = BatchIK(robot, Arm.RIGHT, IKOptions(symmetric_hand=False)).solve(targets, q_base=q_init)
    for i, X in enumerate(targets):
        single = solve_ik(robot, Arm.RIGHT, X, q_seed=q_init,
                          options=IKOptions(max_iterations=60, restarts=20, symmetric_hand=False))
        assert batch.success[i] == single.success[0] or not single.success[0]
        if batch.success[i] and single.success[0]:
            assert np.allclose(robot.fk_tcp(Arm.RIGHT, batch.q[i]), robot.fk_tcp(Arm.RIGHT, single.q[0]), atol=1e-4)


def test_batched_ik_reports_failures_per_target(robot, q_init):
    reachable = robot.fk_tcp(Arm.RIGHT, q_init)
    far = reachable.copy()
    far[:3, 3] = [2.0, 0.0, 0.0]
    nan = np.full((4, 4), np.nan)
    res = BatchIK(robot, Arm.RIGHT).solve(np.array([reachable, far, nan]), q_base=q_init)
    assert res.success.tolist() == [True, False, False]
    assert np.isinf(res.position_error[2])
    assert res.position_error[1] > 0.5


def test_other_joints_stay_fixed(robot, q_init):
    """A right-arm solve moves right-arm joints only; the left arm, head and waist keep their (non-default) values."""
    q_base = q_init.copy()
    for arm in (Arm.LEFT,):
        q_base[robot.arm_indices[arm]] += 0.1
    q_base[robot.q_index("HEAD_JOINT0")] = 0.2
    X = robot.fk_tcp(Arm.RIGHT, q_init)
    X[0, 3] += 0.05
    res = BatchIK(robot, Arm.RIGHT).solve(X, q_base=q_base)
    assert res.success[0]
    moved = np.flatnonzero(~np.isclose(res.q[0], q_base))
    assert len(moved) > 0
    assert set(moved) <= set(robot.arm_indices[Arm.RIGHT])
    assert np.allclose(robot.fk_tcp(Arm.RIGHT, res.q[0])[:3, 3], X[:3, 3], atol=1e-3)


def test_free_torso_adds_reach(robot, q_init):
    """A point far on the left side is out of the right arm's reach with the waist fixed, reachable with it free."""
    X = robot.fk_tcp(Arm.RIGHT, q_init)
    X[:3, 3] = [0.30, 0.35, -0.10]
    fixed = BatchIK(robot, Arm.RIGHT).solve(X, q_base=q_init)
    free = BatchIK(robot, Arm.RIGHT, IKOptions(free_torso=True)).solve(X, q_base=q_init)
    assert not fixed.success[0]
    assert free.success[0]
    waist = robot.q_index("CHEST_JOINT0")
    assert not np.isclose(free.q[0, waist], q_init[waist])
    assert np.allclose(robot.fk_tcp(Arm.RIGHT, free.q[0])[:3, 3], X[:3, 3], atol=1e-3)


def test_bad_inputs_are_typed_errors(robot):
    with pytest.raises(PlannerError, match="shape"):
        BatchIK(robot, Arm.RIGHT).solve(np.eye(3))
    with pytest.raises(PlannerError, match="NaN"):
        robot.fk_tcp(Arm.RIGHT, np.full(robot.nq, np.nan))
    with pytest.raises(PlannerError, match="valid arms"):
        Arm.parse("middle")
    with pytest.raises(PlannerError, match="does not exist"):
        RobotModel("/nonexistent.urdf", GripperSpec())


def test_unloadable_urdf_is_a_typed_error(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'><parent link='a'/></joint></robot>")
    with pytest.raises(PlannerError, match="cannot load URDF"):
        RobotModel(bad, GripperSpec())
