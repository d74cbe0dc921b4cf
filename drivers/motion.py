"""Trajectory sampling and the ruckig safe stop used by every backend (joint space, rad, s)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from drivers.base import JointTrajectory
from drivers.errors import DriverError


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
        ts = np.append(np.arange(dt_s, self.duration_s, dt_s), self.duration_s) if self.duration_s > 0 else np.array([0.0])
        return ts, np.array([self.at(float(t))[0] for t in ts])


def plan_stop(q: np.ndarray, v: np.ndarray, a: np.ndarray, max_velocity: np.ndarray, max_acceleration: np.ndarray,
              max_jerk: np.ndarray) -> StopProfile:
    """Time-optimal jerk-limited stop to zero velocity (ruckig Velocity interface, Phase sync) from (q, v, a)."""
    dof = len(q)
    inp = InputParameter(dof)
    inp.control_interface = ControlInterface.Velocity       # the target is "v = 0", wherever that happens
    inp.synchronization = Synchronization.Phase             # straight stopping line when v and a are collinear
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
    return StopProfile(traj, float(traj.duration))
