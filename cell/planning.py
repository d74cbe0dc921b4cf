"""Plan on a cell: build the planner's problem from the cell file, plan, and time the motions."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cell.build import Cell
from cell.info import grasp_cache, grasp_settings
from planner.cache import cached_grasps
from planner.grasps import GraspError, empty_grasp_set
from planner.integrated import AssemblyProblem, PlannerOptions, plan_assembly
from planner.level_cache import AssemblyLevelCache
from planner.motion import MotionOptions
from planner.plan import PlanResult
from planner.reach_cache import ReachCache


def planner_options(cell: Cell, time_limit_s: float | None = None, handover: bool | None = None) -> PlannerOptions:
    """The integrated planner's options from the cell file (`handover` overrides planning.handover)."""
    c = cell.config
    return PlannerOptions(
        handover=c.planning.handover if handover is None else handover,
        seed=c.planning.seed, time_limit_s=time_limit_s or c.planning.time_limit_s,
        assembly_xy_m=tuple(c.assembly.position_xy_m), retract_distance_m=c.assembly.retract_distance_m,
        stability_ratio=c.planning.stability_ratio, approach_distance_m=c.planning.approach_distance_m,
        lift_distance_m=c.planning.lift_distance_m,
        regrasp_positions_xy_m=tuple(tuple(p) for p in c.regrasp.positions_xy_m), yaw_count=c.regrasp.yaw_count,
        motion=MotionOptions(time_limit_s=c.planning.motion_time_limit_s, clearance_m=c.planning.clearance_m,
                             seed=c.planning.seed),
        timing=timing_caps(cell),
    )


def build_problem(cell: Cell, initial_poses: dict[str, np.ndarray] | None = None,
                  X_AB: np.ndarray | None = None, q_start: np.ndarray | None = None) -> AssemblyProblem:
    """The planner's plain inputs: parts, their grasps (cached on disk), poses and the start configuration
    (`q_start`, planner order; default the cell's rest pose)."""
    cache = grasp_cache(cell)
    grasps, notes = {}, {}
    for name, part in cell.parts.items():
        try:
            grasps[name] = cached_grasps(part, cell.gripper, grasp_settings(cell), cache=cache)
        except GraspError as exc:      # e.g. a part wider than the stroke: the plan is infeasible, not bad input
            grasps[name], notes[name] = empty_grasp_set(), str(exc)
    return AssemblyProblem(
        robot=cell.robot, world=cell.world, parts=cell.parts, grasps=grasps,
        X_AB=cell.relative_pose() if X_AB is None else X_AB,
        initial_poses=cell.initial_poses() if initial_poses is None else initial_poses,
        q_start=cell.q_rest if q_start is None else q_start, table_height_m=cell.config.table.height_m,
        level_cache=AssemblyLevelCache(cache.directory) if cache is not None else None,
        reach_cache=ReachCache(cache.directory) if cache is not None else None, grasp_notes=notes)


def build_sequence_problem(cell: Cell, initial_poses: dict[str, np.ndarray] | None = None,
                           assembled_poses: dict[str, np.ndarray] | None = None):
    """The sequence planner's plain inputs for a cell of three or more parts."""
    from planner.sequence import SequenceProblem

    cache = grasp_cache(cell)
    grasps = {name: cached_grasps(part, cell.gripper, grasp_settings(cell), cache=cache)
              for name, part in cell.parts.items()}
    return SequenceProblem(
        robot=cell.robot, world=cell.world, parts=cell.parts, grasps=grasps,
        assembled_poses=cell.assembled_poses() if assembled_poses is None else assembled_poses,
        initial_poses=cell.initial_poses() if initial_poses is None else initial_poses,
        q_start=cell.q_rest, table_height_m=cell.config.table.height_m)


def plan_cell(cell: Cell, initial_poses: dict[str, np.ndarray] | None = None, X_AB: np.ndarray | None = None,
              time_limit_s: float | None = None, handover: bool | None = None,
              q_start: np.ndarray | None = None) -> PlanResult:
    """Integrated plan for the cell's parts from the given (or the cell file's) initial poses and start q (two
    parts); with three or more parts the sequence search chooses the order too (from the rest pose)."""
    options = planner_options(cell, time_limit_s, handover)
    if len(cell.part_names) > 2:
        from planner.sequence import plan_sequence
        return plan_sequence(build_sequence_problem(cell, initial_poses), options)
    return plan_assembly(build_problem(cell, initial_poses, X_AB, q_start), options)


def timing_caps(cell: Cell):
    """The timing caps from the cell file (robot planning caps, TCP speeds, gripper times, control rate)."""
    from planner.plan_timing import TimingCaps

    c = cell.config
    return TimingCaps(velocity_rad_s=c.robot.planning_velocity_rad_s,
                      acceleration_rad_s2=c.robot.planning_acceleration_rad_s2,
                      jerk_rad_s3=c.robot.planning_jerk_rad_s3, cartesian_speed_m_s=c.timing.cartesian_speed_m_s,
                      insertion_speed_m_s=c.timing.insertion_speed_m_s, open_time_s=c.gripper.open_time_s,
                      close_time_s=c.gripper.close_time_s, control_rate_hz=c.timing.control_rate_hz)


