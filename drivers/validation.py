"""Bridge-side trajectory check: names, finite numbers, monotonic times, limits (densely), consistency, start state."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.limits import RobotLimits
from drivers.messages import Violation, TrajectoryMsg
from drivers.motion import stop_extent

DENSE_POINTS = 4            # interior points per sample interval where the cubic Hermite interpolant is checked


@dataclass(frozen=True)
class Tolerances:
    """How strict the bridge is: start mismatch (rad, rad/s), limit slack (fraction), consistency slack."""

    start_position_rad: float = 0.01
    start_velocity: float = 0.05
    end_velocity: float = 0.01
    limit_slack: float = 1e-3            # relative slack on every limit (rounding of the planner's numbers)
    fd_velocity_abs: float = 0.01        # rad/s: |dq/dt - mean(v)| allowed (plus what an acceleration switch explains)
    fd_acceleration_frac: float = 0.25   # |dv/dt - mean(a)| allowed, as a fraction of the acceleration limit
    max_interval_s: float = 0.1          # samples must be at most this far apart (the planner sends 200 Hz)
    recovery_velocity: float = 0.1       # rad/s: max |v| of a joint while it is outside its position limits


def _worst(kind: str, joint_names: list[str], bad: np.ndarray, value: np.ndarray, limit: np.ndarray,
           times: np.ndarray, what: str) -> list[Violation]:
    """One violation per joint with any bad sample: the worst sample, its value and the limit, and the count."""
    out = []
    for j in np.flatnonzero(bad.any(axis=0)):
        rows = np.flatnonzero(bad[:, j])
        i = int(rows[np.argmax(np.abs(value[rows, j]))])
        lim = float(limit[j] if limit.ndim == 1 else limit[i, j])
        out.append(Violation(kind=kind, joint=joint_names[j], index=i, time_s=float(times[min(i, len(times) - 1)]),
                             value=float(value[i, j]), limit=lim, count=int(len(rows)),
                             message=f"{joint_names[j]}: {what} {value[i, j]:.6g} vs limit {lim:.6g} at sample {i} "
                                     f"(t={times[min(i, len(times) - 1)]:.3f} s), {len(rows)} samples affected"))
    return out


def trajectory_violations(msg: TrajectoryMsg, limits: RobotLimits, current_q: np.ndarray | None,
                        current_v: np.ndarray | None = None, tol: Tolerances = Tolerances()) -> list[Violation]:
    """Every reason the trajectory must not run (empty list = OK); current_q/v are in limits.names order."""
    names = list(msg.joint_names)
    unknown = [n for n in names if n not in limits.names]
    dup = sorted({n for n in names if names.count(n) > 1})
    out = [Violation(kind="unknown_joint", joint=n, message=f"unknown joint {n!r}; valid joints: {list(limits.names)}")
           for n in unknown]
    out += [Violation(kind="duplicate_joint", joint=n, message=f"joint {n!r} appears more than once") for n in dup]
    if out:
        return out
    t = np.asarray(msg.times, dtype=np.float64)
    q, v, a = (np.asarray(x, dtype=np.float64) for x in (msg.positions, msg.velocities, msg.accelerations))
    for label, arr in (("times", t[:, None]), ("positions", q), ("velocities", v), ("accelerations", a)):
        bad = ~np.isfinite(arr)
        for i, j in zip(*np.nonzero(bad)):
            out.append(Violation(kind="not_finite", joint=None if label == "times" else names[j], index=int(i),
                                 message=f"{label}[{i}]" + ("" if label == "times" else f" ({names[j]})") +
                                         f" is {arr[i, j]}; every value must be a finite number"))
    if out:
        return out
    if abs(t[0]) > 1e-9:
        out.append(Violation(kind="time_start", index=0, time_s=float(t[0]), value=float(t[0]), limit=0.0,
                             message=f"times[0] is {t[0]}; the first sample must be at t = 0"))
    dt = np.diff(t)
    for i in np.flatnonzero(dt <= 0):
        out.append(Violation(kind="time_not_increasing", index=int(i + 1), time_s=float(t[i + 1]),
                             message=f"times[{i + 1}]={t[i + 1]} is not after times[{i}]={t[i]}; "
                                     "times must increase strictly"))
    for i in np.flatnonzero(dt > tol.max_interval_s):
        out.append(Violation(kind="time_gap", index=int(i + 1), time_s=float(t[i + 1]), value=float(dt[i]),
                             limit=tol.max_interval_s,
                             message=f"gap of {dt[i]:.3f} s before sample {i + 1}; "
                                     f"samples must be <= {tol.max_interval_s} s apart"))
    if out:
        return out
    idx = limits.index(names)
    lo_lim, hi_lim = limits.lower[idx], limits.upper[idx]
    # a joint already outside its limits may only move back, slowly: its bound on that side is where it is now
    q_now = q[0] if current_q is None else np.asarray(current_q, dtype=np.float64)[idx]
    lo, hi = np.minimum(lo_lim, q_now), np.maximum(hi_lim, q_now)
    vmax, amax = limits.velocity[idx] * (1 + tol.limit_slack), limits.acceleration[idx] * (1 + tol.limit_slack)
    slack = (hi_lim - lo_lim) * tol.limit_slack
    out += _worst("position_low", names, q < lo - slack, q, np.broadcast_to(lo, q.shape), t, "position")
    out += _worst("position_high", names, q > hi + slack, q, np.broadcast_to(hi, q.shape), t, "position")
    out += _worst("velocity", names, np.abs(v) > vmax, v, vmax, t, "velocity")
    out += _worst("acceleration", names, np.abs(a) > amax, a, amax, t, "acceleration")
    # dense check: the cubic Hermite through (q, v) between samples is what a smooth controller would follow
    s = np.linspace(0, 1, DENSE_POINTS + 2)[1:-1][:, None, None]
    h = dt[None, :, None]
    q0, q1, v0, v1 = q[None, :-1], q[None, 1:], v[None, :-1], v[None, 1:]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    qd = h00 * q0 + h10 * h * v0 + h01 * q1 + h11 * h * v1
    vd = ((6 * s**2 - 6 * s) * q0 + (3 * s**2 - 4 * s + 1) * h * v0 + (-6 * s**2 + 6 * s) * q1
          + (3 * s**2 - 2 * s) * h * v1) / h
    q_max, q_min = qd.max(axis=0), qd.min(axis=0)
    bad_q = (q_max > hi + slack) | (q_min < lo - slack)
    q_ext = np.where(q_max > hi + slack, q_max, q_min)
    if bad_q.any() and not any(x.kind.startswith("position") for x in out):
        out += _worst("position_between_samples", names, bad_q, q_ext, np.where(q_ext > hi, hi, lo), t, "position")
    vd_w = np.abs(vd).max(axis=0)
    vd_ext = np.take_along_axis(vd, np.abs(vd).argmax(axis=0)[None], axis=0)[0]
    if not any(x.kind == "velocity" for x in out):
        out += _worst("velocity_between_samples", names, vd_w > vmax, vd_ext, vmax, t, "velocity")
    outside = (q < lo_lim - slack) | (q > hi_lim + slack)
    out += _worst("recovery_too_fast", names, outside & (np.abs(v) > tol.recovery_velocity), v,
                  np.full(len(names), tol.recovery_velocity), t, "velocity outside the position limits")
    # consistency: the claimed velocities must be the positions' rate of change (what the robot will really do).
    # The mean of the end velocities is exact for a quadratic between samples; an acceleration switch inside the
    # interval explains up to dt * |a1 - a0| / 8 more
    fd_v = np.diff(q, axis=0) / dt[:, None]
    v_tol = tol.fd_velocity_abs + dt[:, None] * np.abs(np.diff(a, axis=0)) / 8
    out += _worst("velocity_inconsistent", names, np.abs(fd_v - (v[:-1] + v[1:]) / 2) > v_tol,
                  fd_v - (v[:-1] + v[1:]) / 2, v_tol, t[1:], "dq/dt - mean(v)")
    fd_a = np.diff(v, axis=0) / dt[:, None]
    # a time-optimal profile switches its acceleration inside a sample interval: dv/dt then lies anywhere
    # between the two samples' accelerations, so half their difference is allowed on top of the slack
    a_tol = tol.fd_acceleration_frac * amax + np.abs(np.diff(a, axis=0)) / 2
    out += _worst("acceleration_inconsistent", names, np.abs(fd_a - (a[:-1] + a[1:]) / 2) > a_tol,
                  fd_a - (a[:-1] + a[1:]) / 2, a_tol, t[1:], "dv/dt - mean(a)")
    if not any(x.kind == "acceleration" for x in out):
        out += _worst("acceleration_finite_difference", names, np.abs(fd_a) > amax * (1 + tol.fd_acceleration_frac),
                      fd_a, amax * (1 + tol.fd_acceleration_frac), t[1:], "dv/dt")
    # a safe stop may come at any instant: from every sample, the shortest jerk-limited stop must stay inside
    if not any(x.kind.startswith("position") for x in out):
        s_lo, s_hi = stop_extent(q, v, np.clip(a, -amax, amax), limits.acceleration[idx], limits.jerk[idx])
        over = np.where(s_hi > hi + slack, s_hi - hi, np.where(s_lo < lo - slack, s_lo - lo, 0.0))
        out += _worst("stop_leaves_limits", names, over != 0, over, np.zeros(len(names)), t,
                      "a safe stop from here would pass the position limit by (rad)")
    end_bad = np.abs(v[-1]) > tol.end_velocity
    for j in np.flatnonzero(end_bad):
        out.append(Violation(kind="end_not_at_rest", joint=names[j], index=len(t) - 1, time_s=float(t[-1]),
                             value=float(v[-1, j]), limit=tol.end_velocity,
                             message=f"{names[j]}: final velocity {v[-1, j]:.4g} rad/s; a trajectory must end at rest "
                                     f"(|v| <= {tol.end_velocity})"))
    if current_q is not None:
        cq = np.asarray(current_q)[idx]
        for j in np.flatnonzero(np.abs(q[0] - cq) > tol.start_position_rad):
            out.append(Violation(kind="start_mismatch", joint=names[j], index=0, time_s=0.0, value=float(q[0, j]),
                                 limit=float(cq[j]),
                                 message=f"{names[j]}: trajectory starts at {q[0, j]:.5f} rad but the robot is at "
                                         f"{cq[j]:.5f} rad (tolerance {tol.start_position_rad} rad)"))
    if current_v is not None:
        cv = np.asarray(current_v)[idx]
        for j in np.flatnonzero(np.abs(v[0] - cv) > tol.start_velocity):
            out.append(Violation(kind="start_velocity_mismatch", joint=names[j], index=0, time_s=0.0,
                                 value=float(v[0, j]), limit=float(cv[j]),
                                 message=f"{names[j]}: trajectory starts at {v[0, j]:.4f} rad/s but the robot moves at "
                                         f"{cv[j]:.4f} rad/s (tolerance {tol.start_velocity})"))
    return out
