"""Timed-trajectory value objects (joint limits, sampled trajectories, gripper events, timed plans) and their JSON.

Units: rad, rad/s, rad/s², rad/s³, seconds. Every array is float64; row k of `q`, `qd`, `qdd` belongs to `t[k]`,
and column j to `joint_names[j]`. Times inside a `TimedTrajectory` start at 0; a `TimedPlan` places each one on
the plan's clock with `t_start_s`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Sequence

import numpy as np

from planner.errors import PlannerError

FORMAT_VERSION = 1


class TimingError(PlannerError):
    """Bad timing input or an impossible time parameterization; the message names the segment and the joint."""


class PathKind(str, Enum):
    """What a motion segment is for; Cartesian segments get a TCP-speed cap on top of the joint limits."""

    JOINT = "joint"          # free or carry motion from the motion planner
    CARTESIAN = "cartesian"  # approach, lift, insert, retract


class GripperCommand(str, Enum):
    """A gripper action between motion segments."""

    OPEN = "open"
    CLOSE = "close"


def _vector(name: str, values: Any, dof: int, what: str) -> np.ndarray:
    """`values` as a finite float64 (dof,) array, else a TimingError naming `what`."""
    arr = np.array(values, dtype=float).reshape(-1) if np.ndim(values) else np.full(dof, float(values))
    if arr.shape != (dof,):
        raise TimingError(f"{what}.{name}: expected {dof} values (one per joint), got {arr.shape[0]}")
    return arr


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits in `names` order: position lower/upper (rad), velocity (rad/s), acceleration (rad/s²),
    optional jerk (rad/s³; None = not jerk-limited)."""

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray | None = None

    def __post_init__(self) -> None:
        names = tuple(self.names)
        object.__setattr__(self, "names", names)
        dof = len(names)
        if dof == 0 or len(set(names)) != dof:
            raise TimingError(f"limits.names must be non-empty and unique, got {names!r}")
        for key in ("lower", "upper", "velocity", "acceleration") + (("jerk",) if self.jerk is not None else ()):
            arr = _vector(key, getattr(self, key), dof, "limits")
            object.__setattr__(self, key, arr)
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise TimingError(f"limits.{key}[{names[bad[0]]}] = {arr[bad[0]]}: must be finite")
            if key in ("velocity", "acceleration", "jerk"):
                bad = np.flatnonzero(arr <= 0.0)
                if bad.size:
                    raise TimingError(
                        f"limits.{key}[{names[bad[0]]}] = {arr[bad[0]]}: must be > 0 (a symmetric bound)"
                    )
        bad = np.flatnonzero(self.lower >= self.upper)
        if bad.size:
            j = bad[0]
            raise TimingError(
                f"limits for joint {names[j]}: lower {self.lower[j]} must be below upper {self.upper[j]} rad"
            )

    @property
    def dof(self) -> int:
        """Number of joints."""
        return len(self.names)

    def subset(self, names: Sequence[str]) -> JointLimits:
        """The limits of `names`, in that order."""
        index = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise TimingError(f"no limits for joint(s) {missing}; limits know {list(self.names)}")
        idx = [index[n] for n in names]
        return JointLimits(
            names=tuple(names),
            lower=self.lower[idx],
            upper=self.upper[idx],
            velocity=self.velocity[idx],
            acceleration=self.acceleration[idx],
            jerk=None if self.jerk is None else self.jerk[idx],
        )

    def scaled(self, velocity_scale: float = 1.0, acceleration_scale: float = 1.0,
               jerk_scale: float = 1.0) -> JointLimits:
        """Copy with velocity/acceleration/jerk limits multiplied by the given factors (positions unchanged)."""
        return JointLimits(
            names=self.names,
            lower=self.lower,
            upper=self.upper,
            velocity=self.velocity * velocity_scale,
            acceleration=self.acceleration * acceleration_scale,
            jerk=None if self.jerk is None else self.jerk * jerk_scale,
        )


@dataclass(frozen=True)
class JointState:
    """Joint positions (rad), velocities (rad/s) and accelerations (rad/s²) of `names`."""

    names: tuple[str, ...]
    q: np.ndarray
    qd: np.ndarray | None = None
    qdd: np.ndarray | None = None

    def __post_init__(self) -> None:
        names = tuple(self.names)
        object.__setattr__(self, "names", names)
        dof = len(names)
        for key in ("q", "qd", "qdd"):
            value = getattr(self, key)
            arr = np.zeros(dof) if value is None else _vector(key, value, dof, "state")
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise TimingError(f"state.{key}[{names[bad[0]]}] = {arr[bad[0]]}: must be finite")
            object.__setattr__(self, key, arr)


