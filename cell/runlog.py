"""Run logs: one MCAP file per run, written incrementally so a crash leaves a readable file, and its reader.

Conventions (all messages JSON with `jsonschema` schemas, so Foxglove and the `mcap` CLI read them without ROS):
  /cell/events         foxglove.Log (+ `stage`, `data`)   the workflow's story; flushed to disk at once
  /robot/joint_states  assembly_cell.JointState           robot state as received (stamp = the robot's)
  images               foxglove.CompressedImage           JPEG/PNG bytes as base64 (`contentEncoding: base64`)
  references           assembly_cell.RecordingReference   path + size + sha256 of a recording not copied in
  everything else      assembly_cell.*                    plan, teach file, detections, poses, trajectories, ...

Timestamps are integer nanoseconds since the Unix epoch; `log_time` is when the message was written, the Foxglove
`timestamp` field (and `publish_time`) is the source's stamp. Chunks are uncompressed (JPEG payloads do not
compress, technotes §7) and small; events and JSON documents end their chunk and flush the stream, so after a
SIGKILL everything up to the last completed chunk is on disk. A file without a footer cannot be opened by
`mcap.reader.make_reader` on a seekable file (the SeekingReader reads the footer first and raises); read it
linearly with `mcap.reader.NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)` and stop
at the first error, which is what `read_runlog` does.
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import hashlib
import json
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from cell.errors import CellError

PROFILE = ""  # no ROS profile: every message is JSON
LIBRARY = "assembly-cell runlog 1"
CHUNK_SIZE_BYTES = 64 * 1024
FLUSH_INTERVAL_NS = 250_000_000  # streams (joint states, images) reach the disk at least this often

EVENTS_TOPIC = "/cell/events"
JOINT_STATES_TOPIC = "/robot/joint_states"
PLAN_TOPIC = "/cell/plan"
TEACH_TOPIC = "/cell/teach"
DETECTIONS_TOPIC = "/perception/detections"
POSES_TOPIC = "/perception/poses"
TRAJECTORY_TOPIC = "/robot/trajectory"
TRAJECTORY_REPLY_TOPIC = "/robot/trajectory_reply"
GRIPPER_TOPIC = "/robot/gripper"

#: schema name per well-known JSON topic; other topics need `schema_name=`
JSON_TOPIC_SCHEMAS = {
    PLAN_TOPIC: "assembly_cell.Plan",
    TEACH_TOPIC: "assembly_cell.TeachFile",
    DETECTIONS_TOPIC: "assembly_cell.Detections",
    POSES_TOPIC: "assembly_cell.PartPoses",
    TRAJECTORY_TOPIC: "assembly_cell.Trajectory",
    TRAJECTORY_REPLY_TOPIC: "assembly_cell.TrajectoryReply",
    GRIPPER_TOPIC: "assembly_cell.GripperEvent",
}
LOG_SCHEMA = "foxglove.Log"
IMAGE_SCHEMA = "foxglove.CompressedImage"
JOINT_STATE_SCHEMA = "assembly_cell.JointState"
REFERENCE_SCHEMA = "assembly_cell.RecordingReference"


class LogLevel(enum.IntEnum):
    """foxglove.Log severity levels."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                           "nsec": {"type": "integer", "minimum": 0}}}
_SCHEMAS: dict[str, dict] = {
    LOG_SCHEMA: {"type": "object", "title": LOG_SCHEMA, "description": "A workflow event (Foxglove log message)",
                 "properties": {"timestamp": _TIME, "level": {"type": "integer", "minimum": 0, "maximum": 5},
                                "message": {"type": "string"}, "name": {"type": "string"},
                                "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0},
                                "stage": {"type": "string"}, "data": {"type": "object"}}},
    IMAGE_SCHEMA: {"type": "object", "title": IMAGE_SCHEMA, "description": "A compressed image",
                   "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                                  "data": {"type": "string", "contentEncoding": "base64"},
                                  "format": {"type": "string"}}},
    JOINT_STATE_SCHEMA: {"type": "object", "title": JOINT_STATE_SCHEMA,
                         "description": "Joint state as reported by the robot (rad, rad/s)",
                         "properties": {"timestamp": _TIME, "name": {"type": "array", "items": {"type": "string"}},
                                        "position": {"type": "array", "items": {"type": "number"}},
                                        "velocity": {"type": "array", "items": {"type": "number"}}}},
    REFERENCE_SCHEMA: {"type": "object", "title": REFERENCE_SCHEMA,
                       "description": "A recording used by the run but not copied into the log",
                       "properties": {"timestamp": _TIME, "path": {"type": "string"},
                                      "size_bytes": {"type": "integer"}, "sha256": {"type": "string"}}},
}


