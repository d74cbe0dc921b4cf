"""Time parameterization with real toppra and ruckig: limits hold densely, time-optimality, safe stop, bad input."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st
from ruckig import ControlInterface, InputParameter, Ruckig, Trajectory

from planner.errors import PlannerError
from planner.gripper import GripperSpec
from planner.robot import Arm, RobotModel
from planner.timing import (
    GripperAction, Segment, TimingOptions, join, min_time_velocity_only, safe_stop, stop_duration, time_segment,
    time_segments,
)
from planner.trajectory import GripperCommand, JointLimits, JointState, PathKind, TimedPlan, TimingError
from planner.validate import validate_plan, validate_trajectory

# Nextage Open right arm (kinematics.yaml: URDF position limits, MoveIt velocity 1.0 rad/s, acceleration 1.5 rad/s²);
# no jerk limit is published, 15 rad/s³ is our choice for the ruckig tests.
RARM = tuple(f"RARM_JOINT{i}" for i in range(6))
LOWER = np.array([-1.53589, -2.44346, -2.75762, -2.87979, -1.74533, -2.84489])
UPPER = np.array([1.53589, 1.0472, 0.0, 1.8326, 1.74533, 2.84489])
LIMITS = JointLimits(RARM, LOWER, UPPER, np.full(6, 1.0), np.full(6, 1.5), np.full(6, 15.0))


def planner_like_path(seed: int, n: int = 6, step: float = 0.4) -> np.ndarray:
    """A simplified-OMPL-like path: n waypoints a random walk of up to `step` rad per joint, inside the limits."""
    rng = np.random.default_rng(seed)
    W = [0.5 * (LOWER + UPPER) + rng.uniform(-0.4, 0.4, 6)]
    for _ in range(n - 1):
        W.append(np.clip(W[-1] + rng.uniform(-step, step, 6), LOWER + 0.1, UPPER - 0.1))
    return np.array(W)


def cartesian_segment(scale: float = 1.0) -> tuple[Segment, np.ndarray]:
    """A 20-waypoint straight joint move whose 'TCP' is a fixed linear map of q (so its speed is exactly A @ qd)."""
    A = np.random.default_rng(7).normal(size=(3, 6)) * 0.2  # m per rad
    q0 = 0.5 * (LOWER + UPPER)
    W = np.linspace(q0, q0 + scale * np.array([0.1, -0.2, 0.15, 0.05, 0.1, -0.1]), 20)
    return Segment("insert", RARM, W, PathKind.CARTESIAN, W @ A.T, 0.05), A


@pytest.mark.parametrize("seed", range(6))
def test_segment_meets_limits_when_sampled_densely(seed):
    """Sampled at 2 kHz (10x the control rate) the toppra result stays within every limit and follows the path."""
    W = planner_like_path(seed)
    traj = time_segment(Segment(f"free{seed}", RARM, W), LIMITS, TimingOptions(control_rate_hz=2000.0))
    report = validate_trajectory(traj, LIMITS)
    assert report.ok, report.violations
    np.testing.assert_allclose(traj.q[0], W[0], atol=1e-9)
    np.testing.assert_allclose(traj.q[-1], W[-1], atol=1e-9)
    assert np.abs(traj.qd[[0, -1]]).max() < 1e-9  # rest to rest
    # time-optimal means some joint actually reaches (close to) its limit, not a timid profile
    assert max(np.abs(traj.qd).max() / 1.0, np.abs(traj.qdd).max() / 1.5) > 0.95


def test_overshoot_between_gridpoints_is_refined_away(caplog):
    """With no margin toppra overshoots between gridpoints; the dense check re-solves until the limits hold."""
    options = TimingOptions(limit_margin=1.0, control_rate_hz=2000.0)
    with caplog.at_level(logging.DEBUG, logger="planner.timing"):
        trajs = [time_segment(Segment(f"s{seed}", RARM, planner_like_path(seed)), LIMITS, options) for seed in range(6)]
    assert "refining the grid" in caplog.text  # the overshoot is real, and was handled
    for traj in trajs:
        assert validate_trajectory(traj, LIMITS).ok


def test_overshoot_without_refinements_left_raises():
    seeds_that_overshoot = []
    for seed in range(6):
        try:
            time_segment(Segment(f"s{seed}", RARM, planner_like_path(seed)), LIMITS,
                         TimingOptions(limit_margin=1.0, max_refinements=0))
        except TimingError as exc:
            assert f"'s{seed}': after 0 grid refinements the acceleration of RARM_JOINT" in str(exc)
            seeds_that_overshoot.append(seed)
    assert seeds_that_overshoot


def test_output_is_on_the_control_clock():
    """Samples are 1/200 s apart except the last, which lands exactly on the duration."""
    traj = time_segment(Segment("free", RARM, planner_like_path(1)), LIMITS)
    dt = np.diff(traj.t)
    np.testing.assert_allclose(dt[:-1], 0.005, atol=1e-12)
    assert 0.001 <= dt[-1] <= 0.006 + 1e-12


def test_velocity_halved_acceleration_quartered_doubles_duration():
    """Time-optimal scaling law: v/2 and a/4 make exactly the same motion twice as slow."""
    seg = Segment("free", RARM, planner_like_path(2))
    t_full = time_segment(seg, LIMITS).duration
    t_slow = time_segment(seg, LIMITS.scaled(0.5, 0.25)).duration
    assert t_slow / t_full == pytest.approx(2.0, rel=0.01)


def test_limits_halved_take_about_twice_as_long():
    """v/2 and a/2: a straight 2.5 rad move follows the trapezoid d/v + v/a (1.79x); a curved path lies between
    sqrt(2)x (acceleration-bound) and 2x (velocity-bound)."""
    q0 = 0.5 * (LOWER + UPPER)
    straight = Segment("straight", RARM, np.array([q0, q0 + np.array([0, 0, 0, 0, 0, 2.5])]))
    half = LIMITS.scaled(0.5, 0.5)
    t_full, t_half = time_segment(straight, LIMITS).duration, time_segment(straight, half).duration
    # toppra gets 97 % of the limits (margin), which scales both closed forms alike
    assert t_full == pytest.approx((2.5 / 1.0 + 1.0 / 1.5) / 0.97, rel=0.01)
    assert t_half / t_full == pytest.approx((2.5 / 0.5 + 0.5 / 0.75) / (2.5 / 1.0 + 1.0 / 1.5), rel=0.01)
    curved = Segment("free", RARM, planner_like_path(3, n=8, step=0.6))
    ratio = time_segment(curved, half).duration / time_segment(curved, LIMITS).duration
    assert math.sqrt(2) - 0.01 < ratio <= 2.0 + 0.01


def test_duration_is_not_below_the_velocity_only_bound():
    """No trajectory can beat following the path at the velocity caps alone (the benchmark's lower bound)."""
    seg = Segment("free", RARM, planner_like_path(4))
    bound = min_time_velocity_only(seg, LIMITS)
    duration = time_segment(seg, LIMITS).duration
    assert 0.5 < bound <= duration


def test_cartesian_segment_caps_tcp_speed():
    """A 5 cm/s insertion: the TCP never exceeds the cap and the move is slower than joint limits alone allow."""
    seg, A = cartesian_segment()
    traj = time_segment(seg, LIMITS, TimingOptions(control_rate_hz=1000.0))
    tcp_speed = np.linalg.norm(traj.qd @ A.T, axis=1)
    assert tcp_speed.max() <= 0.05 * (1 + 1e-6)
    assert tcp_speed.max() > 0.045
    length = np.linalg.norm(seg.tcp_positions[-1] - seg.tcp_positions[0])
    assert traj.duration >= length / 0.05
    joint_only = time_segment(Segment("free", RARM, seg.path), LIMITS)
    assert traj.duration > joint_only.duration
    assert validate_trajectory(traj, LIMITS).ok


def test_duplicate_waypoints_are_removed_with_a_log_line(caplog):
    """toppra issue #17: repeated waypoints give NaNs; they are dropped and the result stays finite."""
    W = planner_like_path(5)
    W_dup = np.insert(W, [2, 2, 4], W[[2, 2, 4]], axis=0)
    with caplog.at_level(logging.INFO, logger="planner.timing"):
        traj = time_segment(Segment("dup", RARM, W_dup), LIMITS)
    assert "removed 3 duplicated" in caplog.text
    assert validate_trajectory(traj, LIMITS).ok
    assert traj.duration == pytest.approx(time_segment(Segment("ref", RARM, W), LIMITS).duration, rel=1e-9)


@pytest.mark.parametrize(
    "path, match",
    [
        (np.zeros((1, 6)) - 0.5, r"'bad'.*at least 2 waypoints"),
        (np.full((4, 6), -0.5), r"'bad'.*same configuration"),
        (np.array([[0.0, 0, -0.5, 0, 0, 0], [0.0, 0, 0.3, 0, 0, 0]]), r"'bad'.*RARM_JOINT2 = 0\.3000.*outside"),
        (np.array([[0.0, 0, -0.5, 0, 0, 0], [np.nan, 0, -0.4, 0, 0, 0]]), r"'bad'.*RARM_JOINT0 is nan"),
        (np.zeros((3, 5)), r"'bad'.*\(N, 6\)"),
    ],
    ids=["single-waypoint", "all-same", "outside-limits", "nan", "wrong-dof"],
)
def test_bad_paths_raise_naming_segment_and_joint(path, match):
    with pytest.raises(TimingError, match=match):
        time_segment(Segment("bad", RARM, path), LIMITS)


def test_spline_leaving_joint_limits_is_reported():
    """Waypoints inside the limits whose spline overshoots an upper limit (RARM_JOINT2 <= 0) are refused."""
    W = np.tile(0.5 * (LOWER + UPPER), (4, 1))
    W[:, 2] = [-0.6, -0.001, -0.001, -0.6]
    W[:, 0] = [0.0, 0.3, 0.6, 0.9]
    with pytest.raises(TimingError, match=r"'peak'.*spline.*RARM_JOINT2"):
        time_segment(Segment("peak", RARM, W), LIMITS)


@pytest.mark.parametrize("field, value", [("velocity", 0.0), ("acceleration", -1.5), ("jerk", 0.0)])
def test_non_positive_limits_raise_naming_the_joint(field, value):
    kwargs = dict(names=RARM, lower=LOWER, upper=UPPER, velocity=np.full(6, 1.0), acceleration=np.full(6, 1.5),
                  jerk=np.full(6, 15.0))
    kwargs[field] = kwargs[field].copy()
    kwargs[field][3] = value
    with pytest.raises(PlannerError, match=rf"limits\.{field}\[RARM_JOINT3\].*> 0"):
        JointLimits(**kwargs)


def test_infeasible_parameterization_raises():
    """toppra's own failure (it would return None) becomes a TimingError naming the segment and joints."""
    names = RARM[:2]
    lim = JointLimits(names, LOWER[:2], UPPER[:2], np.full(2, 1e-6), np.full(2, 1e-13))
    W = np.array([[0.0, 0.0], [0.3, -0.2], [0.5, 0.4]])
    with pytest.raises(TimingError, match=r"'slow'.*no feasible time parameterization.*RARM_JOINT1"):
        time_segment(Segment("slow", names, W), lim)


def test_limits_in_the_wrong_unit_are_caught_by_the_duration_cap():
    """Degrees-per-second limits typed as millirad/s would give a days-long move: refused, with the limits shown."""
    with pytest.raises(TimingError, match=r"'slow' would take .* s \(> max_duration_s"):
        time_segment(Segment("slow", RARM, planner_like_path(0, n=2)), LIMITS.scaled(1e-3, 1e-6))


def test_unknown_joint_raises():
    with pytest.raises(TimingError, match=r"no limits for joint\(s\) \['LARM_JOINT9'\]"):
        time_segment(Segment("x", RARM[:5] + ("LARM_JOINT9",), planner_like_path(0)), LIMITS)


def demo_like_sequence() -> list[Segment | GripperAction]:
    """Approach, close, lift, carry, insert, open, retract: consecutive segments sharing their end waypoints."""
    carry = planner_like_path(11)
    approach = np.linspace(carry[0] + 0.08, carry[0], 12)
    lift = carry[:1] + np.linspace(0.0, 1.0, 10)[:, None] * np.array([0.0, 0.05, -0.05, 0.0, 0.02, 0.0])
    carry[0] = lift[-1]
    insert = np.linspace(carry[-1], carry[-1] + np.array([0.0, -0.04, 0.06, 0.0, -0.02, 0.0]), 15)
    retract = insert[::-1]
    A = np.random.default_rng(3).normal(size=(3, 6)) * 0.2
    cart = lambda name, W, v: Segment(name, RARM, W, PathKind.CARTESIAN, W @ A.T, v)  # noqa: E731
    return [
        cart("approach", approach, 0.1), GripperAction("right", GripperCommand.CLOSE, 0.5),
        cart("lift", lift, 0.1), Segment("carry", RARM, carry), cart("insert", insert, 0.05),
        GripperAction("right", GripperCommand.OPEN, 0.5), cart("retract", retract, 0.1),
    ]


def test_time_segments_builds_a_valid_plan_with_gripper_events():
    items = demo_like_sequence()
    plan = time_segments(items, LIMITS)
    report = validate_plan(plan, LIMITS)
    assert report.ok, report.violations
    assert [m.trajectory.name for m in plan.motions] == ["approach", "lift", "carry", "insert", "retract"]
    close, open_ = plan.gripper_events
    assert close.t_start_s == pytest.approx(plan.motions[0].t_end_s) and close.duration_s == 0.5
    assert plan.motions[1].t_start_s == pytest.approx(close.t_end_s)
    assert open_.command is GripperCommand.OPEN
    motion_time = sum(m.trajectory.duration for m in plan.motions)
    assert plan.cycle_time_s == pytest.approx(motion_time + 1.0)
    again = TimedPlan.from_json(plan.to_json())
    assert again.cycle_time_s == pytest.approx(plan.cycle_time_s)
    np.testing.assert_array_equal(again.motions[2].trajectory.q, plan.motions[2].trajectory.q)
    assert validate_plan(again, LIMITS).ok


def test_gap_between_segments_raises_or_is_bridged():
    a, b = planner_like_path(20, n=3), planner_like_path(21, n=3)
    items = [Segment("first", RARM, a), Segment("second", RARM, b)]
    with pytest.raises(TimingError, match=r"'second'.*from where 'first' left joint RARM_JOINT"):
        time_segments(items, LIMITS)
    plan = time_segments(items, LIMITS, TimingOptions(bridge_gaps=True))
    assert [m.trajectory.name for m in plan.motions] == ["first", "join→second", "second"]
    report = validate_plan(plan, LIMITS)
    assert report.ok, report.violations


def test_start_state_in_motion_is_joined_with_ruckig():
    """From the robot's current (moving) state to the plan's first waypoint: a jerk-limited join."""
    W = planner_like_path(22, n=3)
    start = JointState(RARM, W[0] + 0.05, np.full(6, 0.3), np.zeros(6))
    plan = time_segments([Segment("first", RARM, W)], LIMITS, TimingOptions(bridge_gaps=True), start=start)
    assert plan.motions[0].trajectory.name == "join→first"
    report = validate_plan(plan, LIMITS, start=start)
    assert report.ok, report.violations


def test_join_reaches_target_within_jerk_limits():
    q0 = 0.5 * (LOWER + UPPER)
    state = JointState(RARM, q0, np.array([0.5, -0.3, 0.2, 0.0, 0.4, -0.6]), np.array([0.5, 0, 0, 0, -1.0, 0]))
    target = q0 + np.array([0.3, 0.2, -0.1, 0.4, 0.0, 0.2])
    traj = join(state, target, LIMITS)
    np.testing.assert_allclose(traj.q[-1], target, atol=1e-9)
    np.testing.assert_allclose(traj.qd[0], state.qd, atol=1e-12)
    report = validate_trajectory(traj, LIMITS, check_jerk=True)
    assert report.ok, report.violations


def test_join_refuses_to_overshoot_a_position_limit():
    """ruckig (community) ignores position limits; moving fast towards RARM_JOINT2's 0 rad limit is refused."""
    q0 = 0.5 * (LOWER + UPPER)
    q0[2] = -0.1
    state = JointState(RARM, q0, np.array([0, 0, 1.0, 0, 0, 0]))
    with pytest.raises(TimingError, match=r"RARM_JOINT2 would overshoot"):
        join(state, q0 - np.array([0, 0, 0.1, 0, 0, 0]), LIMITS)


def one_dof_stop(v: float, a: float, a_max: float, j_max: float) -> float:
    """Minimum stop time of a single joint, from ruckig 1-DOF, used as the independent reference."""
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [v], [a]
    inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [10.0], [a_max], [j_max]
    traj = Trajectory(1)
    Ruckig(1).calculate(inp, traj)
    return traj.duration


def test_safe_stop_matches_the_closed_form():
    """From 1 rad/s at zero acceleration: t = v/a + a/j = 1/1.5 + 1.5/15 (trapezoidal deceleration)."""
    qd = np.array([1.0, 0, 0, 0, 0, 0])
    assert stop_duration(0.5 * (LOWER + UPPER), qd, np.zeros(6), LIMITS) == pytest.approx(1 / 1.5 + 0.1, abs=1e-9)


state_strategy = st.tuples(
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),
)