@dataclass(frozen=True)
class TimedTrajectory:
    """One timed motion sampled at the control rate: t (K,) s from 0, q/qd/qdd (K, dof) in `joint_names` order."""

    name: str
    kind: PathKind
    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        object.__setattr__(self, "kind", PathKind(self.kind))
        dof = len(self.joint_names)
        t = np.asarray(self.t, dtype=float).reshape(-1)
        object.__setattr__(self, "t", t)
        for key in ("q", "qd", "qdd"):
            arr = np.asarray(getattr(self, key), dtype=float)
            if arr.shape != (t.shape[0], dof):
                raise TimingError(
                    f"trajectory {self.name!r}: {key} has shape {arr.shape}, expected ({t.shape[0]}, {dof})"
                )
            object.__setattr__(self, key, arr)
        if t.shape[0] < 1:
            raise TimingError(f"trajectory {self.name!r}: needs at least 1 sample (1 = already at rest)")

    @property
    def duration(self) -> float:
        """Duration in seconds."""
        return float(self.t[-1] - self.t[0])

    @property
    def start(self) -> JointState:
        """State at the first sample."""
        return JointState(self.joint_names, self.q[0], self.qd[0], self.qdd[0])

    @property
    def end(self) -> JointState:
        """State at the last sample."""
        return JointState(self.joint_names, self.q[-1], self.qd[-1], self.qdd[-1])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (lists of floats)."""
        return {
            "name": self.name,
            "kind": self.kind.value,
            "joint_names": list(self.joint_names),
            "duration_s": self.duration,
            "t": self.t.tolist(),
            "q": self.q.tolist(),
            "qd": self.qd.tolist(),
            "qdd": self.qdd.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TimedTrajectory:
        """Inverse of `to_dict`."""
        try:
            dof = len(data["joint_names"])
            return cls(
                name=str(data["name"]),
                kind=PathKind(data["kind"]),
                joint_names=tuple(data["joint_names"]),
                t=np.asarray(data["t"], dtype=float),
                q=np.asarray(data["q"], dtype=float).reshape(-1, dof),
                qd=np.asarray(data["qd"], dtype=float).reshape(-1, dof),
                qdd=np.asarray(data["qdd"], dtype=float).reshape(-1, dof),
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise TimingError(
                f"bad timed trajectory JSON ({exc!r}); expected keys name, kind, joint_names, t, q, qd, qdd"
            ) from exc


@dataclass(frozen=True)
class GripperEvent:
    """A gripper action on the plan clock: `arm` ("left"/"right"), open or close, start time and duration (s)."""

    arm: str
    command: GripperCommand
    t_start_s: float
    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "arm", str(self.arm.value if isinstance(self.arm, Enum) else self.arm))
        object.__setattr__(self, "command", GripperCommand(self.command))
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0.0):
            raise TimingError(f"gripper event on {self.arm}: duration_s = {self.duration_s}, must be finite >= 0")

    @property
    def t_end_s(self) -> float:
        """End time on the plan clock (s)."""
        return self.t_start_s + self.duration_s


@dataclass(frozen=True)
class PlannedTrajectory:
    """A timed trajectory placed on the plan clock at `t_start_s`."""

    t_start_s: float
    trajectory: TimedTrajectory

    @property
    def t_end_s(self) -> float:
        """End time on the plan clock (s)."""
        return self.t_start_s + self.trajectory.duration


@dataclass(frozen=True)
class TimedPlan:
    """Motions and gripper events on one clock; the robot's cycle time is when the last of them ends."""

    control_rate_hz: float
    motions: tuple[PlannedTrajectory, ...] = field(default_factory=tuple)
    gripper_events: tuple[GripperEvent, ...] = field(default_factory=tuple)

    @property
    def cycle_time_s(self) -> float:
        """Time from the plan's start until the last motion or gripper action ends (s)."""
        ends = [m.t_end_s for m in self.motions] + [g.t_end_s for g in self.gripper_events]
        return max(ends, default=0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; see docs/plan-format.md, "Timed trajectories"."""
        return {
            "format": "timed-plan",
            "version": FORMAT_VERSION,
            "control_rate_hz": self.control_rate_hz,
            "cycle_time_s": self.cycle_time_s,
            "motions": [{"t_start_s": m.t_start_s, **m.trajectory.to_dict()} for m in self.motions],
            "gripper_events": [
                {"arm": g.arm, "command": g.command.value, "t_start_s": g.t_start_s, "duration_s": g.duration_s}
                for g in self.gripper_events
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TimedPlan:
        """Inverse of `to_dict`; rejects other formats and versions."""
        if data.get("format") != "timed-plan" or data.get("version") != FORMAT_VERSION:
            raise TimingError(
                f"not a timed plan: format={data.get('format')!r} version={data.get('version')!r}; "
                f"expected format='timed-plan' version={FORMAT_VERSION}"
            )
        try:
            motions = tuple(
                PlannedTrajectory(float(m["t_start_s"]), TimedTrajectory.from_dict(m)) for m in data["motions"]
            )
            events = tuple(
                GripperEvent(str(g["arm"]), GripperCommand(g["command"]), float(g["t_start_s"]),
                             float(g["duration_s"]))
                for g in data["gripper_events"]
            )
            return cls(float(data["control_rate_hz"]), motions, events)
        except (KeyError, ValueError, TypeError) as exc:
            raise TimingError(f"bad timed plan JSON ({exc!r})") from exc

    def to_json(self) -> str:
        """The plan as a JSON string (strict JSON: a non-finite number is an error, not `NaN`)."""
        try:
            return json.dumps(self.to_dict(), allow_nan=False)
        except ValueError as exc:
            raise TimingError(f"timed plan holds non-finite numbers ({exc}); run validate_plan on it") from exc

    @classmethod
    def from_json(cls, text: str) -> TimedPlan:
        """Parse `to_json` output."""
        try:
            return cls.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise TimingError(f"timed plan is not valid JSON: {exc}") from exc
