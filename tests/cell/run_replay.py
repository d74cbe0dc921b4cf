"""The parts' final poses after a run, replayed from the joint states the robot reported at the gripper events."""

from __future__ import annotations

import numpy as np

from cell.build import Cell
from planner.robot import Arm


def grasped_part(cell: Cell, poses: dict[str, np.ndarray], X_WG: np.ndarray, free: set[str]) -> str:
    """The free part whose surface is nearest the TCP (the fingers close on it)."""
    def distance(name: str) -> float:
        X = poses[name]
        p = np.linalg.inv(X) @ np.append(X_WG[:3, 3], 1.0)
        _, d, _ = cell.parts[name].mesh.nearest.on_surface(p[None, :3])
        return float(d[0])
    return min(sorted(free), key=distance)


def replay_part_poses(cell: Cell, outcome) -> dict[str, np.ndarray]:
    """Part poses X_WP after the run, from the reported joint states at the gripper events only."""
    robot = cell.robot
    poses = {k: np.asarray(v) for k, v in outcome.plan.initial_poses.items()}
    held: dict[str, tuple[str, np.ndarray]] = {}
    for event in outcome.report.states_at_gripper:
        q = robot.q_from_named(dict(zip(event["names"], event["positions"])), base=cell.q_rest)
        arm = Arm(event["arm"])
        X_WG = robot.fk_tcp(arm, q)
        if event["command"] == "close":
            part = grasped_part(cell, poses, X_WG, set(poses) - {p for p, _ in held.values()})
            held[arm.value] = (part, np.linalg.inv(X_WG) @ poses[part])
        elif arm.value in held:
            part, X_GP = held.pop(arm.value)
            poses[part] = X_WG @ X_GP
    return poses
