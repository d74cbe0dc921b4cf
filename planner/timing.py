"""Time parameterization: toppra per geometric segment, ruckig for state-to-state joins and safe stops.

Joint paths are in rad; TCP positions in m (any fixed frame, normally W); times in s. toppra enforces limits only
at its gridpoints, so each segment is solved with a margin on the limits, checked densely against the full
limits, and re-solved on a denser grid with a tighter margin until it passes. Never ruckig's intermediate
waypoints: the community build sends them to a cloud service.
"""

from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory
from scipy.interpolate import CubicSpline

from planner.deferred_import import defer_module
from planner.errors import limit_text
from planner.trajectory import (
    GripperCommand, GripperEvent, JointLimits, JointState, PathKind, PlannedTrajectory, TimedPlan,
    TimedTrajectory, TimingError,
)
from planner.validate import validate_trajectory

defer_module("matplotlib.pyplot")  # toppra imports it for its plots only: 1 s of a `cell plan`
import toppra as ta  # noqa: E402
import toppra.algorithm as ta_algo  # noqa: E402
import toppra.constraint as ta_constraint  # noqa: E402
from toppra.algorithm.algorithm import ParameterizationReturnCode  # noqa: E402

__all__ = [
    "GripperAction", "Segment", "TimingError", "TimingOptions", "clear_segment_cache", "join", "min_time_velocity_only",
    "safe_stop", "stop_duration", "time_segment", "time_segments",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Segment:
    """A geometric motion: joint waypoints `path` (N, dof) rad in `joint_names` order, at rest at both ends.

    Cartesian segments also carry the TCP position of each waypoint, `tcp_positions` (N, 3) m, and a TCP speed
    cap `max_tcp_speed_mps`; the TCP path between waypoints is taken as the cubic spline through them, so pass
    waypoints dense enough (a few mm apart) that it matches the robot's FK.
    """

    name: str
    joint_names: tuple[str, ...]
    path: np.ndarray
    kind: PathKind = PathKind.JOINT
    tcp_positions: np.ndarray | None = None
    max_tcp_speed_mps: float = 0.05


@dataclass(frozen=True)
class GripperAction:
    """Open or close one arm's gripper with the robot at rest; takes `duration_s` from the cell file."""

    arm: str
    command: GripperCommand
    duration_s: float


@dataclass(frozen=True)
class TimingOptions:
    """Knobs of the time parameterization."""

    control_rate_hz: float = 200.0      # output sampling (hrpsys runs at 200 Hz)
    limit_margin: float = 0.97          # fraction of the limits handed to toppra on the first try
    verify_rate_hz: float = 1000.0      # dense check of the continuous toppra result
    max_refinements: int = 3            # re-solves on a 2x denser grid with a tighter margin
    duplicate_tol_rad: float = 1e-9     # consecutive waypoints closer than this are duplicates
    join_tol_rad: float = 1e-6          # a segment must start this close to where the last one left its joints
    bridge_gaps: bool = False           # insert a ruckig join at a gap instead of raising
    max_duration_s: float = 600.0       # a longer segment means limits in the wrong unit, not a real motion

    def __post_init__(self) -> None:
        for key in ("control_rate_hz", "verify_rate_hz"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) > 0):
                raise TimingError(f"options.{key} = {getattr(self, key)}: must be > 0 Hz")
        if self.max_refinements < 0 or not self.max_duration_s > 0:
            raise TimingError(f"options: max_refinements = {self.max_refinements} must be >= 0 and "
                              f"max_duration_s = {self.max_duration_s} > 0")
        if not 0.0 < self.limit_margin <= 1.0:
            raise TimingError(f"options.limit_margin = {self.limit_margin}: must be in (0, 1]")


def _sample_times(duration: float, rate_hz: float) -> np.ndarray:
    """0, dt, 2dt, ... and `duration` last; a final sliver shorter than dt/5 is merged into the previous step."""
    dt = 1.0 / rate_hz
    t = np.arange(0.0, duration, dt)
    if t.shape[0] > 1 and duration - t[-1] < 0.2 * dt:
        t = t[:-1]
    return np.r_[t, duration]