@settings(max_examples=60, deadline=None)
@given(state_strategy)
def test_safe_stop_from_random_states(state):
    """Any in-limits state stops to rest within velocity/acceleration/jerk limits, as fast as the slowest joint can."""
    frac, qd, qdd = (np.array(x) for x in state)
    # only states a limit-respecting motion can be in: ramping qdd to 0 adds qdd·|qdd|/(2·jerk) to the speed
    assume(np.all(np.abs(qd + qdd * np.abs(qdd) / (2 * 15.0)) <= 1.0))
    q = 0.5 * (LOWER + UPPER) + frac * 0.35 * (UPPER - LOWER)  # >= 0.48 rad clearance: room to stop
    traj = safe_stop(q, qd, qdd, LIMITS)
    assert np.abs(traj.qd[-1]).max() < 1e-9 and np.abs(traj.qdd[-1]).max() < 1e-9
    report = validate_trajectory(traj, LIMITS, check_jerk=True)
    assert report.ok, report.violations
    slowest = max(one_dof_stop(qd[j], qdd[j], 1.5, 15.0) for j in range(6))
    assert traj.duration == pytest.approx(slowest, abs=1e-9)
    assert math.isclose(stop_duration(q, qd, qdd, LIMITS), traj.duration, abs_tol=1e-12)


