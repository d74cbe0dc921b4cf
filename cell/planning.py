"""Plan on a cell: build the planner's problem from the cell file, plan, and time the motions."""

from __future__ import annotations

import numpy as np

from cell.build import Cell
from cell.info import grasp_cache, grasp_settings
from planner.cache import cached_grasps
from planner.integrated import AssemblyProblem, PlannerOptions, plan_assembly
from planner.motion import MotionOptions
from planner.plan import PlanResult


def planner_options(cell: Cell, time_limit_s: float | None = None) -> PlannerOptions:
    """The integrated planner's options from the cell file."""
    c = cell.config
    return PlannerOptions(
        seed=c.planning.seed, time_limit_s=time_limit_s or c.planning.time_limit_s,
        assembly_xy_m=tuple(c.assembly.position_xy_m), retract_distance_m=c.assembly.retract_distance_m,
        stability_ratio=c.planning.stability_ratio, approach_distance_m=c.planning.approach_distance_m,
        lift_distance_m=c.planning.lift_distance_m,
        regrasp_positions_xy_m=tuple(tuple(p) for p in c.regrasp.positions_xy_m), yaw_count=c.regrasp.yaw_count,
        motion=MotionOptions(time_limit_s=c.planning.motion_time_limit_s, clearance_m=c.planning.clearance_m,
                             seed=c.planning.seed),
    )


def build_problem(cell: Cell, initial_poses: dict[str, np.ndarray] | None = None,
                  X_AB: np.ndarray | None = None) -> AssemblyProblem:
    """The planner's plain inputs: parts, their grasps (cached on disk), poses and the start configuration."""
    grasps = {name: cached_grasps(part, cell.gripper, grasp_settings(cell), cache=grasp_cache(cell))
              for name, part in cell.parts.items()}
    return AssemblyProblem(
        robot=cell.robot, world=cell.world, parts=cell.parts, grasps=grasps,
        X_AB=cell.relative_pose() if X_AB is None else X_AB,
        initial_poses=cell.initial_poses() if initial_poses is None else initial_poses,
        q_start=cell.q_rest, table_height_m=cell.config.table.height_m)


def plan_cell(cell: Cell, initial_poses: dict[str, np.ndarray] | None = None, X_AB: np.ndarray | None = None,
              time_limit_s: float | None = None) -> PlanResult:
    """Integrated plan for the cell's parts from the given (or the cell file's) initial poses."""
    return plan_assembly(build_problem(cell, initial_poses, X_AB), planner_options(cell, time_limit_s))