def _clean_path(segment: Segment, limits: JointLimits, tol: float) -> tuple[np.ndarray, np.ndarray | None]:
    """The segment's waypoints checked (shape, finite, in limits) with exact consecutive duplicates removed."""
    name, W = segment.name, np.asarray(segment.path, dtype=float)
    dof = len(segment.joint_names)
    if W.ndim != 2 or W.shape[1] != dof:
        raise TimingError(f"segment {name!r}: path must be (N, {dof}) for joints {list(segment.joint_names)}, "
                          f"got shape {W.shape}")
    if W.shape[0] < 2:
        raise TimingError(f"segment {name!r}: needs at least 2 waypoints, got {W.shape[0]}")
    bad = np.argwhere(~np.isfinite(W))
    if bad.size:
        i, j = bad[0]
        raise TimingError(f"segment {name!r}: waypoint {i} joint {segment.joint_names[j]} is {W[i, j]}")
    for i, j in np.argwhere((W < limits.lower) | (W > limits.upper))[:1]:
        raise TimingError(f"segment {name!r}: waypoint {i} "
                          f"{limit_text(segment.joint_names[j], W[i, j], limits.lower[j], limits.upper[j])}")
    P = None
    if segment.kind is PathKind.CARTESIAN:
        if segment.tcp_positions is None:
            raise TimingError(f"segment {name!r}: a cartesian segment needs tcp_positions (N, 3) in m")
        P = np.asarray(segment.tcp_positions, dtype=float)
        if P.shape != (W.shape[0], 3) or not np.all(np.isfinite(P)):
            raise TimingError(f"segment {name!r}: tcp_positions must be finite ({W.shape[0]}, 3), got {P.shape}")
        if not (math.isfinite(segment.max_tcp_speed_mps) and segment.max_tcp_speed_mps > 0):
            raise TimingError(f"segment {name!r}: max_tcp_speed_mps = {segment.max_tcp_speed_mps}, must be > 0")
    step = np.linalg.norm(np.diff(W, axis=0), axis=1)
    keep = np.r_[True, step > tol]
    if keep.sum() < 2:
        raise TimingError(f"segment {name!r}: all {W.shape[0]} waypoints are the same configuration "
                          f"(zero-length segment); drop it or give distinct waypoints")
    if not keep.all():
        # toppra issue #17: repeated path parameters make the spline and the solve NaN
        log.info("segment %r: removed %d duplicated consecutive waypoint(s) at %s", name, (~keep).sum(),
                 np.flatnonzero(~keep).tolist())
    return W[keep], None if P is None else P[keep]


class _CartesianSpeed(ta_constraint.LinearConstraint):
    """toppra first-order constraint |dp/ds| * sd <= v_max on the TCP spline p(s)."""

    def __init__(self, tcp: CubicSpline, v_max: float, dof: int):
        super().__init__()
        self.tcp, self.v_max, self.dof = tcp, v_max, dof

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        speed = np.linalg.norm(self.tcp(gridpoints, 1), axis=1)
        xmax = (self.v_max / np.maximum(speed, 1e-9)) ** 2
        return None, None, None, None, None, None, np.c_[np.zeros_like(xmax), xmax]


def _gridpoints(path: ta.SplineInterpolator, ss: np.ndarray, max_err: float = 1e-3, max_step: float = 0.05,
                min_points: int = 100) -> np.ndarray:
    """toppra's gridpoint rule (0.5·|q''|·Δs² ≤ max_err, Δs ≤ max_step, ≥ min_points), vectorized per knot span.

    The spline's q'' is linear on each knot span, so its maximum there is at a knot: no search needed.
    """
    curvature = np.abs(path(ss, 2)).max(axis=1)
    span_curvature = np.maximum(curvature[:-1], curvature[1:])
    step = np.minimum(max_step, np.sqrt(2.0 * max_err / np.maximum(span_curvature, 1e-12)))
    lengths = np.diff(ss)
    counts = np.ceil(lengths / step).astype(int)
    if counts.sum() < min_points:
        counts = np.ceil(counts * (min_points / counts.sum())).astype(int)
    return np.r_[np.concatenate([np.linspace(a, b, n, endpoint=False) for a, b, n in zip(ss[:-1], ss[1:], counts)]),
                 ss[-1]]