def test_cartesian_cap_holds_on_the_real_nextage_fk():
    """TCP positions from pinocchio FK of the waypoints: the FK of the timed samples respects the 5 cm/s cap."""
    robot = RobotModel(Path(__file__).resolve().parents[2] / "cell" / "assets" / "nextage_open.urdf", GripperSpec())
    q_init = np.radians([-0.6, 0, -100, 15.2, 9.4, 3.2])  # hrpsys goInitial pose of the right arm
    W = np.linspace(q_init, q_init + np.array([0.05, -0.08, 0.06, 0.0, 0.03, 0.0]), 20)
    full = lambda qa: robot.with_arm_q(Arm.RIGHT, np.zeros(robot.nq), qa)  # noqa: E731
    tcp = np.array([robot.fk_tcp(Arm.RIGHT, full(qa))[:3, 3] for qa in W])
    seg = Segment("insert", RARM, W, PathKind.CARTESIAN, tcp, 0.05)
    traj = time_segment(seg, LIMITS, TimingOptions(control_rate_hz=1000.0))
    p = np.array([robot.fk_tcp(Arm.RIGHT, full(qa))[:3, 3] for qa in traj.q])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(traj.t)
    assert np.linalg.norm(tcp[-1] - tcp[0]) > 0.02  # a real few-cm move, not a wrist twitch
    assert 0.045 < speed.max() <= 0.05


