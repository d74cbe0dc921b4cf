"""Hand-eye calibration through the driver layer: move the board-carrying hand to each target, capture, solve X_WC.

Frames: W robot base, G the hand TCP, M calibration's board frame (outer top-left chessboard corner, z into the
board), C camera. Lengths in m, angles in rad. Every motion is IK (no half-turn shortcut: the board on the hand is
not symmetric), a collision check of the goal and of the joint path, toppra timing, `driver.execute`, and the
reached pose is FK of the joint state the robot reports afterwards.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calibration.board import BoardSpec
from calibration.camera import CameraModel
from calibration.errors import CalibrationError
from calibration.extrinsics import ExtrinsicsResult
from calibration.handeye import check_motion, run_hand_eye
from cell.build import Cell
from cell.calibrate import hand_board, hand_targets
from cell.errors import CellError
from drivers.base import RobotDriver
from drivers.errors import DriverError
from planner.errors import PlannerError
from planner.ik import BatchIK, IKOptions
from planner.motion import MotionOptions, plan_joint_motion
from planner.robot import Arm
from planner.timing import Segment, time_segment
from planner.trajectory import TimedTrajectory

log = logging.getLogger(__name__)

SETTLE_TIMEOUT_S = 1.0       # wait this long at most for a fresh, still joint state after a motion
STILL_RAD_S = 1e-3           # joint speeds below this count as settled
COLLISION_STRIDE = 4         # check every 4th timed sample (5 ms apart at 200 Hz) against the workspace


@dataclass
class HandMove:
    """A planned move of one arm: goal configuration (nq,) rad and its timed trajectory (arm joints only)."""

    q_goal: np.ndarray
    trajectory: TimedTrajectory
    method: str              # "straight" or "rrtconnect"


def _ik_options() -> IKOptions:
    # the board on the hand breaks the gripper's half-turn symmetry: a flipped solution shows the board's back
    return IKOptions(symmetric_hand=False)


def robot_q(cell: Cell, driver: RobotDriver) -> np.ndarray:
    """The robot's reported configuration (nq,) rad in the planner's joint order; joints it omits keep q_rest."""
    state = driver.state()
    try:
        return cell.robot.q_from_named(dict(zip(state.names, state.positions.tolist())), base=cell.q_rest)
    except PlannerError as exc:
        raise CellError(f"the robot's joint state does not match the cell's URDF: {exc}") from exc


def _motion_options(cell: Cell) -> MotionOptions:
    p = cell.config.planning
    return MotionOptions(time_limit_s=p.motion_time_limit_s, seed=p.seed)


def timed_arm_move(cell: Cell, arm: Arm, q_now: np.ndarray, q_goal: np.ndarray, ws, name: str,
                   what: str) -> tuple[TimedTrajectory, str]:
    """Plan a collision-free joint path q_now → q_goal (nq,) rad, time it rest to rest (arm joints only) and check
    the timed samples too; returns (trajectory, planner method). CellError names `what` when a stage fails."""
    robot = cell.robot
    motion = plan_joint_motion(ws, arm, q_now, q_goal, _motion_options(cell))
    if not motion.ok:
        raise CellError(f"no collision-free motion of the {arm.value} arm to {what}: {motion.reason}")
    from cell.planning import timing_caps
    from planner.plan_timing import robot_limits

    idx = robot.arm_indices[arm]
    names = tuple(robot.joint_names[j] for j in idx)
    if np.max(np.abs(motion.path[-1] - motion.path[0])) < 1e-6:   # already there: nothing to time
        traj = TimedTrajectory(name, "joint", names, np.zeros(1), q_now[idx][None], np.zeros((1, 6)),
                               np.zeros((1, 6)))
        return traj, motion.method
    try:
        traj = time_segment(Segment(name, names, motion.path[:, idx]), robot_limits(robot, timing_caps(cell)))
    except PlannerError as exc:
        raise CellError(f"timing the move to {what}: {exc}") from exc
    # the timed spline may leave the checked polyline: check its samples too
    q_full = np.array(q_now, float)
    for k in range(0, len(traj.t), COLLISION_STRIDE):
        q_full[idx] = traj.q[k]
        if ws.in_collision(q_full):
            raise CellError(f"the timed move to {what} collides at t = {traj.t[k]:.2f} s: {ws.check(q_full)}")
    return traj, motion.method


def plan_hand_move(cell: Cell, arm: Arm, q_now: np.ndarray, X_WG: np.ndarray, workspace=None) -> HandMove:
    """IK for X_WG from q_now, a collision-free joint path to it, timed rest to rest; CellError says what failed."""
    arm = Arm.parse(arm)
    ws = workspace if workspace is not None else cell.world.workspace()
    res = BatchIK(cell.robot, arm, _ik_options()).solve(np.asarray(X_WG, float)[None], q_seed=q_now, q_base=q_now)
    if not res.success[0]:
        raise CellError(f"hand pose unreachable by the {arm.value} arm (IK residual "
                        f"{1000 * res.position_error[0]:.1f} mm / {np.degrees(res.rotation_error[0]):.2f} deg)")
    q_goal = res.q[0]
    if ws.in_collision(q_goal):
        raise CellError(f"the {arm.value} arm collides at the hand pose: {ws.check(q_goal)}")
    traj, method = timed_arm_move(cell, arm, q_now, q_goal, ws, "handeye", "the hand pose")
    return HandMove(q_goal, traj, method)


def wait_settled(cell: Cell, driver: RobotDriver, after_ns: int, timeout_s: float = SETTLE_TIMEOUT_S) -> np.ndarray:
    """The first joint state stamped after `after_ns` with the robot still (nq,) rad; CellError after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while True:
        state = driver.state()
        if state.stamp_ns > after_ns and np.all(np.abs(state.velocities) < STILL_RAD_S):
            return robot_q(cell, driver)
        if time.monotonic() > deadline:
            raise CellError(f"the robot did not report a still state within {timeout_s} s after the move "
                            f"(max joint speed {np.max(np.abs(state.velocities)):.4f} rad/s)")
        time.sleep(0.005)