def _evaluate(path: ta.SplineInterpolator, ss: np.ndarray, sd: np.ndarray, ts: np.ndarray,
              tcp: CubicSpline | None) -> tuple[np.ndarray, ...]:
    """q, qd, qdd (and TCP speed) at times ts of toppra's constant-path-acceleration profile (gridpoints ss, sd)."""
    ds = np.diff(ss)
    u = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)
    t_grid = np.r_[0.0, np.cumsum(2.0 * ds / (sd[:-1] + sd[1:]))]
    i = np.clip(np.searchsorted(t_grid, ts, side="right") - 1, 0, ds.shape[0] - 1)
    tau = ts - t_grid[i]
    s = np.clip(ss[i] + sd[i] * tau + 0.5 * u[i] * tau**2, ss[i], ss[i + 1])
    v = np.maximum(sd[i] + u[i] * tau, 0.0)
    d1 = path(s, 1)
    q, qd, qdd = path(s), d1 * v[:, None], path(s, 2) * (v**2)[:, None] + d1 * u[i][:, None]
    tcp_speed = None if tcp is None else np.linalg.norm(tcp(s, 1), axis=1) * v
    return q, qd, qdd, tcp_speed


_JOINT_CONSTRAINTS: dict[bytes, tuple] = {}


def _joint_constraints(velocity: np.ndarray, acceleration: np.ndarray) -> tuple:
    """toppra's joint velocity and acceleration constraints for these limits, made once (they hold no path state;
    making them formats every limit into a string)."""
    key = np.concatenate([velocity, acceleration]).astype(np.float64).tobytes()
    if key not in _JOINT_CONSTRAINTS:
        if len(_JOINT_CONSTRAINTS) >= 64:
            _JOINT_CONSTRAINTS.pop(next(iter(_JOINT_CONSTRAINTS)))
        _JOINT_CONSTRAINTS[key] = (ta_constraint.JointVelocityConstraint(velocity),
                                   ta_constraint.JointAccelerationConstraint(acceleration))
    return _JOINT_CONSTRAINTS[key]