def _stamp(stamp_ns: int) -> dict:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def to_jsonable(obj: Any) -> Any:
    """Plain JSON value of numpy arrays/scalars, dataclasses, enums, paths and bytes (as base64)."""
    if isinstance(obj, dict):
        return {str(k.value if isinstance(k, enum.Enum) else k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, enum.Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (bytes, bytearray)):
        return base64.b64encode(bytes(obj)).decode("ascii")
    return obj


class RunLog:
    """Writer of one run's MCAP log; use as a context manager. No file is touched before `open()`."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None, clock=time.time_ns):
        self.path = Path(path)
        self.metadata = dict(metadata or {})
        self._clock = clock
        self._file = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence = 0
        self._last_flush_ns = 0
        self._lock = threading.Lock()   # the workflow and its joint-state recorder write from two threads
        self._closed = False

    # -- lifecycle --------------------------------------------------------------------------------------------
    def open(self) -> RunLog:
        """Create the file and write the header (and the run metadata)."""
        if self._writer is not None:
            raise CellError(f"run log {self.path} is already open")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._closed = False
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.NONE)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        if self.metadata:
            self._writer.add_metadata("run", {str(k): str(v) for k, v in self.metadata.items()})
        self._flush()
        return self

    def close(self) -> None:
        """Write the summary section (index, statistics) and close the file; waits for a write in progress."""
        with self._lock:      # the joint-state recorder may be writing from its thread right now
            if self._writer is None:
                return
            try:
                self._writer.finish()
            finally:
                self._file.close()
                self._writer = self._file = None
                self._closed = True

    @property
    def closed(self) -> bool:
        """True once the log was opened and closed again (a write now raises CellError)."""
        return self._closed

    def __enter__(self) -> RunLog:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        # an exception escaping the run is the end of the story: record it before closing
        if exc is not None and self._writer is not None:
            self.event("abort", f"{exc_type.__name__}: {exc}", level=LogLevel.ERROR)
        self.close()

    # -- messages ---------------------------------------------------------------------------------------------
    def event(self, stage: str, message: str, level: LogLevel = LogLevel.INFO, **data) -> None:
        """A workflow event on /cell/events (foxglove.Log; `stage` in `name`, extra keyword data in `data`)."""
        if not isinstance(stage, str) or not stage:
            raise CellError(f"event stage must be a non-empty string, got {stage!r}")
        now = self._clock()
        self._write(EVENTS_TOPIC, LOG_SCHEMA, {
            "timestamp": _stamp(now), "level": int(LogLevel(level)), "message": str(message), "name": stage,
            "file": "", "line": 0, "stage": stage, "data": to_jsonable(data)}, now, now, flush=True)

    def json(self, topic: str, obj: Any, schema_name: str | None = None, stamp_ns: int | None = None) -> None:
        """A JSON document (plan, teach file, detections, poses, trajectory, reply, gripper event) on `topic`."""
        name = schema_name or JSON_TOPIC_SCHEMAS.get(topic)
        if name is None:
            raise CellError(
                f"no schema known for topic {topic!r}; pass schema_name= or use one of {sorted(JSON_TOPIC_SCHEMAS)}")
        now = self._clock()
        self._write(topic, name, to_jsonable(obj), now, now if stamp_ns is None else int(stamp_ns), flush=True)

    def joint_state(self, stamp_ns: int, names: list[str], positions, velocities=()) -> None:
        """A joint state received from the robot (rad, rad/s) on /robot/joint_states, stamped by the robot."""
        positions, velocities = np.asarray(positions, float).ravel(), np.asarray(velocities, float).ravel()
        if len(names) != len(positions) or len(velocities) not in (0, len(names)):
            raise CellError(f"joint state: {len(names)} names, {len(positions)} positions, {len(velocities)} "
                            "velocities; positions must match names and velocities be empty or match too")
        now = self._clock()
        self._write(JOINT_STATES_TOPIC, JOINT_STATE_SCHEMA, {
            "timestamp": _stamp(int(stamp_ns)), "name": list(names), "position": positions.tolist(),
            "velocity": velocities.tolist()}, now, int(stamp_ns))

    def image(self, topic: str, image: bytes | np.ndarray, stamp_ns: int, frame_id: str, fmt: str = "jpeg") -> None:
        """A camera image as foxglove.CompressedImage; an ndarray (BGR or grey) is JPEG-encoded first."""
        if isinstance(image, np.ndarray):
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
            if not ok:
                raise CellError(f"image for {topic}: cannot JPEG-encode an array of shape {image.shape}, "
                                f"dtype {image.dtype}; give HxW or HxWx3 uint8")
            image, fmt = buf.tobytes(), "jpeg"
        if not isinstance(image, (bytes, bytearray)) or not image:
            raise CellError(f"image for {topic}: need non-empty encoded bytes or a uint8 array, got {type(image)}")
        now = self._clock()
        self._write(topic, IMAGE_SCHEMA, {"timestamp": _stamp(int(stamp_ns)), "frame_id": frame_id,
                                          "data": to_jsonable(bytes(image)), "format": fmt}, now, int(stamp_ns))

    def reference(self, topic: str, path: str | Path) -> None:
        """Point at a recording (path, size, sha256) instead of copying its images into the log."""
        path = Path(path).resolve()
        if not path.is_file():
            raise CellError(f"reference on {topic}: recording {path} does not exist")
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        now = self._clock()
        self._write(topic, REFERENCE_SCHEMA, {"timestamp": _stamp(now), "path": str(path),
                                              "size_bytes": path.stat().st_size, "sha256": digest.hexdigest()},
                    now, now, flush=True)

    # -- internals --------------------------------------------------------------------------------------------
    def _write(self, topic: str, schema_name: str, msg: dict, log_ns: int, publish_ns: int, flush: bool = False):
        with self._lock:
            self._write_locked(topic, schema_name, msg, log_ns, publish_ns, flush)

    def _write_locked(self, topic: str, schema_name: str, msg: dict, log_ns: int, publish_ns: int, flush: bool):
        if self._writer is None:
            raise CellError(f"run log {self.path} is not open; use `with RunLog(path) as log:` or call open()")
        channel = self._channel(topic, schema_name)
        try:
            data = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
        except (TypeError, ValueError) as exc:
            raise CellError(f"message on {topic} is not finite JSON ({exc}); NaN/inf and objects are refused") from exc
        self._sequence += 1
        self._writer.add_message(channel, log_time=log_ns, data=data, publish_time=publish_ns,
                                 sequence=self._sequence)
        if flush or log_ns - self._last_flush_ns >= FLUSH_INTERVAL_NS:
            self._flush(log_ns)

    def _channel(self, topic: str, schema_name: str) -> int:
        if topic in self._channels:
            return self._channels[topic]
        if schema_name not in self._schemas:
            schema = _SCHEMAS.get(schema_name, {"type": "object", "title": schema_name})
            self._schemas[schema_name] = self._writer.register_schema(
                schema_name, SchemaEncoding.JSONSchema, json.dumps(schema).encode())
        self._channels[topic] = self._writer.register_channel(topic, MessageEncoding.JSON, self._schemas[schema_name])
        return self._channels[topic]

    def _flush(self, now_ns: int | None = None) -> None:
        self._writer.flush()  # ends the chunk and flushes Python's buffer to the OS (survives SIGKILL)
        self._last_flush_ns = self._clock() if now_ns is None else now_ns


# ---------------------------------------------------------------------------------------------------------------
@dataclass
class RunEvent:
    """One /cell/events message."""

    stamp_ns: int
    stage: str
    level: LogLevel
    message: str
    data: dict


@dataclass
class RunLogContents:
    """What a run log holds, in file (= write) order."""

    path: Path
    complete: bool                               # footer present: the writer closed the file
    truncation: str | None                       # why reading stopped early, if it did
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    topics: dict[str, int] = field(default_factory=dict)        # topic -> message count
    schemas: dict[str, str] = field(default_factory=dict)       # topic -> schema name
    events: list[RunEvent] = field(default_factory=list)
    documents: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # JSON topic -> [(log_ns, obj)]
    last_joint_state: dict | None = None
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def stages(self) -> list[str]:
        """Stages in the order they first appear."""
        return list(dict.fromkeys(e.stage for e in self.events))

    def last(self, topic: str) -> Any:
        """The last document on a JSON topic, or None."""
        docs = self.documents.get(topic)
        return docs[-1][1] if docs else None

    @property
    def last_plan(self) -> Any:
        return self.last(PLAN_TOPIC)


def read_runlog(path: str | Path) -> RunLogContents:
    """Read a run log, complete or cut short by a crash (everything up to the last complete chunk)."""
    path = Path(path)
    if not path.is_file():
        raise CellError(f"run log {path} does not exist")
    out = RunLogContents(path=path, complete=False, truncation=None)
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                _collect(out, schema.name if schema else "", channel.topic, msg.log_time, msg.data)
        except (McapError, struct.error, ValueError) as exc:  # a chunk cut by the crash ends the readable part
            out.truncation = f"{type(exc).__name__}: {exc}".rstrip(": ")
        else:
            out.complete = True
        f.seek(0)
        out.metadata = _read_metadata(f)
    if out.truncation is None and not out.complete:
        out.truncation = "no footer"
    return out


def _collect(out: RunLogContents, schema: str, topic: str, log_ns: int, data: bytes) -> None:
    out.topics[topic] = out.topics.get(topic, 0) + 1
    out.schemas.setdefault(topic, schema)
    out.start_ns = log_ns if out.start_ns is None else min(out.start_ns, log_ns)
    out.end_ns = log_ns if out.end_ns is None else max(out.end_ns, log_ns)
    if schema == IMAGE_SCHEMA:
        return  # images are counted, not decoded: the story does not need the pixels
    obj = json.loads(data)
    if schema == LOG_SCHEMA:
        out.events.append(RunEvent(log_ns, obj.get("stage") or obj.get("name", ""), LogLevel(obj.get("level", 0)),
                                   obj.get("message", ""), obj.get("data") or {}))
    elif schema == JOINT_STATE_SCHEMA:
        out.last_joint_state = obj
    else:
        out.documents.setdefault(topic, []).append((log_ns, obj))


def _read_metadata(f) -> dict[str, dict[str, str]]:
    found: dict[str, dict[str, str]] = {}
    try:
        for record in StreamReader(f, validate_crcs=False, emit_chunks=True).records:
            if isinstance(record, Metadata):
                found[record.name] = dict(record.metadata)
    except (McapError, struct.error, ValueError):
        pass  # truncated tail; metadata is written first, so it has been read
    return found
