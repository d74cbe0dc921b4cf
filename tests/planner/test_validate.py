"""The trajectory validator catches what a controller must never receive, and names where it is."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.timing import Segment, join, time_segment, time_segments
from planner.trajectory import (
    GripperCommand, GripperEvent, JointLimits, JointState, PlannedTrajectory, TimedPlan, TimedTrajectory,
)
from planner.validate import TrajectoryInvalidError, validate_plan, validate_trajectory

NAMES = ("LARM_JOINT0", "LARM_JOINT1", "LARM_JOINT2")
LIMITS = JointLimits(NAMES, [-1.5, -2.4, -2.7], [1.5, 1.0, 0.0], [1.0, 1.0, 1.0], [1.5, 1.5, 1.5], [15.0] * 3)
Q0 = np.array([0.0, -0.5, -1.0])


def ruckig_move(name: str = "move") -> TimedTrajectory:
    """A real jerk-limited trajectory from ruckig, from rest at Q0."""
    return dataclasses.replace(join(JointState(NAMES, Q0), Q0 + [0.4, 0.3, -0.5], LIMITS), name=name)


def toppra_move(name: str = "free", W: np.ndarray | None = None) -> TimedTrajectory:
    """A real toppra trajectory through three waypoints."""
    W = np.array([Q0, Q0 + [0.3, 0.2, -0.2], Q0 + [0.5, -0.1, -0.4]]) if W is None else W
    return time_segment(Segment(name, NAMES, W), LIMITS)


def with_arrays(traj, **arrays):
    """Copy of traj with some of t/q/qd/qdd replaced."""
    return dataclasses.replace(traj, **arrays)


def checks(report) -> set[tuple[str, str | None]]:
    return {(v.check, v.joint) for v in report.violations}


def test_real_trajectories_pass():
    assert validate_trajectory(ruckig_move(), LIMITS, check_jerk=True).ok
    assert validate_trajectory(toppra_move(), LIMITS).ok


def test_nan_is_reported_not_propagated():
    traj = ruckig_move()
    q = traj.q.copy()
    q[10, 1] = np.nan
    report = validate_trajectory(with_arrays(traj, q=q), LIMITS)
    assert not report.ok and report.violations[0].check == "finite"
    assert "sample 10" in report.violations[0].detail


def test_time_must_start_at_zero_and_increase():
    traj = ruckig_move()
    t = traj.t.copy()
    t[5] = t[4]
    assert ("time", None) in checks(validate_trajectory(with_arrays(traj, t=t), LIMITS))
    assert ("time", None) in checks(validate_trajectory(with_arrays(traj, t=traj.t + 0.1), LIMITS))


def test_too_fast_is_caught_per_joint():
    """The same path played 25 % faster breaks the velocity and acceleration limits of the joint that bound it."""
    traj = toppra_move()
    fast = with_arrays(traj, t=traj.t * 0.75, qd=traj.qd / 0.75, qdd=traj.qdd / 0.75**2)
    report = validate_trajectory(fast, LIMITS)
    assert {"velocity", "acceleration", "mean velocity between samples"} & {c for c, _ in checks(report)}
    worst = max(report.violations, key=lambda v: v.value / v.limit)
    assert worst.joint in NAMES and worst.value > worst.limit
    with pytest.raises(TrajectoryInvalidError, match=rf"segment 'free' joint {worst.joint}"):
        report.raise_if_failed()


def test_position_jump_between_samples_is_caught():
    """A 2 mrad step in q with smooth sampled velocities is a jump the controller would execute as a jerk."""
    traj = ruckig_move()
    q = traj.q.copy()
    q[40:, 2] += 0.002
    report = validate_trajectory(with_arrays(traj, q=q), LIMITS)
    assert ("position step inconsistent with velocity", "LARM_JOINT2") in checks(report)
    assert all(v.joint == "LARM_JOINT2" for v in report.violations)


def test_position_limits():
    traj = ruckig_move()
    q = traj.q.copy()
    q[:, 2] += 1.2  # LARM_JOINT2 upper limit is 0 rad
    assert ("position above upper limit", "LARM_JOINT2") in checks(validate_trajectory(with_arrays(traj, q=q), LIMITS))


def test_jerk_checked_only_when_asked():
    """toppra's constant-acceleration pieces step in acceleration: fine by default, a violation under a jerk limit."""
    traj = toppra_move()
    assert validate_trajectory(traj, LIMITS).ok
    report = validate_trajectory(traj, LIMITS, check_jerk=True)
    assert "mean jerk between samples" in {c for c, _ in checks(report)}