def _solve(segment: Segment, path: ta.SplineInterpolator, limits: JointLimits, tcp: CubicSpline | None,
           margin: float, gridpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One TOPP-RA solve with the limits scaled by `margin`; returns (gridpoints, sd) or raises TimingError."""
    constraints = list(_joint_constraints(limits.velocity * margin, limits.acceleration * margin))
    if tcp is not None:
        constraints.append(_CartesianSpeed(tcp, segment.max_tcp_speed_mps * margin, limits.dof))
    inst = ta_algo.TOPPRA(constraints, path, gridpoints=gridpoints, parametrizer="ParametrizeConstAccel")
    inst.compute_parameterization(0.0, 0.0)
    data = inst.problem_data
    sd = None if data.sd_vec is None else np.asarray(data.sd_vec, dtype=float)
    if data.return_code != ParameterizationReturnCode.Ok or sd is None or not np.all(np.isfinite(sd)):
        raise TimingError(
            f"segment {segment.name!r}: toppra found no feasible time parameterization ({data.return_code}) for "
            f"joints {list(limits.names)}; check the limits (velocity {limits.velocity.tolist()}, acceleration "
            f"{limits.acceleration.tolist()}) and that the path is smooth"
        )
    sd = np.maximum(sd, 0.0)
    if np.any(sd[:-1] + sd[1:] <= 0.0):
        raise TimingError(f"segment {segment.name!r}: toppra returned a stalled profile (sd = 0 inside the path)")
    return np.asarray(data.gridpoints, dtype=float), sd


def _worst_ratio(segment: Segment, limits: JointLimits, qd: np.ndarray, qdd: np.ndarray,
                 tcp_speed: np.ndarray | None) -> tuple[float, str]:
    """Largest sampled |value| / limit over velocity, acceleration and TCP speed, and what it was."""
    rv, ra = np.abs(qd) / limits.velocity, np.abs(qdd) / limits.acceleration
    worst = [(rv.max(), f"velocity of {limits.names[rv.max(axis=0).argmax()]}"),
             (ra.max(), f"acceleration of {limits.names[ra.max(axis=0).argmax()]}")]
    if tcp_speed is not None:
        worst.append((tcp_speed.max() / segment.max_tcp_speed_mps, "TCP speed"))
    return max(worst)


_TIMED: dict[str, TimedTrajectory] = {}   # time_segment's answers by input digest (a plan is timed twice)
_TIMED_MAX = 512


def clear_segment_cache() -> None:
    """Forget every kept `time_segment` answer (benchmarks time toppra itself, not the memo)."""
    _TIMED.clear()


def _segment_digest(segment: Segment, lim: JointLimits, options: TimingOptions) -> str:
    """Digest of everything `time_segment` reads except the segment's name."""
    h = hashlib.sha1(repr((segment.joint_names, segment.kind, segment.max_tcp_speed_mps, options, lim.names)).encode())
    for arr in (segment.path, segment.tcp_positions, lim.lower, lim.upper, lim.velocity, lim.acceleration, lim.jerk):
        a = None if arr is None else np.ascontiguousarray(arr, dtype=np.float64)
        h.update(b"-" if a is None else repr(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def time_segment(segment: Segment, limits: JointLimits, options: TimingOptions = TimingOptions()) -> TimedTrajectory:
    """Time-optimal rest-to-rest trajectory along `segment` within `limits`, sampled at the control rate.

    Answers are kept per process by their inputs (the same path, limits and options give the same trajectory).
    """
    lim = limits.subset(segment.joint_names)
    key = _segment_digest(segment, lim, options)
    hit = _TIMED.get(key)
    if hit is None:
        hit = _time_segment(segment, lim, options)
        if len(_TIMED) >= _TIMED_MAX:
            _TIMED.pop(next(iter(_TIMED)))
        _TIMED[key] = hit
    return replace(hit, name=segment.name, t=hit.t.copy(), q=hit.q.copy(), qd=hit.qd.copy(), qdd=hit.qdd.copy())


def _time_segment(segment: Segment, lim: JointLimits, options: TimingOptions) -> TimedTrajectory:
    """`time_segment` without the memo, on the segment's own joints' limits."""
    W, P = _clean_path(segment, lim, options.duplicate_tol_rad)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(W, axis=0), axis=1))]
    ss = s / s[-1]  # normalized joint-space arc length: well-scaled, strictly increasing after de-duplication
    path = ta.SplineInterpolator(ss, W)
    tcp = None if P is None else CubicSpline(ss, P)
    margin, gridpoints = options.limit_margin, _gridpoints(path, ss)
    for attempt in range(options.max_refinements + 1):
        grid, sd = _solve(segment, path, lim, tcp, margin, gridpoints)
        t_grid = np.r_[0.0, np.cumsum(2.0 * np.diff(grid) / (sd[:-1] + sd[1:]))]
        duration = float(t_grid[-1])
        if not duration <= options.max_duration_s:
            raise TimingError(
                f"segment {segment.name!r} would take {duration:.4g} s (> max_duration_s = {options.max_duration_s} "
                f"s); check the limits' units (velocity {lim.velocity.tolist()} rad/s, acceleration "
                f"{lim.acceleration.tolist()} rad/s²)"
            )
        ts = np.unique(np.r_[_sample_times(duration, options.verify_rate_hz), t_grid])
        q, qd, qdd, tcp_speed = _evaluate(path, grid, sd, ts, tcp)
        below, above = q < lim.lower - 1e-9, q > lim.upper + 1e-9
        if below.any() or above.any():
            k, j = np.argwhere(below | above)[0]
            raise TimingError(
                f"segment {segment.name!r}: the spline through the waypoints leaves the limits at t = {ts[k]:.3f} s "
                f"({limit_text(lim.names[j], q[k, j], lim.lower[j], lim.upper[j])}); keep waypoints away from the "
                f"limits or add waypoints"
            )
        ratio, what = _worst_ratio(segment, lim, qd, qdd, tcp_speed)
        if ratio <= 1.0:
            break
        log.debug("segment %r try %d: %s at %.3f x its limit; refining the grid", segment.name, attempt, what, ratio)
        margin = margin / ratio * 0.99
        # halve every interval of the current (curvature-adapted) grid: denser where it already was dense
        gridpoints = np.sort(np.r_[grid, 0.5 * (grid[1:] + grid[:-1])])
    else:
        raise TimingError(
            f"segment {segment.name!r}: after {options.max_refinements} grid refinements the {what} still reaches "
            f"{ratio:.3f} x its limit; smooth the path or raise max_refinements"
        )
    ts = _sample_times(duration, options.control_rate_hz)
    q, qd, qdd, _ = _evaluate(path, grid, sd, ts, tcp)
    traj = TimedTrajectory(segment.name, segment.kind, lim.names, ts, q, qd, qdd)
    validate_trajectory(traj, lim).raise_if_failed()
    return traj


