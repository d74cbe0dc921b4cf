"""Straight-line TCP motions (approach, lift, descent, insertion, retract) tracked by IK at small steps.

The TCP moves on a straight line in W from its pose at the start configuration to a goal (a pose, or a
displacement of the start pose), its orientation slerped from start to goal (constant for a displacement). Each
step of ≤ `step_m` is solved by IK seeded from the previous step with no random restarts, so the arm stays on
its branch; a step whose joints change by more than `max_joint_step_rad` is halved (near a singularity the joints
move fast but continuously) and only counts as a branch flip if it still jumps after `max_bisections` halvings.
Every step is checked without a clearance margin (an approach ends with open fingers around the part), and the
joint path is re-checked densely. The tracking is pure kinematics: a `kinematics` dict passed in keeps it per
(arm, start, goal, options), so a re-plan in another scene only checks collisions again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from planner.collision import CollisionWorkspace
from planner.checks import check_configuration, limit_violation
from planner.errors import PlannerError
from planner.ik import IKOptions, solve_ik
from planner.motion import MotionResult, MotionStatus, _check_path
from planner.robot import Arm, RobotModel


@dataclass(frozen=True)
class LinearOptions:
    """Step size and tolerances of a straight-line TCP motion (m, rad)."""

    step_m: float = 0.005
    max_joint_step_rad: float = 0.1      # larger per-step joint change = IK switched branch
    position_tol_m: float = 1e-4         # IK residual accepted at every step
    rotation_tol_rad: float = 1e-3
    dense_step_rad: float = 0.01
    max_bisections: int = 3              # a jumping step is halved up to this often before it counts as a flip

    def __post_init__(self) -> None:
        if not (np.isfinite(self.step_m) and 0 < self.step_m <= 0.05):
            raise PlannerError(f"LinearOptions.step_m = {self.step_m!r}: must be in (0, 0.05] m")
        for name in ("max_joint_step_rad", "position_tol_m", "rotation_tol_rad", "dense_step_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise PlannerError(f"LinearOptions.{name} = {value!r}: must be finite and > 0")
        if not 0 <= self.max_bisections <= 8:
            raise PlannerError(f"LinearOptions.max_bisections = {self.max_bisections!r}: must be an integer in [0, 8]")


def approach_axis(X_WG: np.ndarray) -> np.ndarray:
    """The gripper's approach direction z_G in W (unit vector)."""
    return np.asarray(X_WG, dtype=np.float64)[:3, 2].copy()


def line_poses(X_WG_start: np.ndarray, X_WG_goal: np.ndarray, step_m: float) -> np.ndarray:
    """TCP poses (N+1, 4, 4) from start to goal, ≤ step_m apart, orientation slerped."""
    d = np.linalg.norm(X_WG_goal[:3, 3] - X_WG_start[:3, 3])
    n = max(1, int(np.ceil(d / step_m - 1e-9)))
    s = np.linspace(0.0, 1.0, n + 1)
    rots = Rotation.from_matrix(np.stack([X_WG_start[:3, :3], X_WG_goal[:3, :3]]))
    X = np.zeros((n + 1, 4, 4))
    X[:, :3, :3] = Slerp([0.0, 1.0], rots)(s).as_matrix()
    X[:, :3, 3] = X_WG_start[:3, 3] + s[:, None] * (X_WG_goal[:3, 3] - X_WG_start[:3, 3])
    X[:, 3, 3] = 1.0
    return X


def plan_linear_motion(robot: RobotModel, workspace: CollisionWorkspace, arm: Arm, q_start: np.ndarray,
                       target: np.ndarray, options: LinearOptions = LinearOptions(),
                       kinematics: dict | None = None) -> MotionResult:
    """IK-tracked straight TCP line of `arm` from q_start (full, rad) to `target`.

    `target` is either a goal TCP pose X_WG (4x4) or a displacement (3,) of the TCP in W, metres.
    The result's path holds one configuration per step; the workspace's clearance is restored on return, also
    when an error escapes. `kinematics` (a dict the caller keeps) caches the IK tracking between calls.
    """
    caller_clearance = workspace.clearance_m
    try:
        return _plan_linear_motion(robot, workspace, arm, q_start, target, options, kinematics)
    finally:
        workspace.set_clearance(caller_clearance)


