"""Frame sources: one interface yielding timestamped images with their camera model (live, MCAP replay, synthetic).

MCAP replay reads ROS 2 `sensor_msgs/msg/Image`, `CompressedImage` and `CameraInfo` (cdr) and Foxglove
`foxglove.CompressedImage` / `foxglove.RawImage` / `foxglove.CameraCalibration` (protobuf or json), by topic.
"""

from __future__ import annotations

import abc
import base64
import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calibration.camera import CameraModel, camera_from_info_msg
from calibration.errors import CalibrationError
from perception.errors import PerceptionError

IMAGE_SCHEMAS = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "foxglove.CompressedImage",
                 "foxglove.RawImage"}
INFO_SCHEMAS = {"sensor_msgs/msg/CameraInfo", "foxglove.CameraCalibration"}


@dataclass
class Frame:
    """One image (uint8 BGR or gray), its stamp (ns), the camera model it was taken with and optional truth."""

    image: np.ndarray
    stamp_ns: int
    camera: CameraModel
    truth: dict = field(default_factory=dict)


class FrameSource(abc.ABC):
    """Yields Frames; use as a context manager (`open` on enter, `close` on exit)."""

    def open(self) -> None:
        """Acquire the device or file."""

    def close(self) -> None:
        """Release the device or file."""

    @abc.abstractmethod
    def frames(self) -> Iterator[Frame]:
        """Iterate the frames in time order."""

    def __enter__(self) -> "FrameSource":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def camera_from_info(msg, schema: str) -> CameraModel:
    """CameraModel from a decoded ROS 2 CameraInfo or Foxglove CameraCalibration message (object or dict)."""
    if schema == "sensor_msgs/msg/CameraInfo":
        # one ROS CameraInfo reader for the project: it checks sizes and honours distortion_model
        try:
            return camera_from_info_msg(msg)
        except CalibrationError as exc:
            raise PerceptionError(f"CameraInfo in the recording: {exc}") from exc
    get = (lambda k: msg[k]) if isinstance(msg, dict) else (lambda k: getattr(msg, k))
    K, D, frame_id = get("K"), get("D"), get("frame_id")
    return CameraModel(K=np.array(list(K), float).reshape(3, 3), dist=np.array(list(D), float),
                       width=int(get("width")), height=int(get("height")), frame_id=str(frame_id))


class OpenCVCamera(FrameSource):
    """A live camera through cv2.VideoCapture (device index or URL); opened lazily, bounded by max_frames."""

    def __init__(self, device: int | str, camera: CameraModel, max_frames: int | None = None,
                 timeout_s: float = 2.0) -> None:
        self.device, self.camera, self.max_frames, self.timeout_s = device, camera, max_frames, timeout_s
        self._cap: cv2.VideoCapture | None = None

    def open(self) -> None:
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            raise PerceptionError(f"cannot open camera {self.device!r}: no such device or URL, or it is busy "
                                  f"(give a device index like 0 or a stream URL)")
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.camera.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.camera.height)
        self._cap = cap

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def frames(self) -> Iterator[Frame]:
        if self._cap is None:
            self.open()
        n = 0
        while self.max_frames is None or n < self.max_frames:
            t0 = time.monotonic()
            ok, img = self._cap.read()
            if not ok:
                if time.monotonic() - t0 > self.timeout_s or n > 0:
                    return
                raise PerceptionError(f"camera {self.device!r} opened but returned no frame")
            if img.shape[1] != self.camera.width or img.shape[0] != self.camera.height:
                raise PerceptionError(f"camera {self.device!r} gives {img.shape[1]}x{img.shape[0]} images, the "
                                      f"camera model is {self.camera.width}x{self.camera.height}")
            n += 1
            yield Frame(img, time.time_ns(), self.camera)


class SyntheticSource(FrameSource):
    """Frames from a SyntheticCamera: `scenes` is a list of Scene, or a callable i -> Scene, rendered in order."""

    def __init__(self, camera, scenes: list | Callable, n_frames: int | None = None, period_ns: int = 100_000_000):
        self.sim, self.scenes, self.period_ns = camera, scenes, period_ns
        self.n_frames = len(scenes) if n_frames is None else n_frames

    def frames(self) -> Iterator[Frame]:
        for i in range(self.n_frames):
            scene = self.scenes(i) if callable(self.scenes) else self.scenes[i]
            fr = self.sim.render(scene, stamp_ns=i * self.period_ns)
            yield Frame(fr.image, fr.stamp_ns, self.sim.camera, fr.truth)