def robot_move_to(cell: Cell, driver: RobotDriver, arm: Arm | str) -> Callable[[np.ndarray], np.ndarray]:
    """`move_to(X_WG_target) -> X_WG_reached`: plan, execute through `driver`, FK of the reported state after."""
    arm = Arm.parse(arm)
    ws = cell.world.workspace()

    def move_to(X_WG: np.ndarray) -> np.ndarray:
        move = plan_hand_move(cell, arm, robot_q(cell, driver), X_WG, ws)
        if len(move.trajectory.t) > 1:
            from cell.execute import to_driver_trajectory

            try:
                report = driver.execute(to_driver_trajectory(move.trajectory))
            except DriverError as exc:
                raise CellError(f"hand-eye move: {exc}") from exc
            if not report.ok:
                raise CellError(f"hand-eye move ended {report.status.value}: {report.message}")
        return cell.robot.fk_tcp(arm, wait_settled(cell, driver, time.time_ns()))

    return move_to


def reachable_targets(cell: Cell, arm: Arm | str, targets: list[np.ndarray], q_start: np.ndarray
                      ) -> tuple[list[int], list[tuple[int, str]]]:
    """Indices of the targets reachable collision-free in sequence from q_start, and (index, reason) of the rest."""
    arm = Arm.parse(arm)
    ws = cell.world.workspace()
    keep, dropped, q = [], [], np.asarray(q_start, float)
    for i, X in enumerate(targets):
        try:
            q = plan_hand_move(cell, arm, q, X, ws).q_goal
            keep.append(i)
        except CellError as exc:
            dropped.append((i, str(exc)))
    return keep, dropped