def _plan_linear_motion(robot: RobotModel, workspace: CollisionWorkspace, arm: Arm, q_start: np.ndarray,
                        target: np.ndarray, options: LinearOptions, kinematics: dict | None = None) -> MotionResult:
    t0 = time.perf_counter()
    arm = Arm.parse(arm)
    q0 = check_configuration(q_start, robot.joint_names, "q_start")
    X_start = robot.fk_tcp(arm, q0)
    target = np.asarray(target, dtype=np.float64)
    if target.shape == (3,) and np.all(np.isfinite(target)):
        X_goal = X_start.copy()
        X_goal[:3, 3] += target
    elif target.shape == (4, 4) and np.all(np.isfinite(target)):
        X_goal = target
    else:
        raise PlannerError("linear-motion target must be a finite pose (4, 4) or displacement (3,); "
                           f"got {target.shape}")
    caller_clearance = workspace.clearance_m
    calls = [0]

    def result(status: MotionStatus, path=None, reason: str = "", pairs=()) -> MotionResult:
        workspace.set_clearance(caller_clearance)
        return MotionResult(status, arm, np.empty((0, robot.nq)) if path is None else np.asarray(path),
                            reason=reason, method="linear", planning_time_s=time.perf_counter() - t0,
                            validity_calls=calls[0], pairs=tuple(pairs))

    workspace.set_clearance(0.0)
    calls[0] += 1
    colliding = workspace.in_collision(q0)   # the early-exit test; the full report only to say what collides
    violation = limit_violation(q0, robot.joint_names, robot.lower, robot.upper, "start")
    if colliding or violation is not None:
        report = workspace.check(q0)
        why = str(report) if colliding else str(violation)
        return result(MotionStatus.INVALID_START, reason=f"start configuration: {why}", pairs=report.pairs)
    key = (arm.value, q0.tobytes(), X_goal.tobytes(), options)
    tracked = kinematics.get(key) if kinematics is not None else None
    if tracked is None:
        tracked = _track_line(robot, arm, q0, X_start, X_goal, options)
        if kinematics is not None:
            kinematics[key] = tracked
    steps, Q, failure, n_steps = tracked
    for k, q in zip(steps, Q):                  # in order along the line: a collision before an IK failure wins
        calls[0] += 1
        if workspace.in_collision(q):
            report = workspace.check(q)
            return result(MotionStatus.COLLISION, reason=f"step {k}/{n_steps}: {report}", pairs=report.pairs)
    if failure is not None:
        return result(failure[1], reason=f"step {failure[0]}/{n_steps}: {failure[2]}")
    path = np.concatenate([q0[None], Q])
    violation, n_calls = _check_path(workspace, path, options.dense_step_rad, waypoints_checked=True)
    calls[0] += n_calls
    if violation is not None:
        return result(MotionStatus.COLLISION, reason=f"between steps: {violation}", pairs=violation.pairs)
    return result(MotionStatus.EXACT, path)


def _track_line(robot: RobotModel, arm: Arm, q0: np.ndarray, X_start: np.ndarray, X_goal: np.ndarray,
                options: LinearOptions) -> tuple[np.ndarray, np.ndarray, tuple | None, int]:
    """IK along the line: the step index and configuration of every tracked state (M,), (M, nq), the first
    failure (step, status, reason) or None, and the number of steps of the line. No collision checks."""
    ik_opt = IKOptions(position_tol_m=min(options.position_tol_m, 2e-5),
                       rotation_tol_rad=min(options.rotation_tol_rad, 2e-4),
                       max_iterations=30, restarts=0, symmetric_hand=False)  # stay on the hand turn it starts with
    data = robot.new_data()
    idx = robot.arm_indices[arm]
    poses = line_poses(X_start, X_goal, options.step_m)

    def track(q_prev: np.ndarray, X_a: np.ndarray, X_b: np.ndarray, depth: int):
        """IK along X_a → X_b from q_prev; a step whose joints jump is split in two (near a singularity the
        joints move fast but continuously), up to `max_bisections` times. Returns (configurations, failure)."""
        ik = solve_ik(robot, arm, X_b, q_prev, ik_opt, data)
        q = ik.q[0]
        if ik.position_error[0] > options.position_tol_m or ik.rotation_error[0] > options.rotation_tol_rad:
            return None, (MotionStatus.IK_FAILED, f"TCP pose {np.round(X_b[:3, 3], 4).tolist()} unreachable from "
                          f"the previous step (IK residual {ik.position_error[0] * 1000:.3f} mm, "
                          f"{ik.rotation_error[0]:.4f} rad)")
        jump = np.abs(q[idx] - q_prev[idx])
        if jump.max() <= options.max_joint_step_rad:
            return [q], None
        if depth >= options.max_bisections:
            j = int(np.argmax(jump))
            return None, (MotionStatus.JOINT_JUMP, f"joint {robot.arms[arm].joint_names[j]} changes {jump[j]:.3f} rad "
                          f"> {options.max_joint_step_rad} rad even over a {options.step_m / 2 ** depth * 1000:.2f} mm "
                          "step (IK branch flip)")
        X_mid = X_a.copy()
        X_mid[:3, 3] = (X_a[:3, 3] + X_b[:3, 3]) / 2
        X_mid[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([X_a[:3, :3], X_b[:3, :3]])))(0.5).as_matrix()
        first, why = track(q_prev, X_a, X_mid, depth + 1)
        if first is None:
            return None, why
        second, why = track(first[-1], X_mid, X_b, depth + 1)
        return (None, why) if second is None else (first + second, None)

    steps, Q, q_prev = [], [], q0
    for k in range(1, len(poses)):
        qs, failure = track(q_prev, poses[k - 1], poses[k], 0)
        if qs is None:
            return (np.array(steps, np.int64), np.array(Q).reshape(-1, robot.nq), (k, failure[0], failure[1]),
                    len(poses) - 1)
        steps += [k] * len(qs)
        Q += qs
        q_prev = qs[-1]
    return np.array(steps, np.int64), np.array(Q).reshape(-1, robot.nq), None, len(poses) - 1
