"""Validator for timed trajectories and plans: limits, consistency between samples, joins, time and collisions.

Checks on the samples themselves (finite, t from 0 and strictly increasing, |q|, |qd|, |qdd| within limits) and
between consecutive samples, where nothing is sampled: the mean velocity, acceleration (and jerk when asked) over
each step must stay within the limits, and the position step must agree with the sampled velocities to within
what the acceleration limit allows (|Δq/Δt − (qd₀+qd₁)/2| ≤ a_max·Δt/4). Plans add continuity of position and
velocity across joins, a non-overlapping timeline and an optional collision re-check of every sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from planner.trajectory import JointLimits, JointState, TimedPlan, TimedTrajectory, TimingError

InCollision = Callable[[np.ndarray], "str | None"]  # q in the trajectory's joint order -> colliding pair or None

REL_TOL = 1e-6   # relative slack on limits (floating point of the solvers)
ABS_TOL = 1e-9   # absolute slack, rad and rad/s


class TrajectoryInvalidError(TimingError):
    """A timed trajectory or plan failed validation; the message lists the violations."""


@dataclass(frozen=True)
class Violation:
    """One failed check: which, where (segment, joint, time on the segment's clock), the value and the limit."""

    check: str
    segment: str
    joint: str | None
    t_s: float | None
    value: float
    limit: float
    detail: str = ""

    def __str__(self) -> str:
        where = f"segment {self.segment!r}" + (f" joint {self.joint}" if self.joint else "")
        when = "" if self.t_s is None else f" at t = {self.t_s:.4f} s"
        return f"{self.check}: {where}{when}: {self.value:.6g} vs limit {self.limit:.6g}" + (
            f" ({self.detail})" if self.detail else "")


@dataclass(frozen=True)
class ValidationReport:
    """All violations found (worst sample per check and joint) and how many samples were checked."""

    violations: tuple[Violation, ...]
    samples_checked: int

    @property
    def ok(self) -> bool:
        """True when nothing failed."""
        return not self.violations

    def raise_if_failed(self) -> None:
        """Raise TrajectoryInvalidError listing the violations, if any."""
        if self.violations:
            shown = "; ".join(str(v) for v in self.violations[:5])
            more = f" (+{len(self.violations) - 5} more)" if len(self.violations) > 5 else ""
            raise TrajectoryInvalidError(f"{len(self.violations)} violation(s): {shown}{more}")


def _worst_per_joint(check: str, traj: TimedTrajectory, value: np.ndarray, limit: np.ndarray,
                     t: np.ndarray, detail: str = "") -> list[Violation]:
    """Violations where value (K, dof) exceeds limit ((dof,) or (K, dof)) with slack, worst sample per joint."""
    limit = np.broadcast_to(limit, value.shape)
    excess = value - (limit * (1.0 + REL_TOL) + ABS_TOL)
    out = []
    for j in np.flatnonzero((excess > 0).any(axis=0)):
        k = int(np.argmax(excess[:, j]))
        out.append(Violation(check, traj.name, traj.joint_names[j], float(t[k]), float(value[k, j]),
                             float(limit[k, j]), detail))
    return out


def validate_trajectory(traj: TimedTrajectory, limits: JointLimits, *, check_jerk: bool = False,
                        in_collision: InCollision | None = None, collision_stride: int = 1) -> ValidationReport:
    """Check one timed trajectory against `limits` (any superset of its joints); see the module docstring."""
    lim = limits.subset(traj.joint_names)
    t, q, qd, qdd = traj.t, traj.q, traj.qd, traj.qdd
    for key, arr in (("t", t), ("q", q), ("qd", qd), ("qdd", qdd)):
        if not np.all(np.isfinite(arr)):
            k = int(np.argwhere(~np.isfinite(arr.reshape(arr.shape[0], -1)))[0, 0])
            return ValidationReport((Violation("finite", traj.name, None, None, float("nan"), 0.0,
                                               f"{key} has a non-finite value at sample {k}"),), t.shape[0])
    v: list[Violation] = []
    dt = np.diff(t)
    if abs(t[0]) > ABS_TOL:
        v.append(Violation("time", traj.name, None, float(t[0]), float(t[0]), 0.0, "must start at t = 0"))
    if np.any(dt <= 0.0):
        k = int(np.argmax(dt <= 0.0))
        v.append(Violation("time", traj.name, None, float(t[k + 1]), float(dt[k]), 0.0,
                           f"time must strictly increase (sample {k + 1})"))
        return ValidationReport(tuple(v), t.shape[0])
    tk = t[1:]
    v += _worst_per_joint("position below lower limit", traj, -q, -lim.lower, t)
    v += _worst_per_joint("position above upper limit", traj, q, lim.upper, t)
    v += _worst_per_joint("velocity", traj, np.abs(qd), lim.velocity, t)
    v += _worst_per_joint("acceleration", traj, np.abs(qdd), lim.acceleration, t)
    rate_q, rate_qd = np.diff(q, axis=0) / dt[:, None], np.diff(qd, axis=0) / dt[:, None]
    v += _worst_per_joint("mean velocity between samples", traj, np.abs(rate_q), lim.velocity, tk)
    v += _worst_per_joint("mean acceleration between samples", traj, np.abs(rate_qd), lim.acceleration, tk)
    # a position step that the sampled velocities cannot explain within the acceleration limit is a jump
    mismatch = np.abs(rate_q - 0.5 * (qd[1:] + qd[:-1]))
    v += _worst_per_joint("position step inconsistent with velocity", traj, mismatch,
                          np.outer(dt, lim.acceleration) / 4.0, tk, "|Δq/Δt − mean qd| vs a_max·Δt/4, rad/s")
    if check_jerk and lim.jerk is not None:
        rate_qdd = np.diff(qdd, axis=0) / dt[:, None]
        v += _worst_per_joint("mean jerk between samples", traj, np.abs(rate_qdd), lim.jerk, tk)
    checked = t.shape[0]
    if in_collision is not None:
        hits = [(k, in_collision(q[k])) for k in range(0, t.shape[0], max(1, collision_stride))]
        hits = [(k, pair) for k, pair in hits if pair]
        if hits:
            k, pair = hits[0]
            v.append(Violation("collision", traj.name, None, float(t[k]), float(len(hits)), 0.0,
                               f"first at sample {k}: {pair}; value = colliding samples"))
    return ValidationReport(tuple(v), checked)


def validate_plan(plan: TimedPlan, limits: JointLimits, *, start: JointState | None = None,
                  check_jerk: bool = False,
                  in_collision: InCollision | Mapping[str, InCollision] | None = None,
                  pos_tol_rad: float = 1e-6, vel_tol_rad_s: float = 1e-6) -> ValidationReport:
    """Validate every motion of `plan`, the joins between them (and `start`) and the timeline.

    `in_collision` is one callable for all motions or a mapping from motion name to callable (e.g. a carry
    motion checks with the part attached); motions missing from the mapping are not collision-checked.
    """
    v: list[Violation] = []
    checked = 0
    last: dict[str, tuple[float, float, float, str]] = {}  # joint -> (q, qd, t_end on plan clock, motion)
    if start is not None:
        last.update({n: (start.q[i], start.qd[i], 0.0, "start") for i, n in enumerate(start.names)})
    timeline = sorted([(m.t_start_s, m.t_end_s, m.trajectory.name) for m in plan.motions]
                      + [(g.t_start_s, g.t_end_s, f"gripper {g.command.value} {g.arm}") for g in plan.gripper_events])
    for (s0, e0, n0), (s1, _, n1) in zip(timeline, timeline[1:]):
        if s1 < e0 - ABS_TOL:
            v.append(Violation("timeline overlap", n1, None, s1, e0 - s1, 0.0, f"starts before {n0!r} ends"))
    if timeline and timeline[0][0] < -ABS_TOL:
        v.append(Violation("time", timeline[0][2], None, timeline[0][0], timeline[0][0], 0.0, "starts before 0"))
    for m in sorted(plan.motions, key=lambda m: m.t_start_s):
        traj = m.trajectory
        check = in_collision.get(traj.name) if isinstance(in_collision, Mapping) else in_collision
        report = validate_trajectory(traj, limits, check_jerk=check_jerk, in_collision=check)
        v += report.violations
        checked += report.samples_checked
        for j, name in enumerate(traj.joint_names):
            if name not in last:
                continue
            q_prev, qd_prev, t_prev, from_name = last[name]
            # a joint that stopped being commanded holds still, so across a time gap its velocity must be zero
            qd_expected = qd_prev if abs(m.t_start_s - t_prev) <= ABS_TOL else 0.0
            if abs(traj.q[0, j] - q_prev) > pos_tol_rad:
                v.append(Violation("position continuity", traj.name, name, 0.0, abs(traj.q[0, j] - q_prev),
                                   pos_tol_rad, f"jump from where {from_name!r} left it"))
            if abs(traj.qd[0, j] - qd_expected) > vel_tol_rad_s or abs(qd_prev - qd_expected) > vel_tol_rad_s:
                v.append(Violation("velocity continuity", traj.name, name, 0.0,
                                   max(abs(traj.qd[0, j] - qd_expected), abs(qd_prev - qd_expected)),
                                   vel_tol_rad_s, f"after {from_name!r}"))
        last.update({n: (traj.q[-1, j], traj.qd[-1, j], m.t_end_s, traj.name)
                     for j, n in enumerate(traj.joint_names)})
    for name, (_, qd_end, _, from_name) in last.items():
        if abs(qd_end) > vel_tol_rad_s:
            v.append(Violation("velocity continuity", from_name, name, None, abs(qd_end), vel_tol_rad_s,
                               "plan ends with the joint moving"))
    return ValidationReport(tuple(v), checked)
