"""Wire messages of the robot protocol (JSON, schema version 1), defined once as pydantic models."""

from __future__ import annotations

from typing import Annotated, Literal, TypeVar

import math

import numpy as np
from pydantic import AllowInfNan, BaseModel, BeforeValidator, ConfigDict, Field, JsonValue, ValidationError
from pydantic import field_validator, model_validator

from drivers.base import JointTrajectory, RobotState
from drivers.errors import DriverError

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024     # a larger trajectory payload is refused unread
MAX_SMALL_PAYLOAD_BYTES = 16 * 1024     # the same for stop, gripper and fault commands
MAX_SAMPLES = 60_000                    # samples of one trajectory (5 min at 200 Hz)
MAX_JOINTS = 64                         # joint names of one trajectory
MAX_VIOLATIONS = 50                     # violations listed in one reply (the message gives the total)


# every wire model: unknown fields are errors; strict: no "1" -> 1 or "yes" -> True; a NaN or inf float is refused
# when the message is built or read (JSON has no such numbers: they would be sent as null)
WIRE_CONFIG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class VersionedMessage(BaseModel):
    """Common base of every wire message (robot and control keys): unknown fields are errors, every message
    carries the schema version."""

    model_config = WIRE_CONFIG
    version: int = SCHEMA_VERSION

    @field_validator("version")
    @classmethod
    def _known_version(cls, v: int) -> int:
        if v != SCHEMA_VERSION:
            raise ValueError(f"unsupported schema version {v}; this side speaks version {SCHEMA_VERSION}")
        return v


_Msg = VersionedMessage


def _finite_or_none(v: object) -> object:
    """v with every NaN or inf float, also inside lists and dicts, replaced by None (lists for tuples)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_or_none(x) for x in v]
    return v


# a number a report gives (a violation's value, a summary's figure): one that is not finite (not measured, or a
# hostile trajectory's overflow) is reported as None, so the report still goes out and reads back equal
Reported = Annotated[float | None, BeforeValidator(_finite_or_none)]
Report = Annotated[dict[str, JsonValue], BeforeValidator(_finite_or_none)]   # free-form JSON object


class Violation(BaseModel):
    """One reason a trajectory was refused: what (kind), where (joint, sample index, time), value vs limit."""

    model_config = WIRE_CONFIG
    kind: str
    message: str
    joint: str | None = None
    index: int | None = None
    time_s: Reported = None
    value: Reported = None
    limit: Reported = None
    count: int = 1                       # how many samples of this joint broke this rule (index/value = the worst)


# a trajectory sample may be NaN or inf here, so that the check reports each one with its place (`not_finite`);
# such a message is written with JSON's NaN/Infinity constants, which this side reads back
_Sample = Annotated[float, AllowInfNan(True)]


class TrajectoryMsg(_Msg):
    """A timed joint trajectory to execute: times (s, from 0), positions (rad), velocities (rad/s),
    accelerations (rad/s^2)."""

    model_config = ConfigDict(ser_json_inf_nan="constants")
    id: str = Field(min_length=1, max_length=64)
    joint_names: list[Annotated[str, Field(max_length=64)]] = Field(min_length=1, max_length=MAX_JOINTS)
    times: list[_Sample] = Field(min_length=2, max_length=MAX_SAMPLES)
    positions: list[Annotated[list[_Sample], Field(max_length=MAX_JOINTS)]] = Field(max_length=MAX_SAMPLES)
    velocities: list[Annotated[list[_Sample], Field(max_length=MAX_JOINTS)]] = Field(max_length=MAX_SAMPLES)
    accelerations: list[Annotated[list[_Sample], Field(max_length=MAX_JOINTS)]] = Field(max_length=MAX_SAMPLES)
    client_token: str | None = Field(None, max_length=256)   # liveliness key of the commander; stop if it vanishes

    @model_validator(mode="after")
    def _shapes(self) -> "TrajectoryMsg":
        n, j = len(self.times), len(self.joint_names)
        for name in ("positions", "velocities", "accelerations"):
            rows = getattr(self, name)
            if len(rows) != n:
                raise ValueError(f"{name} has {len(rows)} rows; expected one per time ({n})")
            bad = [i for i, r in enumerate(rows) if len(r) != j]
            if bad:
                raise ValueError(f"{name} rows {bad[:10]} do not have {j} values (one per joint name)")
        return self


class TrajectoryReply(_Msg):
    """Reply to a trajectory query: accepted (with the id and duration) or rejected with every violation."""

    id: str | None = None
    status: Literal["accepted", "rejected"]
    duration_s: float = 0.0
    violations: list[Violation] = Field(default_factory=list)
    message: str = ""


class GripperMsg(_Msg):
    """Open or close one gripper; while a trajectory runs only its owner may, and only with while_moving."""

    arm: Literal["left", "right"]
    command: Literal["open", "close"]
    opening_m: float | None = Field(default=None, gt=0.0, le=0.5)   # open to this jaw width, m (backends that can)
    client_token: str | None = Field(None, max_length=256)    # the sender's liveliness key (robot/clients/<id>)
    while_moving: bool = False           # the plan actuates the gripper while an arm moves (refused otherwise)


class GripperReply(_Msg):
    """Sent when the gripper motion has finished (or failed)."""

    ok: bool
    arm: str | None = None
    state: Literal["open", "closed", "unknown"] = "unknown"
    message: str = ""


class StopMsg(_Msg):
    """Safe stop of the running trajectory (no-op when idle)."""

    reason: str = Field("", max_length=1000)


class StopReply(_Msg):
    """Sent once the stop profile has been computed and started; stop_duration_s is ruckig's predicted stop time."""

    ok: bool
    stopped_id: str | None = None
    stop_duration_s: float = 0.0
    message: str = ""


