"""The integrated planner's inputs: the assembly problem (robot, world, parts, grasps, poses) and its options."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.accessible import AccessSettings
from planner.assembly import AssemblySettings
from planner.cartesian import LinearOptions
from planner.collision import CollisionWorld
from planner.errors import PlannerError
from planner.grasps import GraspSet
from planner.handover import HandoverSettings
from planner.motion import MotionOptions
from planner.parts import PartModel
from planner.plan_timing import TimingCaps
from planner.roadmap import RoadmapSettings
from planner.robot import Arm, RobotModel


@dataclass
class AssemblyProblem:
    """Plain inputs: robot, collision world, the two parts in order (A, B) with their free grasps, X_AB, poses."""

    robot: RobotModel
    world: CollisionWorld
    parts: dict[str, PartModel]
    grasps: dict[str, GraspSet]
    X_AB: np.ndarray
    initial_poses: dict[str, np.ndarray]
    q_start: np.ndarray
    table_height_m: float
    level_cache: object | None = None    # a planner.level_cache.AssemblyLevelCache, to reuse the assembly level
    reach_cache: object | None = None    # a planner.reach_cache.ReachCache, to reuse grasps' IK across processes
    grasp_notes: dict[str, str] = field(default_factory=dict)   # why a part's grasp set is empty
    # parts that do not move in this search (name -> X_WP), obstacles for every motion: in a sequence step the
    # placed subassembly (the base among them stays at its goal) and the parts still waiting on the table
    fixed_parts: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class PlannerOptions:
    """Knobs of the integrated planner (m, rad, s)."""

    seed: int = 0
    time_limit_s: float = 30.0
    assembly_xy_m: tuple[float, float] = (0.45, 0.0)
    retract_distance_m: float = 0.05
    stability_ratio: float = 0.1
    approach_distance_m: float = 0.06
    lift_distance_m: float = 0.08
    regrasp_positions_xy_m: tuple[tuple[float, float], ...] = ((0.40, 0.0),)
    yaw_count: int = 8
    arms: tuple[Arm, ...] = (Arm.RIGHT, Arm.LEFT)
    max_repairs_per_graph: int = 40
    layer_chunk: int = 16            # intermediate poses evaluated per lazy expansion of a regrasp graph
    # hand-overs between the arms (planner.handover): when no arm alone can move a part, or they are cheaper
    handover: bool = True
    handover_cost: float = 8.0       # graph weight of one hand-over on top of both arms' joint distances
    handover_positions_xy_m: tuple[tuple[float, float], ...] = ((0.40, 0.0),)
    handover_height_m: float = 0.25  # the part's origin above the table top at a hand-over
    handover_chunk: int = 3          # hand-over poses evaluated per lazy expansion of a two-arm graph
    motion: MotionOptions = field(default_factory=MotionOptions)
    roadmap: RoadmapSettings | None = field(default_factory=RoadmapSettings)   # None: straight line, else RRT
    linear: LinearOptions = field(default_factory=LinearOptions)
    # every planned motion is timed with these caps and its timed samples checked inside the search (None: not)
    timing: TimingCaps | None = field(default_factory=TimingCaps)

    def __post_init__(self) -> None:
        positive = ("time_limit_s", "retract_distance_m", "approach_distance_m", "lift_distance_m")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise PlannerError(f"PlannerOptions.{name} = {value!r}: must be finite and > 0")
        if not (np.isfinite(self.stability_ratio) and self.stability_ratio >= 0):
            raise PlannerError(f"PlannerOptions.stability_ratio = {self.stability_ratio!r}: must be finite and >= 0")
        if not (np.isfinite(self.handover_cost) and self.handover_cost >= 0) or self.handover_chunk < 1:
            raise PlannerError(f"PlannerOptions: handover_cost = {self.handover_cost!r} must be finite and >= 0, "
                               f"handover_chunk = {self.handover_chunk} >= 1")
        if self.yaw_count < 1 or self.max_repairs_per_graph < 1 or self.layer_chunk < 1:
            raise PlannerError(f"PlannerOptions: yaw_count = {self.yaw_count}, max_repairs_per_graph = "
                               f"{self.max_repairs_per_graph} and layer_chunk = {self.layer_chunk} must be >= 1")
        HandoverSettings(positions_xy_m=self.handover_positions_xy_m, height_above_table_m=self.handover_height_m)
        if not self.arms or any(not isinstance(a, Arm) for a in self.arms):
            raise PlannerError(f"PlannerOptions.arms = {self.arms!r}: a non-empty tuple of {list(Arm)}")

    def access_settings(self) -> AccessSettings:
        """The grasp-accessibility settings these options imply."""
        return AccessSettings(approach_distance_m=self.approach_distance_m)

    def assembly_settings(self, q_rest: np.ndarray) -> AssemblySettings:
        """The assembly level's settings these options imply, with the robot resting at q_rest (rad)."""
        return AssemblySettings(assembly_xy_m=self.assembly_xy_m, retract_distance_m=self.retract_distance_m,
                                stability_ratio=self.stability_ratio, q_rest=q_rest, access=self.access_settings())

