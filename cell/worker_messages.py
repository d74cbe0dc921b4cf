"""Messages between the control service and its worker process (JSON over a socketpair, one message per frame).

To the worker: a `JobOrder`, then a `StopOrder` at any time. From the worker: `WorkerReady`, any number of
`WorkerEvent`s, then one `WorkerResult`. Every message names its `type`; a frame that is not one of these is an
error naming what was received.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, Field, TypeAdapter, ValidationError

from cell.control import JobStatus
from cell.errors import CellError
from drivers.messages import WIRE_CONFIG, Report, schema_problems


EXECUTOR_STAGES = ("execute", "gripper")     # the executor's stages: the robot may be moving during them


class _Base(BaseModel):
    model_config = WIRE_CONFIG


class JobOrder(_Base):
    """The one job a worker runs: teach, plan or run, with its request and run-log path."""

    type: Literal["job"] = "job"
    job_id: str
    command: Literal["teach", "plan", "run"]
    request: Report
    run_log: str
    time_factor: float | None = None


class StopOrder(_Base):
    """Stop the job: the executor stops the robot safely and starts nothing more."""

    type: Literal["stop"] = "stop"
    reason: str = ""


class WorkerReady(_Base):
    """The worker has loaded its cell and waits for a job."""

    type: Literal["ready"] = "ready"


class WorkerEvent(_Base):
    """A stage change, an executor step (progress: `step` of `steps`, 1-based) or a forwarded warning."""

    type: Literal["event"] = "event"
    kind: Literal["stage", "progress", "warning"]
    stage: str = ""
    message: str = ""
    step: int | None = None
    steps: int | None = None
    data: Report = Field(default_factory=dict)


class WorkerResult(_Base):
    """How the job ended (the service adds the job's id, command, run log and times)."""

    type: Literal["result"] = "result"
    status: JobStatus
    stage: str = ""
    message: str = ""
    plan_file: str | None = None
    teach_file: str | None = None
    summary: Report = Field(default_factory=dict)
    timings_s: Report = Field(default_factory=dict)
    report: Report | None = None


ToWorker = Annotated[Union[JobOrder, StopOrder], Field(discriminator="type")]
FromWorker = Annotated[Union[WorkerReady, WorkerEvent, WorkerResult], Field(discriminator="type")]
_TO_WORKER: TypeAdapter = TypeAdapter(ToWorker)
_FROM_WORKER: TypeAdapter = TypeAdapter(FromWorker)


def encode(msg: _Base) -> bytes:
    """The JSON frame of a message."""
    return msg.model_dump_json().encode()


def _decode(adapter: TypeAdapter, frame: bytes, side: str):
    try:
        return adapter.validate_json(frame)
    except ValidationError as exc:
        problems = "; ".join(schema_problems(exc))
        raise CellError(f"bad message {side}: {problems} (frame starts {frame[:80]!r})") from None


def decode_to_worker(frame: bytes) -> JobOrder | StopOrder:
    """A message the service sent to the worker; CellError if the frame is not one."""
    return _decode(_TO_WORKER, frame, "to the worker")


def decode_from_worker(frame: bytes) -> WorkerReady | WorkerEvent | WorkerResult:
    """A message the worker sent to the service; CellError if the frame is not one."""
    return _decode(_FROM_WORKER, frame, "from the worker")
