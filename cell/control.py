"""Wire messages and key expressions of the cell's remote control (JSON, schema version 1; docs/protocol.md §4).

Keys live under cell/<cell_id>/control/. Commands (teach, plan, run) are queryables that reply at once —
`accepted` with the job id, or `busy`/`rejected` — and report the work on `control/events`, ending with one
`result` event per job. `stop` and `status` are queryables that always answer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal, TypeVar

from pydantic import BaseModel, Field, ValidationError

from cell.errors import CellError
from drivers.keys import RobotKeys
from drivers.messages import WIRE_CONFIG, Report, VersionedMessage, schema_problems

COMMANDS = ("teach", "plan", "run")
MAX_PATH_CHARS = 4096                  # a path or source in a request
# the closed loop's run outcomes too (cell.workflow.Outcome): assembled, assembled_out_of_tolerance, slipped
JobStatus = Literal["done", "planned", "stopped", "fault", "refused", "failed", "error", "assembled",
                    "assembled_out_of_tolerance", "slipped"]


@dataclass(frozen=True)
class ControlKeys:
    """Key expressions of one cell's control service."""

    cell_id: str

    def __post_init__(self) -> None:
        RobotKeys(self.cell_id)            # same cell-id rule as the robot keys (raises DriverError)

    @property
    def root(self) -> str:
        """cell/<id>/control"""
        return f"cell/{self.cell_id}/control"

    def command(self, name: str) -> str:
        """Queryable of a command: status, teach, plan, run or stop."""
        if name not in ("status", "stop", *COMMANDS):
            raise CellError(f"unknown control command {name!r}; valid: status, teach, plan, run, stop")
        return f"{self.root}/{name}"

    @property
    def events(self) -> str:
        """Job events published by the service."""
        return f"{self.root}/events"

    @property
    def alive(self) -> str:
        """Liveliness token of the service."""
        return f"{self.root}/alive"


_Msg = VersionedMessage   # one base for the robot and the control protocol (same schema version)


# -- requests ---------------------------------------------------------------------------------------------------
class TeachRequest(_Msg):
    """Teach X_AB from `source` (MCAP path, image folder, camera index/URL, `synthetic`; None = the cell file's)."""

    source: str | None = Field(None, max_length=MAX_PATH_CHARS)
    max_frames: int = Field(60, ge=1, le=1000)


class PlanRequest(_Msg):
    """Plan (and time and check) from the parts perceived in `scene`, or the cell file's poses when None."""

    scene: str | None = Field(None, max_length=MAX_PATH_CHARS)
    time_limit_s: float | None = Field(None, gt=0, le=3600)


class RunRequest(_Msg):
    """Perceive `scene`, plan (or load `plan`, a plan file on the service's machine), time, check, execute."""

    scene: str | None = Field(None, max_length=MAX_PATH_CHARS)
    plan: str | None = Field(None, max_length=MAX_PATH_CHARS)
    dry_run: bool = False
    time_limit_s: float | None = Field(None, gt=0, le=3600)


class StopRequest(_Msg):
    """Stop whatever runs: the robot stops safely, nothing else starts."""

    reason: str = Field("", max_length=1000)


REQUESTS: dict[str, type[_Msg]] = {"teach": TeachRequest, "plan": PlanRequest, "run": RunRequest}


# -- replies ----------------------------------------------------------------------------------------------------
class RunningJob(BaseModel):
    """The job in progress: command, id, start stamp (ns, UNIX time) and its last stage."""

    model_config = WIRE_CONFIG
    command: str
    job_id: str
    since_ns: int
    stage: str = ""
    stopping: bool = False


class JobResult(BaseModel):
    """How a job ended; `run_log` is its MCAP file, `plan_file`/`teach_file` what it wrote (paths on the service)."""

    model_config = WIRE_CONFIG
    job_id: str
    command: str
    status: JobStatus
    stage: str = ""
    message: str = ""
    run_log: str | None = None
    plan_file: str | None = None
    teach_file: str | None = None
    summary: Report = Field(default_factory=dict)
    timings_s: Report = Field(default_factory=dict)
    report: Report | None = None
    started_ns: int = 0
    finished_ns: int = 0


class CommandReply(_Msg):
    """Reply to teach/plan/run: accepted (job started), busy (another job runs) or rejected (bad request)."""

    status: Literal["accepted", "busy", "rejected"]
    command: str
    job_id: str | None = None
    run_log: str | None = None
    running: RunningJob | None = None
    message: str = ""


class StopReply(_Msg):
    """Reply to stop: what was stopped (None when idle) and whether the robot's safe stop was requested."""

    ok: bool
    stopped: RunningJob | None = None
    robot_stop_sent: bool = False
    message: str = ""


class StatusReply(_Msg):
    """The service's state: idle or busy (with the running job), the last job's result, the bridge's liveliness."""

    cell_id: str
    state: Literal["idle", "busy"]
    running: RunningJob | None = None
    last_result: JobResult | None = None
    bridge_alive: bool
    log_dir: str
    stamp_ns: int


class ControlEvent(_Msg):
    """One event of job `job_id`: started, stage, progress, warning or result (which carries the JobResult)."""

    seq: int                       # per service, increasing by one: a gap means an event was missed
    job_id: str
    command: str
    kind: Literal["started", "stage", "progress", "warning", "result"]
    stage: str = ""
    message: str = ""
    step: int | None = None        # progress: steps done so far (1-based) of `steps`
    steps: int | None = None
    data: Report = Field(default_factory=dict)
    result: JobResult | None = None
    stamp_ns: int = 0


M = TypeVar("M", bound=BaseModel)


def now_ns() -> int:
    """UNIX time in integer nanoseconds."""
    return time.time_ns()


def encode(msg: BaseModel) -> bytes:
    """JSON bytes of a message."""
    return msg.model_dump_json().encode()


def decode(model: type[M], payload: bytes | None) -> M:
    """Parse and validate a payload (empty = all defaults); CellError listing every schema problem otherwise."""
    try:
        return model.model_validate_json(payload) if payload else model()
    except ValidationError as exc:
        problems = "; ".join(schema_problems(exc))
        raise CellError(f"invalid {model.__name__}: {problems} (see docs/protocol.md §4)") from exc