def time_and_check(cell: Cell, plan: PlanResult, check: bool = False):
    """Time a solved plan in place (plan.timed) and, with `check`, validate it densely; returns the report."""
    from planner.plan_timing import plan_checker, robot_limits, time_plan
    from planner.trajectory import JointState
    from planner.validate import validate_plan

    caps = timing_caps(cell)
    timed = time_plan(plan, cell.robot, caps)
    plan.timed = timed.to_dict()
    plan.stats["cycle_time_s"] = timed.cycle_time_s
    if not check:
        return timed, None
    report = validate_plan(timed, robot_limits(cell.robot, caps),
                           start=JointState(tuple(cell.robot.joint_names), np.asarray(plan.q_start)),
                           check_jerk=False, in_collision=plan_checker(plan, cell.robot, cell.world))
    # the bridge's own admission rules too: a plan that passes the check is one the robot side accepts
    bridge = bridge_violations(cell, timed, np.asarray(plan.q_start))
    if bridge:
        report = replace(report, violations=tuple(report.violations) + tuple(bridge))
    return timed, report


def bridge_violations(cell: Cell, timed, q_start: np.ndarray) -> list:
    """Every reason the cell's bridge would refuse a trajectory of the timed plan (drivers.validation's rules)."""
    from cell.execute import to_driver_trajectory
    from drivers.limits import CONTROLLER_ORDER, RobotLimits
    from drivers.messages import trajectory_to_msg
    from drivers.validation import Tolerances, trajectory_violations
    from planner.validate import Violation

    d = cell.config.driver
    limits = RobotLimits.from_urdf(cell.config.robot.urdf, acceleration=d.hard_acceleration_rad_s2,
                                   joint_names=CONTROLLER_ORDER)
    q = {n: float(v) for n, v in zip(cell.robot.joint_names, q_start)}
    out = []
    for motion in timed.motions:
        traj = motion.trajectory
        now = np.array([q.get(n, 0.0) for n in limits.names])
        msg = trajectory_to_msg(to_driver_trajectory(traj), "check")
        for v in trajectory_violations(msg, limits, now, np.zeros(len(limits.names)), Tolerances()):
            out.append(Violation(f"bridge:{v.kind}", traj.name, v.joint, v.time_s, float(v.value or 0.0),
                                 float(v.limit or 0.0), v.message))
        q.update({n: float(x) for n, x in zip(traj.joint_names, traj.q[-1])})
    return out


def plan_summary(plan: PlanResult) -> dict:
    """What a person wants to know about a plan, as a small dict."""
    rejected = [t for t in plan.trace if t.outcome == "rejected"]
    failed = [t for t in plan.trace if t.outcome in ("failed", "repair")]
    return {
        "status": plan.status.value, "reason": plan.reason, "base": plan.base,
        "base_placement": plan.base_placement_id, "candidate": plan.candidate_index,
        "parts": {k: {"arm": p.arm.value, "regrasps": p.regrasps, "grasps": p.grasp_ids, "handovers": p.handovers,
                      "arms": [a.value for a in p.arms] or [p.arm.value] * len(p.grasp_ids),
                      "placements": [s for i, s in enumerate(p.placements) if i == 0 or s != p.placements[i - 1]]}
                  for k, p in plan.parts.items()},
        "segments": len(plan.segments),
        "candidates_rejected": len(rejected), "motion_failures": len(failed),
        "planning_time_s": round(plan.timings_s.get("total", 0.0), 3),
        "cycle_time_s": None if plan.stats.get("cycle_time_s") is None else round(plan.stats["cycle_time_s"], 2),
        "blocker": plan.blocker,
        **({} if plan.sequence is None else {"sequence": sequence_summary(plan.sequence)}),
    }


def sequence_summary(seq: dict) -> dict:
    """The order chosen, the orders tried (with why each failed) and the orders the sequence level rejected."""
    return {"order": seq.get("order"), "orders_tried": seq.get("orders_tried", 0),
            "tried": [{"order": t["order"], "placement_id": t["placement_id"], "outcome": t["outcome"],
                       "reason": t["reason"]} for t in seq.get("tried", [])],
            "rejected": seq.get("rejected", [])}


def format_plan_summary(s: dict) -> str:
    lines = [f"plan {s['status']}: {s['reason']}"]
    if s["status"] == "solved":
        lines.append(f"  base {s['base']} in placement {s['base_placement']} (candidate {s['candidate']})")
        for name, p in s["parts"].items():
            arms = [a for i, a in enumerate(p["arms"]) if i == 0 or a != p["arms"][i - 1]] or [p["arm"]]
            hands = " -> ".join(arms) + " arm" + (f" ({p['handovers']} hand-over(s))" if p["handovers"] else "")
            lines.append(f"  {name:<6} {hands}, {p['regrasps']} regrasp(s), via {' -> '.join(p['placements'])}")
        lines.append(f"  {s['segments']} motion segments; {s['candidates_rejected']} candidates rejected, "
                     f"{s['motion_failures']} motion failures repaired")
        if s["cycle_time_s"] is not None:
            lines.append(f"  robot cycle time {s['cycle_time_s']} s")
    if "sequence" in s:
        q = s["sequence"]
        if q["order"]:
            lines.append(f"  order {' -> '.join(q['order'])} ({q['orders_tried']} order(s) tried)")
        for t in q["tried"]:
            lines.append(f"  tried ({', '.join(t['order'])}) placement {t['placement_id']}: {t['outcome']}"
                         + (f": {t['reason']}" if t["reason"] else ""))
        for r in q["rejected"]:
            lines.append(f"  rejected ({', '.join(r['order'])}) base {r['base']} placement {r['placement_id']}: "
                         f"{r['reason']}")
    lines.append(f"  planning time {s['planning_time_s']} s")
    return "\n".join(lines)
