"""Time a plan: its geometric segments become toppra/ruckig trajectories of the moving arm, with gripper events.

Free motions (transit, carry) are time-optimal under the joint caps; linear ones (approach, lift, descend,
insert, retract) also under a TCP speed cap (the insertion has its own, slower one). Every segment starts and
ends at rest; the gripper acts between them. A free motion's few waypoints are first densified to at most
`waypoint_step_rad` per joint, so the spline through them stays close to the collision-checked polyline (with
3 waypoints it strayed 0.34 rad; with 0.05 rad steps it stays within about 0.01 rad). The integrated search
times every motion it plans and checks its timed samples (`first_collision` on `covering_samples`: every
configuration passed through within half the joint gap of a checked one, as checking every sample gives at the
velocity cap), so a solved plan's trajectories are the checked ones; `plan_checker` checks every sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from planner.collision import CollisionWorkspace, CollisionWorld
from planner.motion import interpolate_path
from planner.plan import MotionSegment, PlanResult, SegmentKind
from planner.robot import RobotModel
from planner.timing import GripperAction, Segment, TimingOptions, time_segment, time_segments
from planner.trajectory import GripperCommand, JointLimits, JointState, PathKind, TimedPlan, TimedTrajectory


@dataclass(frozen=True)
class TimingCaps:
    """Planning caps: joint velocity/acceleration/jerk (scalars for every joint), TCP speeds, gripper times."""

    velocity_rad_s: float = 1.0
    acceleration_rad_s2: float = 1.5
    jerk_rad_s3: float | None = 15.0
    cartesian_speed_m_s: float = 0.10
    insertion_speed_m_s: float = 0.05
    open_time_s: float = 0.5
    close_time_s: float = 0.5
    control_rate_hz: float = 200.0
    waypoint_step_rad: float = 0.05   # free motions' waypoints densified to this joint step before the spline


def robot_limits(robot: RobotModel, caps: TimingCaps) -> JointLimits:
    """Per-joint limits for timing: the URDF's position limits, the caps clipped to the URDF's hard maxima."""
    n = robot.nq
    velocity = np.minimum(np.full(n, caps.velocity_rad_s), robot.velocity_limit)
    jerk = None if caps.jerk_rad_s3 is None else np.full(n, caps.jerk_rad_s3)
    return JointLimits(tuple(robot.joint_names), robot.lower.copy(), robot.upper.copy(), velocity,
                       np.full(n, caps.acceleration_rad_s2), jerk)


def segment_name(i: int, seg: MotionSegment) -> str:
    """The timed motion's name: index, kind and arm, unique within a plan."""
    return f"{i:02d}-{seg.kind.value}-{seg.arm.value}"


def timing_segment(name: str, seg: MotionSegment, robot: RobotModel, caps: TimingCaps) -> Segment:
    """One plan segment as a timing segment of the moving arm's joints (free motions densified)."""
    idx = robot.arm_indices[seg.arm]
    names = tuple(robot.joint_names[j] for j in idx)
    if seg.kind.linear:
        tcp = np.array([robot.fk_tcp(seg.arm, q)[:3, 3] for q in seg.path])
        speed = caps.insertion_speed_m_s if seg.kind is SegmentKind.INSERT else caps.cartesian_speed_m_s
        return Segment(name, names, np.asarray(seg.path)[:, idx], PathKind.CARTESIAN, tcp, speed)
    path = interpolate_path(np.asarray(seg.path)[:, idx], caps.waypoint_step_rad)[0]
    return Segment(name, names, path, PathKind.JOINT)


def time_motion(seg: MotionSegment, robot: RobotModel, caps: TimingCaps, name: str = "motion") -> TimedTrajectory:
    """The timed trajectory of one plan segment, exactly as `time_plan` times it (rest to rest)."""
    return time_segment(timing_segment(name, seg, robot, caps), robot_limits(robot, caps),
                        TimingOptions(control_rate_hz=caps.control_rate_hz))


def covering_samples(q: np.ndarray, max_gap_rad: float) -> np.ndarray:
    """Indices of samples of the path q (N, n) to check: the first, the last, and in between consecutive ones at
    most `max_gap_rad` apart along the sample polyline (L-inf joint arc length, rad); a step longer than the gap
    on its own puts both its ends in."""
    q = np.asarray(q, dtype=float)
    if len(q) <= 2:
        return np.arange(len(q))
    s = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(q, axis=0)).max(axis=1))])
    picked, i, last = [0], 0, len(q) - 1
    while i < last:
        i = max(int(np.searchsorted(s, s[i] + max_gap_rad, side="right")) - 1, i + 1)
        picked.append(i)
    return np.asarray(picked)