@contextlib.contextmanager
def c_stderr_silenced():
    """Send file descriptor 2 to /dev/null for the block: a C library's messages cannot come before our one-line
    reason (Python-level writes from other threads during the block are lost too; keep the block short)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _field(msg, name: str):
    return msg[name] if isinstance(msg, dict) else getattr(msg, name)


def _decode_image(schema: str, msg) -> np.ndarray:
    """BGR/gray uint8 image from a decoded image message of any supported schema."""
    if schema in ("sensor_msgs/msg/CompressedImage", "foxglove.CompressedImage"):
        data = _field(msg, "data")
        if isinstance(data, str):  # Foxglove JSON encodes bytes as base64
            data = base64.b64decode(data)
        with c_stderr_silenced():          # libjpeg prints "Corrupt JPEG data" warnings straight to fd 2
            img = cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise PerceptionError(f"cannot decode {schema} payload (format {_field(msg, 'format')!r})")
        return img
    h, w, enc = int(_field(msg, "height")), int(_field(msg, "width")), str(_field(msg, "encoding"))
    step, data = int(_field(msg, "step")), _field(msg, "data")
    if isinstance(data, str):
        data = base64.b64decode(data)
    buf = np.frombuffer(bytes(data), np.uint8)
    ch = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "8UC3": 3}.get(enc)
    if ch is None:
        raise PerceptionError(f"unsupported raw image encoding {enc!r}; supported: mono8, bgr8, rgb8")
    img = buf.reshape(h, step)[:, :w * ch].reshape(h, w, ch) if ch == 3 else buf.reshape(h, step)[:, :w]
    return cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if enc == "rgb8" else img


class McapSource(FrameSource):
    """Replays images of `topic` from an MCAP file with the camera model from `info_topic` (or a given one).

    A given `camera` wins for the frames; the recording's own CameraInfo, when the file has one, is still read
    and kept as `recorded_camera` so the caller can compare the two.
    """

    def __init__(self, path: str | Path, topic: str, info_topic: str | None = None,
                 camera: CameraModel | None = None, truth_topic: str | None = None) -> None:
        self.path, self.topic, self.info_topic = Path(path), topic, info_topic
        self.camera, self.truth_topic = camera, truth_topic
        self.recorded_camera: CameraModel | None = None
        self._file = None

    def open(self) -> None:
        if not self.path.is_file():
            raise PerceptionError(f"recording {self.path} does not exist")
        self._file = open(self.path, "rb")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def _reader(self):
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        decoders = [Ros2Decoders(), _JsonDecoders()]
        try:
            from mcap_protobuf.decoder import DecoderFactory as PbDecoders
            decoders.append(PbDecoders())
        except ImportError:  # protobuf support is optional; ROS 2 and JSON files still replay
            pass
        self._file.seek(0)
        try:
            reader = make_reader(self._file, decoder_factories=decoders)
            summary = reader.get_summary()
        except Exception as e:  # noqa: BLE001 - a damaged file makes the mcap library raise almost anything
            raise PerceptionError(f"{self.path} is not a readable MCAP file ({type(e).__name__}: "
                                  f"{' '.join(str(e).split())[:200]})") from e
        return reader, summary

    def topics(self) -> dict[str, str]:
        """Topic -> schema name of every channel in the file."""
        _, summary = self._reader()
        if summary is None:
            raise PerceptionError(f"{self.path} has no summary section (truncated MCAP?); re-record or recover it")
        topics = {}
        for c in summary.channels.values():
            schema = summary.schemas.get(c.schema_id)
            if schema is None:
                raise PerceptionError(f"{self.path} is not a readable MCAP file: channel {c.topic!r} names schema "
                                      f"{c.schema_id}, which the file does not hold; re-record or recover it")
            topics[c.topic] = schema.name
        return topics

    def frames(self) -> Iterator[Frame]:

        if self._file is None:
            self.open()
        topics = self.topics()
        if self.topic not in topics:
            images = sorted(t for t, s in topics.items() if s in IMAGE_SCHEMAS)
            raise PerceptionError(f"topic {self.topic!r} is not in {self.path}; image topics there: {images}")
        if topics[self.topic] not in IMAGE_SCHEMAS:
            raise PerceptionError(f"topic {self.topic!r} carries {topics[self.topic]}, not an image; "
                                  f"supported: {sorted(IMAGE_SCHEMAS)}")
        camera = self.camera
        if camera is None:
            infos = sorted(t for t, s in topics.items() if s in INFO_SCHEMAS)
            if self.info_topic is None or self.info_topic not in topics:
                raise PerceptionError(f"no camera model: camera-info topic {self.info_topic!r} is not in "
                                      f"{self.path} (camera-info topics there: {infos}); pass info_topic or camera")
        wanted = [self.topic] + ([self.info_topic] if self.info_topic in topics else []) + \
                 ([self.truth_topic] if self.truth_topic in topics else [])
        reader, _ = self._reader()
        truth: dict = {}
        try:
            for schema, channel, _msg, dec in reader.iter_decoded_messages(topics=wanted, log_time_order=True):
                if channel.topic == self.info_topic:
                    if self.recorded_camera is None:
                        self.recorded_camera = camera_from_info(dec, schema.name)
                    camera = camera or self.recorded_camera
                elif channel.topic == self.truth_topic:
                    truth = _truth_from_tf(dec)
                elif channel.topic == self.topic:
                    if camera is None:
                        raise PerceptionError(f"image on {self.topic!r} at {_msg.log_time} ns arrived before any "
                                              f"camera model on {self.info_topic!r}")
                    yield Frame(_decode_image(schema.name, dec), int(_msg.log_time), camera, truth)
                    truth = {}
        except PerceptionError:
            raise
        except Exception as e:  # noqa: BLE001 - bad schema text, CDR payload or zstd/lz4 chunk: any error type
            raise PerceptionError(f"{self.path} is truncated or corrupt ({type(e).__name__}: "
                                  f"{' '.join(str(e).split())[:200]})") from e


def _truth_from_tf(msg) -> dict:
    """{child_frame_id: X_parent_child} from a decoded tf2_msgs/msg/TFMessage."""
    out = {}
    for tf in msg.transforms:
        t, q = tf.transform.translation, tf.transform.rotation
        from scipy.spatial.transform import Rotation

        X = np.eye(4)
        X[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        X[:3, 3] = (t.x, t.y, t.z)
        out[tf.child_frame_id] = X
    return out


class _JsonDecoders:
    """mcap decoder factory for json-encoded (Foxglove JSON) messages: returns plain dicts."""

    def decoder_for(self, message_encoding: str, schema):
        if message_encoding != "json":
            return None
        return lambda data: json.loads(bytes(data))
