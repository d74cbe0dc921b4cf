"""Run logs: one MCAP file per run that Foxglove shows in 3-D, written so a crash leaves a readable file; its reader.

Channels (Foxglove's official protobuf schemas from `foxglove-schemas-protobuf`; JSON with the JSON schemas of
cell/runlog_schemas.py for our own documents):
  /cell/events             foxglove.Log                the workflow's story (`name` = stage); flushed at once
  /cell/event_data         assembly_cell.EventData     each event's structured data (same `sequence`)
  /robot/joint_states      foxglove.JointStates        robot state as received (stamp = the robot's)
  /tf                      foxglove.FrameTransforms    every URDF link, hand, part and the camera, per state
  /scene                   foxglove.SceneUpdate        table, robot boxes, hands and part meshes (frame-locked)
  /robot_description       std_msgs/msg/String         the URDF with the hands (also an MCAP attachment)
  /camera/image/compressed foxglove.CompressedImage    frames perception looked at
  /camera/calibration      foxglove.CameraCalibration  the camera model of those frames
  /camera/annotations      foxglove.ImageAnnotations   detected markers and estimated part outlines
  everything else          assembly_cell.*             plan, teach file, detections, poses, trajectories, ...

Timestamps are integer nanoseconds since the Unix epoch; `log_time` is when the message was written, the message
`timestamp` (and `publish_time`) the source's stamp. Chunks are zstd-compressed and small; events and documents
end their chunk and flush the stream, streams flush at least every FLUSH_INTERVAL_NS, so after a SIGKILL
everything up to the last completed chunk is on disk. A file without a footer cannot be opened by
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
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from scipy.spatial.transform import Rotation

from cell.checks import cell_pose
from cell.errors import CellError
from cell.runlog_schemas import SCHEMAS

PROFILE = ""  # no ROS profile: Foxglove protobuf and JSON
LIBRARY = "assembly-cell runlog 2"
CHUNK_SIZE_BYTES = 64 * 1024
FLUSH_INTERVAL_NS = 250_000_000  # streams (joint states, images) reach the disk at least this often

EVENTS_TOPIC = "/cell/events"
EVENT_DATA_TOPIC = "/cell/event_data"
JOINT_STATES_TOPIC = "/robot/joint_states"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
IMAGE_TOPIC = "/camera/image/compressed"
CALIBRATION_TOPIC = "/camera/calibration"
ANNOTATIONS_TOPIC = "/camera/annotations"
PLAN_TOPIC = "/cell/plan"
TEACH_TOPIC = "/cell/teach"
PROVENANCE_TOPIC = "/cell/provenance"
DETECTIONS_TOPIC = "/perception/detections"
POSES_TOPIC = "/perception/poses"
TRAJECTORY_TOPIC = "/robot/trajectory"
TRAJECTORY_REPLY_TOPIC = "/robot/trajectory_reply"
GRIPPER_TOPIC = "/robot/gripper"
PRESHAPE_TOPIC = "/robot/preshape"          # jaws opened to a planned width before an approach or a take
URDF_ATTACHMENT = "robot.urdf"

#: schema name per well-known JSON topic; other topics need `schema_name=` (one of SCHEMAS)
JSON_TOPIC_SCHEMAS = {
    EVENT_DATA_TOPIC: "assembly_cell.EventData",
    PLAN_TOPIC: "assembly_cell.Plan",
    TEACH_TOPIC: "assembly_cell.TeachFile",
    PROVENANCE_TOPIC: "assembly_cell.Provenance",
    DETECTIONS_TOPIC: "assembly_cell.Detections",
    POSES_TOPIC: "assembly_cell.PartPoses",
    TRAJECTORY_TOPIC: "assembly_cell.Trajectory",
    TRAJECTORY_REPLY_TOPIC: "assembly_cell.TrajectoryReply",
    GRIPPER_TOPIC: "assembly_cell.GripperEvent",
    PRESHAPE_TOPIC: "assembly_cell.GripperEvent",
    ROBOT_DESCRIPTION_TOPIC: "std_msgs/msg/String",
}
#: Foxglove protobuf message class per schema name
PROTOBUF_TYPES = {cls.DESCRIPTOR.full_name: cls for cls in (
    Log, JointStates, FrameTransforms, SceneUpdate, CompressedImage, CameraCalibration, ImageAnnotations)}
LOG_SCHEMA = Log.DESCRIPTOR.full_name
IMAGE_SCHEMA = CompressedImage.DESCRIPTOR.full_name
JOINT_STATES_SCHEMA = JointStates.DESCRIPTOR.full_name
TRANSFORMS_SCHEMA = FrameTransforms.DESCRIPTOR.full_name
REFERENCE_SCHEMA = "assembly_cell.RecordingReference"


class LogLevel(enum.IntEnum):
    """foxglove.Log severity levels."""

    UNKNOWN = 0
    DEBUG = 1
    INFO = 2
    WARNING = 3
    ERROR = 4
    FATAL = 5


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


def _set_pose(msg, X: np.ndarray) -> None:
    """Fill a foxglove Pose (position + orientation) or FrameTransform (translation + rotation) from a 4x4."""
    X = np.asarray(X, float)
    q = Rotation.from_matrix(X[:3, :3]).as_quat()  # x, y, z, w
    pos = msg.position if hasattr(msg, "position") else msg.translation
    rot = msg.orientation if hasattr(msg, "orientation") else msg.rotation
    pos.x, pos.y, pos.z = map(float, X[:3, 3])
    rot.x, rot.y, rot.z, rot.w = map(float, q)


def _rgba(msg, rgba) -> None:
    msg.r, msg.g, msg.b, msg.a = map(float, rgba)


class RunLog:
    """Writer of one run's MCAP log; use as a context manager. No file is touched before `open()`.

    With `scene(...)` called, every joint state also writes the TF tree (links, hands, parts, camera), so the
    robot moves in Foxglove's 3-D panel; `place_part`, `attach_part` and `release_part` say where the parts are.
    """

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
        self._scene = None              # cell.scene3d.CellScene once scene() was called
        self._q: np.ndarray | None = None
        self._parts: dict[str, tuple[str, np.ndarray]] = {}    # part -> (parent frame, X_parent_P)
        self._static: list[tuple[str, str, np.ndarray]] = []    # e.g. the camera

    # -- lifecycle --------------------------------------------------------------------------------------------
    def open(self) -> RunLog:
        """Create the file and write the header (and the run metadata)."""
        if self._writer is not None:
            raise CellError(f"run log {self.path} is already open")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._closed = False
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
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

    # -- the story --------------------------------------------------------------------------------------------
    def event(self, stage: str, message: str, level: LogLevel = LogLevel.INFO, **data) -> None:
        """A workflow event: foxglove.Log on /cell/events (`name` = stage), keyword data on /cell/event_data."""
        if not isinstance(stage, str) or not stage:
            raise CellError(f"event stage must be a non-empty string, got {stage!r}")
        now = self._clock()
        msg = Log(level=int(LogLevel(level)), message=str(message), name=stage, file="cell", line=0)
        msg.timestamp.FromNanoseconds(now)
        with self._lock:
            seq = self._write_locked(EVENTS_TOPIC, LOG_SCHEMA, msg, now, now, flush=False)
            self._write_locked(EVENT_DATA_TOPIC, JSON_TOPIC_SCHEMAS[EVENT_DATA_TOPIC],
                               {"sequence": seq, "stage": stage, "data": to_jsonable(data)}, now, now, flush=True)

    def json(self, topic: str, obj: Any, schema_name: str | None = None, stamp_ns: int | None = None) -> None:
        """A JSON document (plan, teach file, detections, poses, trajectory, reply, gripper event) on `topic`."""
        name = schema_name or JSON_TOPIC_SCHEMAS.get(topic)
        if name is None:
            raise CellError(
                f"no schema known for topic {topic!r}; pass schema_name= or use one of {sorted(JSON_TOPIC_SCHEMAS)}")
        if name not in SCHEMAS:
            raise CellError(f"topic {topic!r}: schema {name!r} has no JSON schema; use one of {sorted(SCHEMAS)} "
                            f"(add new ones to cell/runlog_schemas.py)")
        now = self._clock()
        self._write(topic, name, to_jsonable(obj), now, now if stamp_ns is None else int(stamp_ns), flush=True)

    def reference(self, topic: str, path: str | Path) -> None:
        """Point at a recording (path, size, sha256) instead of copying its images into the log."""
        path = Path(path).resolve()
        if not path.is_file():
            raise CellError(f"reference on {topic}: recording {path} does not exist")
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        self.json(topic, {"path": str(path), "size_bytes": path.stat().st_size, "sha256": digest.hexdigest()},
                  schema_name=REFERENCE_SCHEMA)

    # -- the robot and the scene in 3-D -----------------------------------------------------------------------
    def scene(self, scene, q: np.ndarray | None = None, X_WC: np.ndarray | None = None,
              camera_frame: str | None = None) -> None:
        """Write the URDF (attachment + /robot_description) and the scene's geometry, and start writing the TF
        tree with every joint state. `scene` is a cell.scene3d.CellScene; q the robot's configuration so far."""
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity

        urdf = scene.hand_urdf()
        now = self._clock()
        update = SceneUpdate()
        for box in [scene.table_box, *scene.robot_boxes]:
            ent: SceneEntity = update.entities.add(frame_id=box.frame, id=box.name, frame_locked=True)
            ent.timestamp.FromNanoseconds(now)
            cube = ent.cubes.add()
            _set_pose(cube.pose, box.X_FB)
            cube.size.x, cube.size.y, cube.size.z = map(float, box.size_m)
            _rgba(cube.color, box.rgba)
        for mesh in scene.part_meshes.values():
            ent = update.entities.add(frame_id=mesh.frame, id=f"part {mesh.name}", frame_locked=True)
            ent.timestamp.FromNanoseconds(now)
            tri = ent.triangles.add()
            _set_pose(tri.pose, np.eye(4))
            for x, y, z in mesh.vertices:
                tri.points.add(x=float(x), y=float(y), z=float(z))
            tri.indices.extend(int(i) for i in mesh.faces.ravel())
            _rgba(tri.color, mesh.rgba)
        with self._lock:
            self._check_open()
            self._writer.add_attachment(now, now, URDF_ATTACHMENT, "application/xml", urdf.encode())
            self._scene = scene
            self._q = np.asarray(scene.cell.q_rest if q is None else q, float)
            if X_WC is not None:
                self._static = [(scene.root, camera_frame or "camera", np.asarray(X_WC, float))]
            self._write_locked(ROBOT_DESCRIPTION_TOPIC, "std_msgs/msg/String", {"data": urdf}, now, now, False)
            self._write_locked(SCENE_TOPIC, SceneUpdate.DESCRIPTOR.full_name, update, now, now, False)
            self._write_tf_locked(now)

    def place_part(self, name: str, X_WP: np.ndarray) -> None:
        """The part rests at X_WP (in the robot base frame W) until it is attached to a hand."""
        self._set_part(name, None, X_WP)

    def attach_part(self, name: str, arm, X_GP: np.ndarray) -> None:
        """The part moves with `arm`'s hand, held at X_GP in the hand (TCP) frame."""
        from cell.scene3d import hand_frame

        self._set_part(name, hand_frame(arm), X_GP)

    def release_part(self, name: str) -> None:
        """The part stays where the hand holding it left it (pose from the last joint state)."""
        with self._lock:
            if name not in self._parts:
                raise CellError(f"release of part {name!r}: not placed; parts known: {sorted(self._parts)}")
            parent, X = self._parts[name]
        if parent is not None and self._scene is not None:
            X = self._scene.link_poses(self._q)[parent] @ X
        self._set_part(name, None, X)

    def _set_part(self, name: str, parent: str | None, X: np.ndarray) -> None:
        X = cell_pose(X, f"pose of part {name!r}")
        with self._lock:
            self._check_open()
            if self._scene is not None and name not in self._scene.part_meshes:
                raise CellError(f"part {name!r} is not in the scene; parts: {sorted(self._scene.part_meshes)}")
            self._parts[name] = (parent, X)
            self._write_tf_locked(self._clock(), flush=True)

    def joint_state(self, stamp_ns: int, names: list[str], positions, velocities=()) -> None:
        """A joint state received from the robot (rad, rad/s), stamped by the robot: foxglove.JointStates, and
        the TF tree at that state once `scene()` was called."""
        positions, velocities = np.asarray(positions, float).ravel(), np.asarray(velocities, float).ravel()
        if len(names) != len(positions) or len(velocities) not in (0, len(names)):
            raise CellError(f"joint state: {len(names)} names, {len(positions)} positions, {len(velocities)} "
                            "velocities; positions must match names and velocities be empty or match too")
        msg = JointStates()
        msg.timestamp.FromNanoseconds(int(stamp_ns))
        for k, name in enumerate(names):
            j = msg.joints.add(name=str(name), position=float(positions[k]))
            if len(velocities):
                j.velocity = float(velocities[k])
        now = self._clock()
        with self._lock:
            self._write_locked(JOINT_STATES_TOPIC, JOINT_STATES_SCHEMA, msg, now, int(stamp_ns), False)
            if self._scene is not None:
                self._q = self._scene.q_from_joint_state(list(names), positions, self._q)
                self._write_tf_locked(int(stamp_ns), log_ns=now)

    def _write_tf_locked(self, stamp_ns: int, log_ns: int | None = None, flush: bool = False) -> None:
        if self._scene is None:
            return
        rows = list(self._scene.transforms(self._q)) + self._static
        rows += [(parent or self._scene.root, name, X) for name, (parent, X) in self._parts.items()]
        msg = FrameTransforms()
        X_all = np.array([X for _, _, X in rows], float)
        quats = Rotation.from_matrix(X_all[:, :3, :3]).as_quat()   # one batched call: x, y, z, w
        for (parent, child, _), X, q in zip(rows, X_all, quats):
            tf = msg.transforms.add(parent_frame_id=parent, child_frame_id=child)
            tf.timestamp.FromNanoseconds(stamp_ns)
            tf.translation.x, tf.translation.y, tf.translation.z = map(float, X[:3, 3])
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = map(float, q)
        now = self._clock() if log_ns is None else log_ns
        self._write_locked(TF_TOPIC, TRANSFORMS_SCHEMA, msg, now, stamp_ns, flush)

    # -- the camera -------------------------------------------------------------------------------------------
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
        msg = CompressedImage(frame_id=frame_id, data=bytes(image), format=fmt)
        msg.timestamp.FromNanoseconds(int(stamp_ns))
        self._write(topic, IMAGE_SCHEMA, msg, self._clock(), int(stamp_ns))

    def calibration(self, topic: str, camera, stamp_ns: int) -> None:
        """The camera model (calibration.camera.CameraModel: K, dist, size, frame_id) as foxglove.CameraCalibration."""
        K = np.asarray(camera.K, float)
        P = np.zeros((3, 4))
        P[:, :3] = K
        msg = CameraCalibration(frame_id=camera.frame_id, width=int(camera.width), height=int(camera.height),
                                distortion_model=str(camera.distortion_model),
                                D=[float(v) for v in np.ravel(camera.dist)], K=K.ravel().tolist(),
                                R=np.eye(3).ravel().tolist(), P=P.ravel().tolist())
        msg.timestamp.FromNanoseconds(int(stamp_ns))
        self._write(topic, CameraCalibration.DESCRIPTOR.full_name, msg, self._clock(), int(stamp_ns))

    def annotations(self, topic: str, stamp_ns: int, markers: dict[int, np.ndarray],
                    outlines: dict[str, np.ndarray], colours: dict[str, tuple] | None = None) -> None:
        """Image overlays (pixels): each marker's corners (4, 2) as a green loop with its id, and each part's
        estimated outline (N, 2) as a loop in its colour (`colours`: part -> RGBA 0..1), named at its top."""
        msg = ImageAnnotations()
        stamp = int(stamp_ns)

        def loop(points, rgba, thickness):
            pts = np.asarray(points, float).reshape(-1, 2)
            if not np.all(np.isfinite(pts)):
                raise CellError(f"annotation on {topic}: non-finite pixel coordinates")
            ann = msg.points.add(type=PointsAnnotation.Type.LINE_LOOP, thickness=thickness)
            ann.timestamp.FromNanoseconds(stamp)
            for x, y in pts:
                ann.points.add(x=float(x), y=float(y))
            _rgba(ann.outline_color, rgba)
            return pts

        def text(at, label, rgba):
            t = msg.texts.add(text=label, font_size=14.0)
            t.timestamp.FromNanoseconds(stamp)
            t.position.x, t.position.y = map(float, at)
            _rgba(t.text_color, rgba)
            _rgba(t.background_color, (0, 0, 0, 0.6))

        for marker_id, corners in markers.items():
            pts = loop(corners, (0.1, 0.9, 0.2, 1.0), 2.0)
            text(pts[0], f"id {marker_id}", (0.1, 0.9, 0.2, 1.0))
        from cell.scene3d import PART_RGBA

        for k, (name, outline) in enumerate(outlines.items()):
            rgba = (colours or {}).get(name, PART_RGBA[k % len(PART_RGBA)])
            pts = loop(outline, rgba, 3.0)
            text(pts[np.argmin(pts[:, 1])], name, rgba)
        self._write(topic, ImageAnnotations.DESCRIPTOR.full_name, msg, self._clock(), stamp)

    # -- internals --------------------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._writer is None:
            raise CellError(f"run log {self.path} is not open; use `with RunLog(path) as log:` or call open()")

    def _write(self, topic: str, schema_name: str, msg, log_ns: int, publish_ns: int, flush: bool = False):
        with self._lock:
            self._write_locked(topic, schema_name, msg, log_ns, publish_ns, flush)

    def _write_locked(self, topic: str, schema_name: str, msg, log_ns: int, publish_ns: int, flush: bool) -> int:
        self._check_open()
        if schema_name in PROTOBUF_TYPES:
            data = msg.SerializeToString()
        else:
            try:
                data = json.dumps(msg, allow_nan=False, separators=(",", ":")).encode()
            except (TypeError, ValueError) as exc:
                raise CellError(f"message on {topic} is not finite JSON ({exc}); NaN/inf and objects are "
                                "refused") from exc
        channel = self._channel(topic, schema_name)
        self._sequence += 1
        self._writer.add_message(channel, log_time=log_ns, data=data, publish_time=publish_ns,
                                 sequence=self._sequence)
        if flush or log_ns - self._last_flush_ns >= FLUSH_INTERVAL_NS:
            self._flush(log_ns)
        return self._sequence

    def _channel(self, topic: str, schema_name: str) -> int:
        if topic in self._channels:
            return self._channels[topic]
        if schema_name not in self._schemas:
            if schema_name in PROTOBUF_TYPES:
                fds = build_file_descriptor_set(PROTOBUF_TYPES[schema_name]).SerializeToString()
                self._schemas[schema_name] = self._writer.register_schema(schema_name, SchemaEncoding.Protobuf, fds)
            else:
                self._schemas[schema_name] = self._writer.register_schema(
                    schema_name, SchemaEncoding.JSONSchema, json.dumps(SCHEMAS[schema_name]).encode())
        encoding = MessageEncoding.Protobuf if schema_name in PROTOBUF_TYPES else MessageEncoding.JSON
        self._channels[topic] = self._writer.register_channel(topic, encoding, self._schemas[schema_name])
        return self._channels[topic]

    def _flush(self, now_ns: int | None = None) -> None:
        self._writer.flush()  # ends the chunk and flushes Python's buffer to the OS (survives SIGKILL)
        self._last_flush_ns = self._clock() if now_ns is None else now_ns