def min_time_velocity_only(segment: Segment, limits: JointLimits, samples: int = 2000) -> float:
    """Lower bound on the segment's duration (s): its spline followed at the velocity (and TCP-speed) caps alone."""
    lim = limits.subset(segment.joint_names)
    W, P = _clean_path(segment, lim, 1e-9)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(W, axis=0), axis=1))]
    ss = s / s[-1]
    grid = np.linspace(0.0, 1.0, samples)
    rate = np.max(np.abs(ta.SplineInterpolator(ss, W)(grid, 1)) / lim.velocity, axis=1)  # s/unit of path
    if P is not None:
        rate = np.maximum(rate, np.linalg.norm(CubicSpline(ss, P)(grid, 1), axis=1) / segment.max_tcp_speed_mps)
    return float(np.trapezoid(rate, grid))


def _ruckig_sample(traj: Trajectory, name: str, lim: JointLimits, rate_hz: float) -> TimedTrajectory:
    """Sample a ruckig trajectory at the control rate."""
    ts = _sample_times(traj.duration, rate_hz) if traj.duration > 0 else np.zeros(1)  # already there: 1 sample
    rows = [traj.at_time(min(t, traj.duration)) for t in ts]
    q, qd, qdd = (np.array([r[i] for r in rows], dtype=float) for i in range(3))
    return TimedTrajectory(name, PathKind.JOINT, lim.names, ts, q, qd, qdd)


def _calculate(inp: InputParameter, dof: int, what: str) -> Trajectory:
    """Offline ruckig calculate; any failure becomes a TimingError."""
    traj = Trajectory(dof)
    try:
        result = Ruckig(dof).calculate(inp, traj)
    except RuckigError as exc:
        raise TimingError(f"{what}: ruckig rejected the input: {exc}") from exc
    if result not in (Result.Working, Result.Finished):
        raise TimingError(f"{what}: ruckig returned {result.name}")
    return traj


def _jerk(lim: JointLimits) -> list[float]:
    """ruckig jerk limits; infinite (acceleration-limited profile) when the limits have none."""
    return [math.inf] * lim.dof if lim.jerk is None else lim.jerk.tolist()


def join(state_from: JointState, q_to: np.ndarray, limits: JointLimits, *, name: str = "join",
         control_rate_hz: float = 200.0) -> TimedTrajectory:
    """Time-optimal jerk-limited motion from `state_from` to rest at `q_to` (rad, in state_from.names order)."""
    lim = limits.subset(state_from.names)
    q_to = JointState(state_from.names, q_to).q
    for label, q in (("start", state_from.q), ("target", q_to)):
        for j in np.flatnonzero((q < lim.lower) | (q > lim.upper))[:1]:
            raise TimingError(f"{name}: {label} {limit_text(lim.names[j], q[j], lim.lower[j], lim.upper[j])}")
    inp = InputParameter(lim.dof)
    inp.current_position, inp.current_velocity = state_from.q.tolist(), state_from.qd.tolist()
    inp.current_acceleration = state_from.qdd.tolist()
    inp.target_position, inp.target_velocity, inp.target_acceleration = q_to.tolist(), [0.0] * lim.dof, [0.0] * lim.dof
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = lim.velocity.tolist(), lim.acceleration.tolist(), _jerk(lim)
    traj = _calculate(inp, lim.dof, name)
    # the community build ignores position limits, so check the extrema it reports
    for j, ext in enumerate(traj.position_extrema):
        if ext.min < lim.lower[j] - 1e-9 or ext.max > lim.upper[j] + 1e-9:
            raise TimingError(f"{name}: joint {lim.names[j]} would overshoot to [{ext.min:.4f}, {ext.max:.4f}] "
                              f"rad, outside its limits [{lim.lower[j]:.4f}, {lim.upper[j]:.4f}]")
    return _ruckig_sample(traj, name, lim, control_rate_hz)


def _stop_input(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, limits: JointLimits) -> InputParameter:
    """ruckig input for the shortest stop: velocity interface (position free), phase synchronization."""
    state = JointState(limits.names, q, qd, qdd)
    inp = InputParameter(limits.dof)
    inp.control_interface = ControlInterface.Velocity
    inp.synchronization = Synchronization.Phase  # a straight-line stop when qd and qdd are collinear
    inp.current_position, inp.current_velocity = state.q.tolist(), state.qd.tolist()
    inp.current_acceleration = state.qdd.tolist()
    inp.target_velocity, inp.target_acceleration = [0.0] * limits.dof, [0.0] * limits.dof
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (limits.velocity.tolist(), limits.acceleration.tolist(),
                                                            _jerk(limits))
    return inp