def test_the_same_segment_is_timed_once_per_process(monkeypatch):
    """A plan is timed in the search and again for the whole plan: the second time reuses the first answer,
    under the new segment's name, with arrays the caller may change without changing later answers."""
    import planner.timing as timing

    calls = []
    real = timing._time_segment
    monkeypatch.setattr(timing, "_time_segment", lambda *a: calls.append(1) or real(*a))
    W = planner_like_path(11)
    first = time_segment(Segment("a", RARM, W), LIMITS)
    first.q[:] = 0.0                                   # the caller's copy only
    second = time_segment(Segment("b", RARM, W.copy()), LIMITS)
    assert len(calls) == 1 and second.name == "b" and first.name == "a"
    fresh = real(Segment("b", RARM, W), LIMITS.subset(RARM), TimingOptions())
    for key in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(getattr(second, key), getattr(fresh, key))
    # any changed input is timed anew: another path, other limits, other options
    time_segment(Segment("c", RARM, W + 1e-3), LIMITS)
    slower = JointLimits(RARM, LOWER, UPPER, np.full(6, 0.5), np.full(6, 1.5), np.full(6, 15.0))
    assert time_segment(Segment("d", RARM, W), slower).t[-1] > second.t[-1]
    time_segment(Segment("e", RARM, W), LIMITS, TimingOptions(control_rate_hz=100.0))
    assert len(calls) == 4
    timing.clear_segment_cache()          # benchmarks time toppra itself
    time_segment(Segment("f", RARM, W), LIMITS)
    assert len(calls) == 5
