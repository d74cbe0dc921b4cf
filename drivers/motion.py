"""Trajectory sampling and the ruckig safe stop used by every backend (joint space, rad, s)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from drivers.base import JointTrajectory
from drivers.errors import DriverError

log = logging.getLogger(__name__)


def sample(traj: JointTrajectory, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration at time t_s, linearly interpolated between samples, clamped to the ends."""
    t = traj.times_s
    if t_s <= t[0]:
        return traj.positions[0].copy(), traj.velocities[0].copy(), traj.accelerations[0].copy()
    if t_s >= t[-1]:
        return traj.positions[-1].copy(), traj.velocities[-1].copy(), traj.accelerations[-1].copy()
    i = int(np.searchsorted(t, t_s, side="right")) - 1
    w = (t_s - t[i]) / (t[i + 1] - t[i])
    lerp = lambda x: (1.0 - w) * x[i] + w * x[i + 1]  # noqa: E731 - tiny local helper
    return lerp(traj.positions), lerp(traj.velocities), lerp(traj.accelerations)


def expand(traj: JointTrajectory, all_names: tuple[str, ...], q_hold: np.ndarray) -> JointTrajectory:
    """The same trajectory over all_names; joints it does not mention hold q_hold (rad, all_names order)."""
    pos = {n: i for i, n in enumerate(traj.joint_names)}
    n = len(traj.times_s)
    q = np.tile(np.asarray(q_hold, dtype=np.float64), (n, 1))
    v, a = np.zeros_like(q), np.zeros_like(q)
    for k, name in enumerate(all_names):
        if name in pos:
            q[:, k], v[:, k], a[:, k] = traj.positions[:, pos[name]], traj.velocities[:, pos[name]], \
                traj.accelerations[:, pos[name]]
    return JointTrajectory(all_names, traj.times_s, q, v, a)