def stop_duration(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, limits: JointLimits) -> float:
    """Duration (s) of the shortest jerk-limited stop from (q, qd, qdd), in limits.names order."""
    return float(_calculate(_stop_input(q, qd, qdd, limits), limits.dof, "safe stop").duration)


def safe_stop(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, limits: JointLimits, *,
              control_rate_hz: float = 200.0) -> TimedTrajectory:
    """Shortest jerk-limited stop to rest from (q, qd, qdd) (limits.names order).

    A stop is never refused: position limits are not enforced (validate it if the state was near a limit), and
    from a state whose acceleration still pushes the speed outward the speed first grows by qdd²/(2·jerk),
    which may exceed the velocity limit when that state was itself at the limit.
    """
    traj = _calculate(_stop_input(q, qd, qdd, limits), limits.dof, "safe stop")
    return _ruckig_sample(traj, "safe_stop", limits, control_rate_hz)


def time_segments(items: Sequence[Segment | GripperAction], limits: JointLimits,
                  options: TimingOptions = TimingOptions(), start: JointState | None = None) -> TimedPlan:
    """Time a sequence of segments and gripper actions one after another into a `TimedPlan` on one clock.

    Each segment must start where the previous motions (or `start`) left its joints; with
    `options.bridge_gaps` a ruckig join is inserted instead of raising.
    """
    last: dict[str, tuple[float, float, float]] = {}  # joint -> (q, qd, qdd) where the plan left it
    left_by: dict[str, str] = {}                       # joint -> the motion that left it there
    if start is not None:
        last.update({n: (start.q[i], start.qd[i], start.qdd[i]) for i, n in enumerate(start.names)})
        left_by.update({n: "start" for n in start.names})
    clock, motions, events = 0.0, [], []
    previous = "start"
    for item in items:
        if isinstance(item, GripperAction):
            moving = [n for n, (_, v, a) in last.items() if abs(v) > 1e-9 or abs(a) > 1e-9]
            if moving:
                raise TimingError(f"gripper {item.command.value} on {item.arm} after {previous!r}: joints "
                                  f"{moving} are still moving; the robot must be at rest")
            events.append(GripperEvent(item.arm, item.command, clock, item.duration_s))
            clock += item.duration_s
            previous = f"gripper {item.command.value} on {item.arm}"
            continue
        traj = time_segment(item, limits, options)
        known = [j for j, n in enumerate(traj.joint_names) if n in last]
        from_state = np.array([last[traj.joint_names[j]] for j in known]).reshape(-1, 3)
        gap = np.abs(from_state[:, 0] - traj.q[0, known]) if known else np.zeros(0)
        moving = np.abs(from_state[:, 1:]).max(axis=1) > 1e-9 if known else np.zeros(0, bool)
        if np.any(gap > options.join_tol_rad) or moving.any():
            j = int(np.argmax(gap + moving))
            if not options.bridge_gaps:
                raise TimingError(
                    f"segment {item.name!r} starts {gap[j]:.2e} rad away from where "
                    f"{left_by[traj.joint_names[known[j]]]!r} left joint {traj.joint_names[known[j]]} "
                    f"(tolerance {options.join_tol_rad:.0e} rad, or that joint is "
                    f"moving); fix the path or set TimingOptions(bridge_gaps=True)"
                )
            names = tuple(traj.joint_names[j] for j in known)
            bridge = join(JointState(names, from_state[:, 0], from_state[:, 1], from_state[:, 2]),
                          traj.q[0, known], limits, name=f"join→{item.name}", control_rate_hz=options.control_rate_hz)
            motions.append(PlannedTrajectory(clock, bridge))
            clock += bridge.duration
        motions.append(PlannedTrajectory(clock, traj))
        clock += traj.duration
        # toppra ends at rest with its last deceleration sampled; a joint at rest then holds, so qdd = 0
        last.update({n: (traj.q[-1, j], 0.0, 0.0) for j, n in enumerate(traj.joint_names)})
        left_by.update({n: item.name for n in traj.joint_names})
        previous = item.name
    return TimedPlan(options.control_rate_hz, tuple(motions), tuple(events))