class EventMsg(_Msg):
    """Execution event for trajectory `id`: accepted, progress (t_s of duration_s), done, stopped or fault."""

    kind: Literal["accepted", "progress", "done", "stopped", "fault"]
    id: str | None = None
    t_s: float = 0.0
    duration_s: float = 0.0
    message: str = ""
    stamp_ns: int = 0


class JointStateMsg(_Msg):
    """Joint state: positions (rad), velocities (rad/s), gripper states, stamp (ns, UNIX time), running
    trajectory id."""

    stamp_ns: int
    names: list[str]
    positions: list[float]
    velocities: list[float]
    grippers: dict[str, Literal["open", "closed", "opening", "closing", "unknown"]] = Field(default_factory=dict)
    executing: str | None = None


class JointFaultSpec(BaseModel):
    """A simulated servo fault of one joint at a fraction of the next trajectory's duration."""

    model_config = WIRE_CONFIG
    joint: str
    at_fraction: float = Field(ge=0.0, le=1.0)


_NudgeM = Annotated[float, Field(ge=-1.0, le=1.0)]     # m: a nudge moves a part at most 1 m per axis


class NudgeSpec(BaseModel):
    """Sim fault: move a part by xyz_m (W) and yaw_deg as the at_trajectory-th next trajectory starts (0: the next)."""

    model_config = WIRE_CONFIG
    part: str = Field(min_length=1, max_length=64)
    xyz_m: tuple[_NudgeM, _NudgeM, _NudgeM]
    yaw_deg: float = Field(default=0.0, ge=-180.0, le=180.0)
    at_trajectory: int = Field(default=0, ge=0, le=10_000)


class FaultMsg(_Msg):
    """Test-only fault switches of the mock and sim backends; unset fields keep their current value."""

    drop_state: bool | None = None
    reject_next: bool | None = None
    delay_s: float | None = Field(default=None, ge=0.0, le=10.0)
    die_at_fraction: float | None = Field(default=None, ge=0.0, le=1.0)
    joint_fault: JointFaultSpec | None = None
    friction: float | None = Field(default=None, gt=0.0, le=2.0)    # sim: mu of pads and parts (a slipping grasp)
    nudge: NudgeSpec | None = None                                  # sim: a part moved before its pick
    topple: str | None = Field(default=None, min_length=1, max_length=64)   # sim: this part falls over when next let go
    slow_step_s: float | None = Field(default=None, ge=0.0, le=1.0)   # sim: each physics step takes this long (wall)
    clear: bool = False                 # reset every switch before applying the others