# ---------------------------------------------------------------------------------------------------------------
@dataclass
class RunEvent:
    """One /cell/events message with its data."""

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
    joint_states: list[tuple[int, dict[str, float]]] = field(default_factory=list)  # (stamp_ns, name -> rad)
    last_joint_state: dict | None = None         # {"name": [...], "position": [...], "velocity": [...]}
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
    pending: dict[int, RunEvent] = {}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            for schema, channel, msg in reader.iter_messages(log_time_order=False):
                _collect(out, pending, schema.name if schema else "", channel.topic, msg)
        except Exception as exc:  # noqa: BLE001 - a chunk cut by a crash, or damage: any decoder's error type
            out.truncation = f"{type(exc).__name__}: {exc}".rstrip(": ")
        else:
            out.complete = True
        f.seek(0)
        out.metadata = _read_metadata(f)
    if out.truncation is None and not out.complete:
        out.truncation = "no footer"
    return out


def _collect(out: RunLogContents, pending: dict[int, RunEvent], schema: str, topic: str, msg) -> None:
    log_ns = msg.log_time
    out.topics[topic] = out.topics.get(topic, 0) + 1
    out.schemas.setdefault(topic, schema)
    out.start_ns = log_ns if out.start_ns is None else min(out.start_ns, log_ns)
    out.end_ns = log_ns if out.end_ns is None else max(out.end_ns, log_ns)
    if schema == LOG_SCHEMA:
        log = Log.FromString(msg.data)
        event = RunEvent(log_ns, log.name, LogLevel(log.level), log.message, {})
        out.events.append(event)
        pending[msg.sequence] = event
    elif schema == JOINT_STATES_SCHEMA:
        js = JointStates.FromString(msg.data)
        out.joint_states.append((js.timestamp.ToNanoseconds(), {j.name: j.position for j in js.joints}))
        out.last_joint_state = {"name": [j.name for j in js.joints], "position": [j.position for j in js.joints],
                                "velocity": [j.velocity for j in js.joints]}
    elif schema in PROTOBUF_TYPES:
        return  # images, transforms and the scene are for 3-D tools; the story does not decode them
    else:
        obj = json.loads(msg.data)
        if topic == EVENT_DATA_TOPIC:
            event = pending.pop(obj.get("sequence"), None)
            if event is not None:
                event.data = obj.get("data") or {}
            return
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