def test_collision_recheck_reports_first_hit():
    """The callable sees every sample's q; a hit names the pair and the time."""
    traj = ruckig_move()
    in_collision = lambda q: "LARM_JOINT5_Link--table" if q[2] < -1.3 else None  # noqa: E731
    report = validate_trajectory(traj, LIMITS, in_collision=in_collision)
    (hit,) = report.violations
    first = int(np.argmax(traj.q[:, 2] < -1.3))
    assert hit.check == "collision" and "LARM_JOINT5_Link--table" in hit.detail
    assert hit.t_s == pytest.approx(traj.t[first]) and hit.value == np.count_nonzero(traj.q[:, 2] < -1.3)
    assert validate_trajectory(traj, LIMITS, in_collision=lambda q: None).ok


def test_plan_continuity_and_timeline():
    first = toppra_move("first")
    second = toppra_move("second", np.array([first.q[-1], first.q[-1] + [0.2, 0.1, -0.1]]))
    good = TimedPlan(200.0, (PlannedTrajectory(0.0, first), PlannedTrajectory(first.duration + 0.5, second)),
                     (GripperEvent("left", GripperCommand.CLOSE, first.duration, 0.5),))
    assert validate_plan(good, LIMITS).ok

    shifted = with_arrays(second, q=second.q + [0.0, 0.001, 0.0])
    bad = dataclasses.replace(good, motions=(good.motions[0], PlannedTrajectory(first.duration + 0.5, shifted)))
    assert ("position continuity", "LARM_JOINT1") in checks(validate_plan(bad, LIMITS))

    overlap = dataclasses.replace(good, motions=(good.motions[0], PlannedTrajectory(first.duration, second)))
    assert "timeline overlap" in {c for c, _ in checks(validate_plan(overlap, LIMITS))}


def test_plan_start_state_and_moving_end():
    """A plan must start where the robot is, and may not end (or pause) with a joint still moving."""
    traj = ruckig_move()
    elsewhere = JointState(NAMES, Q0 + [0.0, 0.0, 0.01])
    plan = TimedPlan(200.0, (PlannedTrajectory(0.0, traj),))
    assert ("position continuity", "LARM_JOINT2") in checks(validate_plan(plan, LIMITS, start=elsewhere))
    cut = with_arrays(traj, t=traj.t[:50], q=traj.q[:50], qd=traj.qd[:50], qdd=traj.qdd[:50])
    report = validate_plan(TimedPlan(200.0, (PlannedTrajectory(0.0, cut),)), LIMITS)
    assert "velocity continuity" in {c for c, _ in checks(report)}


def test_collision_callables_per_motion():
    """A mapping gives each motion its own checker (e.g. a carry with the part attached)."""
    q1, q2 = Q0 + [0.3, 0.2, -0.2], Q0 + [0.5, -0.1, -0.4]
    plan = time_segments([Segment("reach", NAMES, np.array([Q0, q1])), Segment("carry", NAMES, np.array([q1, q2]))],
                         LIMITS)
    report = validate_plan(plan, LIMITS, in_collision={"carry": lambda q: "part--block"})
    assert [(v.check, v.segment) for v in report.violations] == [("collision", "carry")]