def first_collision(ws: CollisionWorkspace, seg: MotionSegment, traj: TimedTrajectory,
                    robot: RobotModel, max_gap_rad: float | None = None) -> tuple[float, str] | None:
    """(time s, colliding pairs) of the first timed sample of `seg` that collides in `ws` as set up, or None.

    With `max_gap_rad`, only the samples of `covering_samples` are checked, so every configuration the trajectory
    passes through (its samples and the straight steps between them) lies within max_gap_rad / 2 (L-inf, rad) of
    a checked one. Checking every sample at the control rate gives exactly that with max_gap_rad = the joint
    velocity cap / the control rate (at the cap, consecutive samples are that far apart): the same guarantee,
    without re-checking the many samples of the slow parts (starts, stops, Cartesian segments). On a hit, the
    skipped samples before it are checked too, so the time reported is that of the first colliding sample.
    """
    idx = robot.arm_indices[seg.arm]
    q = np.asarray(seg.path[0], dtype=float).copy()
    samples = np.asarray(traj.q, dtype=float)
    picked = np.arange(len(samples)) if max_gap_rad is None else covering_samples(samples, max_gap_rad)
    before = -1
    for k in picked:
        q[idx] = samples[k]
        if ws.in_collision(q):
            for j in range(before + 1, k + 1):   # the first colliding sample, maybe a skipped one
                q[idx] = samples[j]
                if ws.in_collision(q):
                    return float(traj.t[j]), str(ws.check(q))
        before = k
    return None


def timing_items(plan: PlanResult, robot: RobotModel, caps: TimingCaps) -> list[Segment | GripperAction]:
    """The plan's segments as timing segments (moving arm's joints only) and gripper actions, in order."""
    items: list[Segment | GripperAction] = []
    for i, seg in enumerate(plan.segments):
        if seg.gripper_before is not None:    # a hand-over's giver opens after the taker has closed
            items.append(_gripper_action(seg.arm, seg.gripper_before, caps))
        items.append(timing_segment(segment_name(i, seg), seg, robot, caps))
        if seg.gripper_after is not None:
            items.append(_gripper_action(seg.arm, seg.gripper_after, caps))
    return items


def _gripper_action(arm, command: str, caps: TimingCaps) -> GripperAction:
    """Open or close `arm`'s gripper, taking the cell's open or close time."""
    cmd = GripperCommand(command)
    return GripperAction(arm.value, cmd, caps.close_time_s if cmd is GripperCommand.CLOSE else caps.open_time_s)


def time_plan(plan: PlanResult, robot: RobotModel, caps: TimingCaps = TimingCaps()) -> TimedPlan:
    """Timed trajectories of every segment of a solved plan, starting from the plan's start configuration."""
    limits = robot_limits(robot, caps)
    start = JointState(tuple(robot.joint_names), np.asarray(plan.q_start))
    return time_segments(timing_items(plan, robot, caps), limits, TimingOptions(control_rate_hz=caps.control_rate_hz),
                         start=start)


def plan_checker(plan: PlanResult, robot: RobotModel, world: CollisionWorld) -> dict[str, Callable]:
    """Per timed-motion collision checks: each sets up the scene its segment was planned in, then checks q.

    The scene follows the plan's gripper actions: a part closed on rides in that hand (also while the other arm
    moves, as in a hand-over) until the hand opens; every arm's jaws stand at the opening of its last segment.
    The callables take the moving arm's joints (the timed trajectory's columns) and return the colliding pair
    names as a string, or None.
    """
    ws = world.workspace()
    checks: dict[str, Callable] = {}
    poses = {k: np.asarray(v) for k, v in plan.initial_poses.items()}
    holders: dict[str, dict] = {k: {} for k in poses}    # part -> {arm: X_GP} of the hands closed on it
    openings = {arm: robot.gripper.max_opening_m for arm in robot.arm_indices}
    for i, seg in enumerate(plan.segments):
        if seg.gripper_before == "open":
            for hands in holders.values():
                hands.pop(seg.arm, None)
        if seg.held:
            holders[seg.part] = {seg.arm: np.asarray(seg.X_GP)}
        openings[seg.arm] = seg.opening_m
        # a part held by two hands rides in the one that is not about to let go (the one that closed last)
        held = [(name, *list(hands.items())[-1]) for name, hands in holders.items() if hands]
        scene = {k: v.copy() for k, v in poses.items() if not holders[k]}
        base_q = np.asarray(seg.path[0], dtype=float).copy()
        idx = robot.arm_indices[seg.arm]

        def check(q_arm, scene=scene, held=held, base_q=base_q, idx=idx, jaws=dict(openings),
                  touching=seg.kind.touching):
            for name, X in scene.items():
                ws.place_part(name, X)
            for name, arm, X_GP in held:
                ws.attach_part(name, arm, X_GP)
            for arm, opening in jaws.items():
                ws.set_opening(arm, opening)
            ws.set_touching(touching)
            q = base_q.copy()
            q[idx] = q_arm
            report = ws.check(q) if ws.in_collision(q) else None
            return None if report is None else str(report)

        checks[segment_name(i, seg)] = check
        X_WG_end = robot.fk_tcp(seg.arm, seg.path[-1])
        if seg.gripper_after == "close" and seg.part is not None and seg.X_GP is not None:
            holders[seg.part][seg.arm] = np.asarray(seg.X_GP)
        elif seg.gripper_after == "open" and seg.part is not None and seg.arm in holders[seg.part]:
            X_GP = holders[seg.part].pop(seg.arm)
            if not holders[seg.part]:
                poses[seg.part] = X_WG_end @ X_GP
    return checks