def synthetic_board_capture(cell: Cell, driver: RobotDriver, arm: Arm | str, board: BoardSpec, X_GM: np.ndarray,
                            seed: int = 0) -> Callable[[], np.ndarray]:
    """`capture()`: the cell's simulated camera imaging the board at FK(reported state) @ X_GM (the true mount)."""
    from cell.vision import synthetic_camera
    from perception.synthetic import Scene, TexturedQuad

    arm = Arm.parse(arm)
    sim = synthetic_camera(cell, seed=seed)
    px_per_square, margin_squares = 100, 0.5
    texture = board.texture(px_per_square, margin_squares)
    c_M = board.outline_M(round(margin_squares * px_per_square) / px_per_square * board.square_m)
    count = [0]

    def capture() -> np.ndarray:
        X_WM = cell.robot.fk_tcp(arm, robot_q(cell, driver)) @ X_GM
        quad = TexturedQuad(texture=texture, corners_W=c_M @ X_WM[:3, :3].T + X_WM[:3, 3], name="hand_board")
        count[0] += 1
        return sim.render(Scene(items=[quad], table=None), stamp_ns=count[0]).image

    return capture


def handeye_on_robot(cell: Cell, driver: RobotDriver, capture: Callable[[], np.ndarray], method: str = "park",
                     board: str | None = None, targets: list[np.ndarray] | None = None,
                     return_home: bool = True) -> tuple[ExtrinsicsResult, CameraModel]:
    """Eye-to-hand X_WC with the robot behind `driver`: keep the reachable targets, check their rotation
    diversity before moving, visit each, solve; the arm goes back to where it started afterwards.

    Residuals and skipped entries are indexed by the target list (unreachable targets are skipped with why).
    """
    from cell.vision import cell_camera

    spec, hb, _ = hand_board(cell, board)
    targets = hand_targets(cell, board) if targets is None else [np.asarray(X, float) for X in targets]
    q0 = robot_q(cell, driver)
    keep, dropped = reachable_targets(cell, hb.arm, targets, q0)
    try:
        check_motion(np.array([targets[i] for i in keep]))
    except CalibrationError as exc:
        why = f"; unreachable: {dropped[0][1]}" if dropped else ""
        raise CellError(f"hand-eye targets ({len(keep)} of {len(targets)} reachable): {exc}{why}") from exc
    camera = cell_camera(cell)
    move_to = robot_move_to(cell, driver, hb.arm)
    try:
        res = run_hand_eye(move_to, capture, [targets[i] for i in keep], camera, spec, method)
    except CalibrationError as exc:
        _home_after_failure(cell, driver, hb.arm, q0, return_home)
        raise CellError(f"hand-eye: {exc}") from exc
    except BaseException:
        _home_after_failure(cell, driver, hb.arm, q0, return_home)
        raise
    if return_home:
        move_joints_home(cell, driver, hb.arm, q0)
    for r in res.residuals:          # back to indices of the full target list
        r.index = r.stamp = keep[r.stamp]
    res.skipped = sorted([(keep[i], why) for i, why in res.skipped] + dropped)
    return res, camera


def _home_after_failure(cell: Cell, driver: RobotDriver, arm: Arm | str, q_home: np.ndarray, enabled: bool) -> None:
    """Try to bring the arm back after a failed run; a failure here is logged so the first error stays the one
    raised."""
    if not enabled:
        return
    arm = Arm.parse(arm)          # the hand board names its arm as a string
    try:
        move_joints_home(cell, driver, arm, q_home)
    except (CellError, DriverError, PlannerError) as exc:
        log.warning("hand-eye: could not bring the %s arm back to its start: %s", arm.value, exc)


def move_joints_home(cell: Cell, driver: RobotDriver, arm: Arm, q_home: np.ndarray) -> None:
    """Bring the arm back to q_home (its joints only) along a collision-checked timed move, through the driver."""
    from cell.execute import to_driver_trajectory

    q_now = robot_q(cell, driver)
    idx = cell.robot.arm_indices[arm]
    if np.max(np.abs(q_now[idx] - q_home[idx])) < 1e-4:
        return
    home = q_now.copy()
    home[idx] = q_home[idx]
    traj, _ = timed_arm_move(cell, arm, q_now, home, cell.world.workspace(), "handeye-home", "its start pose")
    if len(traj.t) < 2:
        return
    try:
        report = driver.execute(to_driver_trajectory(traj))
    except DriverError as exc:
        raise CellError(f"return to the start pose: {exc}") from exc
    if not report.ok:
        raise CellError(f"return to the start pose ended {report.status.value}: {report.message}")
