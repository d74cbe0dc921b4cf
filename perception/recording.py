"""Record camera frames to MCAP in the ROS 2 convention: CompressedImage + CameraInfo, ground truth as TFMessage.

No ROS install is needed: the `.msg` definitions are written out here in rosbag2's concatenated format
(mcap-ros2-support needs each message's full text with its dependencies). Files use no chunk compression, since
JPEG payloads do not compress further.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer
from scipy.spatial.transform import Rotation

from calibration.camera import CameraModel
from perception.errors import PerceptionError

_SEP = "=" * 80 + "\n"
_HEADER = (_SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
           + _SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
COMPRESSED_IMAGE_DEF = "std_msgs/Header header\nstring format\nuint8[] data\n" + _HEADER
CAMERA_INFO_DEF = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
                   "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
                   "sensor_msgs/RegionOfInterest roi\n" + _HEADER
                   + _SEP + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
                   "uint32 width\nbool do_rectify\n")
TF_MESSAGE_DEF = ("geometry_msgs/TransformStamped[] transforms\n"
                  + _SEP + "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
                  "geometry_msgs/Transform transform\n" + _HEADER
                  + _SEP + "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n"
                  "geometry_msgs/Quaternion rotation\n"
                  + _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
                  + _SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n")


def _header(stamp_ns: int, frame_id: str) -> dict:
    return {"stamp": {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)},
            "frame_id": frame_id}


def camera_info_msg(camera: CameraModel, stamp_ns: int) -> dict:
    """A sensor_msgs/msg/CameraInfo dict for `camera` (projection P = [K | 0], no rectification)."""
    P = np.zeros((3, 4))
    P[:, :3] = camera.K
    return {"header": _header(stamp_ns, camera.frame_id), "height": camera.height, "width": camera.width,
            "distortion_model": camera.distortion_model, "d": [float(v) for v in camera.dist],
            "k": camera.K.ravel().tolist(), "r": np.eye(3).ravel().tolist(), "p": P.ravel().tolist(),
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def tf_msg(poses: dict[str, np.ndarray], parent: str, stamp_ns: int) -> dict:
    """A tf2_msgs/msg/TFMessage dict with one transform parent -> child per entry of poses (X_parent_child)."""
    out = []
    for child, X in poses.items():
        q = Rotation.from_matrix(np.asarray(X)[:3, :3]).as_quat()
        out.append({"header": _header(stamp_ns, parent), "child_frame_id": child,
                    "transform": {"translation": dict(zip("xyz", map(float, np.asarray(X)[:3, 3]))),
                                  "rotation": dict(zip("xyzw", map(float, q)))}})
    return {"transforms": out}


class McapRecorder:
    """Writes frames to an MCAP file: JPEG images, the camera model, optional ground-truth poses in frame W."""

    def __init__(self, path: str | Path, image_topic: str = "/camera/image_raw/compressed",
                 info_topic: str = "/camera/camera_info", truth_topic: str = "/ground_truth/tf",
                 jpeg_quality: int = 92, world_frame: str = "WAIST") -> None:
        self.path, self.image_topic, self.info_topic = Path(path), image_topic, info_topic
        self.truth_topic, self.jpeg_quality, self.world_frame = truth_topic, int(jpeg_quality), world_frame
        self._f = None
        self._w = None

    def __enter__(self) -> "McapRecorder":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        """Create the file and register the three schemas."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._w = Ros2Writer(self._f, compression=CompressionType.NONE)
        self._s_img = self._w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE_DEF)
        self._s_info = self._w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO_DEF)
        self._s_tf = self._w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MESSAGE_DEF)

    def write(self, image: np.ndarray, stamp_ns: int, camera: CameraModel,
              truth_W: dict[str, np.ndarray] | None = None) -> int:
        """Append one frame (uint8 BGR/gray) with its CameraInfo and truth poses X_W*; returns the JPEG size."""
        if self._w is None:
            raise PerceptionError("recorder is not open; use `with McapRecorder(path) as rec:`")
        if image.dtype != np.uint8 or (image.shape[1], image.shape[0]) != (camera.width, camera.height):
            raise PerceptionError(f"image must be uint8 {camera.width}x{camera.height} to match the camera model, "
                                  f"got {image.dtype} {image.shape[1]}x{image.shape[0]}")
        ok, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise PerceptionError("JPEG encoding failed")
        t = int(stamp_ns)
        self._w.write_message(self.info_topic, self._s_info, camera_info_msg(camera, t), log_time=t, publish_time=t)
        if truth_W:
            self._w.write_message(self.truth_topic, self._s_tf, tf_msg(truth_W, self.world_frame, t),
                                  log_time=t, publish_time=t)
        self._w.write_message(self.image_topic, self._s_img,
                              {"header": _header(t, camera.frame_id), "format": "jpeg", "data": jpg.tobytes()},
                              log_time=t, publish_time=t)
        return int(jpg.size)

    def close(self) -> None:
        """Write the summary and close the file."""
        if self._w is not None:
            self._w.finish()
            self._w = None
        if self._f is not None:
            self._f.close()
            self._f = None