@dataclass
class StopProfile:
    """A ruckig stop from a moving state to rest: at(t) gives (q, v, a) for t in [0, duration_s]."""

    trajectory: Trajectory
    duration_s: float

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """State t_s seconds after the stop began (held at rest after duration_s)."""
        p, v, a = self.trajectory.at_time(min(max(t_s, 0.0), self.duration_s))
        if t_s >= self.duration_s:
            return np.asarray(p), np.zeros(len(p)), np.zeros(len(p))
        return np.asarray(p), np.asarray(v), np.asarray(a)

    def samples(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Times (K,) and positions (K, J) every dt_s up to and including the end of the stop."""
        if self.duration_s > 0:
            ts = np.append(np.arange(dt_s, self.duration_s, dt_s), self.duration_s)
        else:
            ts = np.array([0.0])
        return ts, np.array([self.at(float(t))[0] for t in ts])


def _brake_distance(u: np.ndarray, b: np.ndarray, A: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Distance of the time-optimal stop from speed u >= 0 with acceleration b along it (|b| <= A)."""
    full = u + b * b / (2 * J) >= A * A / J          # the deceleration reaches -A (else a triangular profile)
    a_p = np.maximum(np.where(full, A, np.sqrt(np.maximum(J * u + b * b / 2, 0.0))), 1e-12)
    t1 = np.maximum((b + a_p) / J, 0.0)
    t2 = np.maximum((u + b * b / (2 * J) - a_p * a_p / J) / a_p, 0.0)
    x, vv, aa = np.zeros_like(u), u, b
    for t, j in ((t1, -J), (t2, 0.0 * J), (a_p / J, J)):   # jerk -J, hold -a_p, jerk +J
        x = x + vv * t + aa * t**2 / 2 + j * t**3 / 6
        vv = vv + aa * t + j * t**2 / 2
        aa = aa + j * t
    return x


def stop_extent(q: np.ndarray, v: np.ndarray, a: np.ndarray, max_acceleration: np.ndarray,
                max_jerk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest position (rad) each joint reaches during its time-optimal jerk-limited stop from (q, v, a).

    Arrays broadcast over (..., J). This is the stop of `plan_stop` without synchronization, the shortest one.
    """
    q, v, a = (np.asarray(x, dtype=np.float64) for x in (q, v, a))
    s = np.where(v != 0, np.sign(v), np.where(a != 0, np.sign(a), 1.0))       # the direction of travel
    u, A, J = s * v, np.broadcast_to(max_acceleration, v.shape), np.broadcast_to(max_jerk, v.shape)
    b = np.clip(s * a, -A, A)
    # decelerating so hard that easing the deceleration off already passes v = 0: it then stops backwards
    over = (b < 0) & (u <= b * b / (2 * J))
    t = np.where(over, (-b - np.sqrt(np.maximum(b * b - 2 * J * u, 0.0))) / J, 0.0)
    d_over = u * t + b * t**2 / 2 + J * t**3 / 6
    back = d_over - _brake_distance(np.zeros_like(u), -(b + J * t), A, J)
    ends = np.stack([np.zeros_like(u), np.where(over, d_over, _brake_distance(u, b, A, J)), np.where(over, back, 0.0)])
    return q + np.min(s * ends, axis=0), q + np.max(s * ends, axis=0)


def _ruckig_stop(q, v, a, max_velocity, max_acceleration, max_jerk, sync: Synchronization) -> Trajectory:
    dof = len(q)
    inp = InputParameter(dof)
    inp.control_interface = ControlInterface.Velocity       # the target is "v = 0", wherever that happens
    inp.synchronization = sync
    inp.current_position = [float(x) for x in q]
    inp.current_velocity = [float(x) for x in v]
    # ruckig rejects a start acceleration beyond its limit; the validator already bounds it, clip rounding
    inp.current_acceleration = [float(x) for x in np.clip(a, -max_acceleration, max_acceleration)]
    inp.target_velocity = [0.0] * dof
    inp.target_acceleration = [0.0] * dof
    inp.max_velocity = [float(x) for x in np.maximum(max_velocity, np.abs(v))]
    inp.max_acceleration = [float(x) for x in max_acceleration]
    inp.max_jerk = [float(x) for x in max_jerk]
    traj = Trajectory(dof)
    try:
        res = Ruckig(dof).calculate(inp, traj)
    except Exception as exc:  # ruckig raises RuckigError for inconsistent inputs
        raise DriverError(f"ruckig could not plan a safe stop from v={list(v)}: {exc}") from exc
    if res not in (Result.Working, Result.Finished):
        raise DriverError(f"ruckig safe stop failed with {res} from v={list(v)}, a={list(a)}")
    return traj


def plan_stop(q: np.ndarray, v: np.ndarray, a: np.ndarray, max_velocity: np.ndarray, max_acceleration: np.ndarray,
              max_jerk: np.ndarray, lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> StopProfile:
    """Jerk-limited stop to zero velocity from (q, v, a) that stays inside [lower, upper] when it can.

    The straight-line stop (ruckig Phase sync) is used when its positions stay inside the limits (or where the
    joint already was); otherwise every joint stops on its own shortest profile, which is what the bridge's
    admission check guarantees to stay inside.
    """
    traj = _ruckig_stop(q, v, a, max_velocity, max_acceleration, max_jerk, Synchronization.Phase)
    if lower is not None and upper is not None:
        lo, hi = np.minimum(lower, q), np.maximum(upper, q)
        ext = traj.position_extrema
        if any(e.min < lo[j] or e.max > hi[j] for j, e in enumerate(ext)):
            traj = _ruckig_stop(q, v, a, max_velocity, max_acceleration, max_jerk, Synchronization.No)
            bad = [j for j, e in enumerate(traj.position_extrema) if e.min < lo[j] - 1e-9 or e.max > hi[j] + 1e-9]
            if bad:
                log.error("safe stop from v=%s leaves the position limits of joints %s", list(v), bad)
    return StopProfile(traj, float(traj.duration))
