"""What a saved plan means, checked before it runs: parts move only when grasped, end released and assembled.

A plan file is data from disk: it may be edited, truncated or from another cell. Replaying its segments in order
— which hand is closed on which part, where each part is carried to — tells whether executing it would assemble
the parts. Anything else is refused with the segment and the reason.
"""

from __future__ import annotations

import numpy as np

from cell.checks import cell_configuration, cell_pose
from cell.errors import CellError
from perception.parts import pose_error
from planner.plan import PlanResult
from planner.robot import Arm, RobotModel

CONTINUITY_RAD = 1e-3          # a segment starts where the previous one ended
STILL_RAD = 1e-6               # the arm a segment does not name holds still


def _pose(value, what: str) -> np.ndarray:
    return cell_pose(np.zeros(0) if value is None else value, f"plan: {what}")


def check_plan_meaning(plan: PlanResult, robot: RobotModel, parts: list[str], X_AB: np.ndarray | None,
                       assembly_xy_m: tuple[float, float], tol_m: float = 1e-3, tol_deg: float = 0.5) -> None:
    """Raise CellError unless executing `plan` grasps each part before moving it and leaves them assembled.

    `parts` is the cell's (A, B) order, X_AB the cell's relative pose of B in A (None: not checked, e.g. N parts),
    assembly_xy_m where the base goes (m, in W). Poses must agree within tol_m / tol_deg.
    """
    if not plan.solved:
        raise CellError(f"plan status is {plan.status.value}, not solved: there is nothing to execute")
    if list(plan.joint_names) != list(robot.joint_names):
        raise CellError(f"plan joint_names {list(plan.joint_names)[:4]}... are not this robot's "
                        f"{list(robot.joint_names)[:4]}... (another robot's plan?)")
    if sorted(plan.initial_poses) != sorted(parts) or sorted(plan.final_poses) != sorted(parts):
        raise CellError(f"plan is for parts {sorted(plan.initial_poses)} / {sorted(plan.final_poses)}; this cell "
                        f"assembles {sorted(parts)}")
    if plan.base not in parts:
        raise CellError(f"plan base {plan.base!r} is not one of the cell's parts {parts}")
    if not plan.segments:
        raise CellError("plan has no segments: executing it would not move anything, let alone assemble")
    q = cell_configuration(np.zeros(0) if plan.q_start is None else plan.q_start, robot.joint_names, "plan q_start")
    poses = {n: _pose(plan.initial_poses[n], f"initial pose of {n}") for n in parts}
    holding: dict[Arm, str | None] = {a: None for a in Arm}
    for i, seg in enumerate(plan.segments):
        where = f"plan segment {i} ({seg.arm.value} {seg.kind.value}{', ' + seg.part if seg.part else ''})"
        path = np.asarray(seg.path, dtype=np.float64)
        if path.ndim != 2 or path.shape[0] < 2 or path.shape[1] != robot.nq or not np.all(np.isfinite(path)):
            raise CellError(f"{where}: path has shape {path.shape}; expected (M >= 2, {robot.nq}) finite radians")
        if np.abs(path[0] - q).max() > CONTINUITY_RAD:
            raise CellError(f"{where} starts {np.abs(path[0] - q).max():.4f} rad away from where the robot is then "
                            f"(the previous segment's end)")
        others = [a for a in Arm if a is not seg.arm]
        for a in others:
            moved = np.abs(robot.arm_q(a, path) - robot.arm_q(a, path[:1])).max()
            if moved > STILL_RAD:
                raise CellError(f"{where} also moves the {a.value} arm by {moved:.4f} rad; a segment moves one arm")
        if seg.gripper_before == "open":          # a hand-over's giver lets go before it backs off
            if holding[seg.arm] is None:
                raise CellError(f"{where}: opens the {seg.arm.value} hand, which holds nothing")
            holding[seg.arm] = None
        elif seg.gripper_before is not None:
            raise CellError(f"{where}: gripper_before {seg.gripper_before!r}; valid: open, null")
        held = holding[seg.arm]
        if seg.held:
            if seg.part not in poses:
                raise CellError(f"{where}: carries {seg.part!r}, which is not one of the parts {parts}")
            if held != seg.part:
                raise CellError(f"{where}: carries {seg.part} with the {seg.arm.value} hand, which "
                                + ("never closed on it" if held is None else f"holds {held}"))
            X_GP = _pose(seg.X_GP, f"{where}: X_GP")
            err = pose_error(robot.fk_tcp(seg.arm, path[0]) @ X_GP, poses[seg.part])
            if err[0] > tol_m or err[1] > tol_deg:
                raise CellError(f"{where}: the hand is {err[0] * 1e3:.1f} mm / {err[1]:.1f} deg away from where "
                                f"{seg.part} is; it would carry nothing")
            poses[seg.part] = robot.fk_tcp(seg.arm, path[-1]) @ X_GP
        elif held is not None:
            raise CellError(f"{where}: moves the {seg.arm.value} hand while it is closed on {held}, "
                            f"but does not carry it")
        if seg.gripper_after == "close":
            if held is not None or seg.part not in poses:
                raise CellError(f"{where}: closes the {seg.arm.value} hand "
                                + (f"while it holds {held}" if held is not None else "on no part"))
            holding[seg.arm] = seg.part
        elif seg.gripper_after == "open":
            if holding[seg.arm] is None:
                raise CellError(f"{where}: opens the {seg.arm.value} hand, which holds nothing")
            holding[seg.arm] = None
        elif seg.gripper_after is not None:
            raise CellError(f"{where}: gripper_after {seg.gripper_after!r}; valid: close, open, null")
        q = path[-1]
    still = {a.value: p for a, p in holding.items() if p is not None}
    if still:
        raise CellError(f"plan ends with {still} still in hand: nothing is released")
    for n in parts:
        err = pose_error(poses[n], _pose(plan.final_poses[n], f"final pose of {n}"))
        if err[0] > tol_m or err[1] > tol_deg:
            raise CellError(f"plan leaves {n} {err[0] * 1e3:.1f} mm / {err[1]:.1f} deg away from its final pose")
    if X_AB is None or len(parts) != 2:
        return                 # an N-part cell's assembled poses are checked by its sequence planner, not here
    a, b = parts
    err = pose_error(np.linalg.inv(poses[a]) @ poses[b], np.asarray(X_AB, dtype=np.float64))
    if err[0] > tol_m or err[1] > tol_deg:
        raise CellError(f"plan leaves {b} {err[0] * 1e3:.1f} mm / {err[1]:.1f} deg away from assembled on {a} "
                        "(the cell's relative pose X_AB)")
    off = float(np.linalg.norm(poses[plan.base][:2, 3] - np.asarray(assembly_xy_m)))
    if off > tol_m:
        raise CellError(f"plan leaves the base {plan.base} {off * 1e3:.1f} mm from the assembly position "
                        f"{tuple(assembly_xy_m)}")