class SimPartsMsg(_Msg):
    """Sim only: the parts' true poses X_WP (4x4 row-major, m) and the sim time (s)."""

    stamp_ns: int
    sim_time_s: float
    poses: dict[str, list[list[float]]]
    busy_sim_s: float = 0.0              # sim time stepped while something moved ...
    busy_wall_s: float = 0.0             # ... and the wall time that took (their ratio: the real-time factor)


class SimContactMsg(_Msg):
    """Sim only: a contact between bodies a and b (parts, `left_hand`, `right_hand`, `table`, `robot`) began or
    ended."""

    kind: Literal["begin", "end"]
    a: str
    b: str
    t_s: float
    stamp_ns: int


class FaultReply(_Msg):
    """The fault switches in force after the request."""

    ok: bool
    active: Report = Field(default_factory=dict)
    message: str = ""


M = TypeVar("M", bound=BaseModel)


def encode(msg: BaseModel) -> bytes:
    """JSON bytes of a message."""
    return msg.model_dump_json().encode()


def _place(loc: tuple) -> str:
    """A field path as text; a key that is not printable is quoted, so a hostile key cannot add lines."""
    return ".".join(p if isinstance(p, str) and p.isprintable() else repr(p) if isinstance(p, str) else str(p)
                    for p in loc) or "(message)"


def schema_problems(exc: ValidationError, limit: int | None = None, skip: int = 0) -> list[str]:
    """One line per pydantic error (at most `limit`): the field path (less its first `skip` parts, such as a union
    tag) and what is wrong there."""
    return [f"{_place(e['loc'][skip:])}: {e['msg']}"
            for e in exc.errors(include_url=False, include_input=False)[:limit]]


def schema_violations(exc: ValidationError, limit: int = MAX_VIOLATIONS) -> list[Violation]:
    """One 'schema' violation per pydantic error (at most `limit`), naming the field path."""
    return [Violation(kind="schema", message=text) for text in schema_problems(exc, limit)]


def decode(model: type[M], payload: bytes | None) -> M:
    """Parse and validate a payload; DriverError listing every schema problem otherwise."""
    if not payload:
        raise DriverError(f"empty payload; expected a JSON {model.__name__} (see docs/protocol.md)")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DriverError(f"payload of {len(payload)} bytes is over the limit of {MAX_PAYLOAD_BYTES} bytes")
    try:
        return model.model_validate_json(payload)
    except ValidationError as exc:
        problems = "; ".join(schema_problems(exc, 10))
        more = f" (+{exc.error_count() - 10} more)" if exc.error_count() > 10 else ""
        raise DriverError(f"invalid {model.__name__}: {problems}{more}") from exc


def trajectory_to_msg(traj: JointTrajectory, traj_id: str, client_token: str | None = None) -> TrajectoryMsg:
    """Wire form of a JointTrajectory; times are shifted to start at 0."""
    for name in ("times_s", "positions", "velocities", "accelerations"):
        if not np.all(np.isfinite(getattr(traj, name))):
            raise DriverError(f"trajectory {name} contains NaN or inf; every value must be finite")
    return TrajectoryMsg(id=traj_id, joint_names=list(traj.joint_names),
                         times=(traj.times_s - traj.times_s[0]).tolist(),
                         positions=traj.positions.tolist(), velocities=traj.velocities.tolist(),
                         accelerations=traj.accelerations.tolist(), client_token=client_token)


def msg_to_trajectory(msg: TrajectoryMsg) -> JointTrajectory:
    """JointTrajectory from its wire form (no limit checks; see drivers.validation)."""
    return JointTrajectory(tuple(msg.joint_names), np.array(msg.times), np.array(msg.positions),
                           np.array(msg.velocities), np.array(msg.accelerations))


def state_from_msg(msg: JointStateMsg) -> RobotState:
    """RobotState from its wire form."""
    return RobotState(tuple(msg.names), np.array(msg.positions), np.array(msg.velocities), dict(msg.grippers),
                      msg.stamp_ns, msg.executing)
