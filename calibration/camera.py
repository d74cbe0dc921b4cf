"""Pinhole camera model (K, distortion, image size, frame id), its ROS camera_info YAML file and CameraInfo dict."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from calibration.errors import CalibrationError
from calibration.files import atomic_write_text, read_yaml_mapping

# ROS distortion model name for each OpenCV coefficient count we can express in camera_info.
_ROS_MODEL_BY_COUNT = {5: "plumb_bob", 8: "rational_polynomial"}
_COUNT_BY_ROS_MODEL = {"plumb_bob": 5, "rational_polynomial": 8}


@dataclass(frozen=True)
class CameraModel:
    """A calibrated pinhole camera. K is 3x3 in pixels; `dist` holds OpenCV's plumb-bob coefficients."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    frame_id: str = "camera"
    distortion_model: str = "plumb_bob"
    extra: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(f"camera K must be a finite 3x3 matrix with fx, fy > 0; got {K.tolist()}")
        if dist.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise CalibrationError("camera distortion must have 0, 4, 5, 8, 12 or 14 finite values; "
                                   f"got {dist.tolist()}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise CalibrationError(f"camera image size must be positive; got {self.width}x{self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist if dist.size else np.zeros(5))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @classmethod
    def ideal(cls, width: int = 640, height: int = 480, f_px: float = 600.0, frame_id: str = "camera") -> "CameraModel":
        """A distortion-free camera with the principal point at the image centre."""
        K = np.array([[f_px, 0.0, (width - 1) / 2.0], [0.0, f_px, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls(K=K, dist=np.zeros(5), width=width, height=height, frame_id=frame_id)

    def project(self, p_C: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of points (N, 3) given in the camera frame C (metres, z forward)."""
        p_C = np.asarray(p_C, dtype=np.float64).reshape(-1, 3)
        img, _ = cv2.projectPoints(p_C, np.zeros(3), np.zeros(3), self.K, self.dist)
        return img.reshape(-1, 2)

    def is_close(self, other: "CameraModel", atol_px: float = 1e-9, atol_dist: float = 1e-12) -> bool:
        """True when size, frame id, K (px) and distortion agree within tolerance (arrays make `==` unusable)."""
        return (
            (self.width, self.height, self.frame_id) == (other.width, other.height, other.frame_id)
            and np.allclose(self.K, other.K, atol=atol_px, rtol=0)
            and self.dist.shape == other.dist.shape
            and np.allclose(self.dist, other.dist, atol=atol_dist, rtol=0)
        )

    def pixel_difference(self, other: "CameraModel", grid: int = 9) -> float:
        """Largest shift (px) of a pixel when its viewing ray under this model is imaged by `other` (same size)."""
        u, v = np.meshgrid(np.linspace(0, self.width - 1, grid), np.linspace(0, self.height - 1, grid))
        px = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        rays = cv2.undistortPoints(px, self.K, self.dist).reshape(-1, 2)
        p_C = np.column_stack([rays, np.ones(len(rays))])
        return float(np.max(np.linalg.norm(other.project(p_C) - px.reshape(-1, 2), axis=1)))

    def check_image_size(self, width: int, height: int, what: str = "image") -> None:
        """Raise CalibrationError unless an image of width x height px matches this camera."""
        if (int(width), int(height)) != (self.width, self.height):
            raise CalibrationError(
                f"{what} is {width}x{height} px but camera {self.frame_id!r} is calibrated for "
                f"{self.width}x{self.height} px; use the camera file made for this resolution"
            )

    @property
    def R_rect(self) -> np.ndarray:
        """Rectification matrix (identity for a monocular camera unless the file said otherwise)."""
        return np.asarray(self.extra.get("R", np.eye(3)), dtype=np.float64).reshape(3, 3)

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix of the rectified image; [K | 0] for a monocular camera unless the file said
        otherwise."""
        if "P" in self.extra:
            return np.asarray(self.extra["P"], dtype=np.float64).reshape(3, 4)
        return np.hstack([self.K, np.zeros((3, 1))])


def _ros_dist(cam: CameraModel) -> tuple[str, list[float]]:
    """ROS distortion model name and coefficient list for a camera (4 plumb-bob values are padded with k3 = 0)."""
    d = cam.dist.tolist()
    if len(d) == 4:
        d = d + [0.0]
    if len(d) not in _ROS_MODEL_BY_COUNT:
        raise CalibrationError(
            f"camera {cam.frame_id!r} has {len(d)} distortion coefficients; ROS camera_info supports "
            "5 (plumb_bob) or 8 (rational_polynomial)"
        )
    return _ROS_MODEL_BY_COUNT[len(d)], [float(v) for v in d]


def _ros_dist_in(model: str, d: Any, where: str) -> np.ndarray:
    """Validate a ROS distortion model + coefficients and return OpenCV coefficients."""
    if model not in _COUNT_BY_ROS_MODEL:
        raise CalibrationError(f"{where}: distortion_model {model!r} is not supported; "
                               f"valid: {list(_COUNT_BY_ROS_MODEL)}")
    d = np.asarray(d if d is not None else [], dtype=np.float64).reshape(-1)
    if d.size == 0:
        return np.zeros(5)
    need = _COUNT_BY_ROS_MODEL[model]
    if model == "plumb_bob" and d.size == 4:
        d = np.append(d, 0.0)
    if d.size != need:
        raise CalibrationError(f"{where}: {model} needs {need} distortion coefficients; got {d.size}")
    return d


def _matrix(node: Any, rows: int, cols: int, where: str, name: str) -> np.ndarray:
    """A rows x cols matrix from a ROS YAML {rows, cols, data} node."""
    if not isinstance(node, dict) or "data" not in node:
        raise CalibrationError(f"{where}: {name} must be a mapping with rows, cols and data")
    if (node.get("rows", rows), node.get("cols", cols)) != (rows, cols):
        raise CalibrationError(f"{where}: {name} must be {rows}x{cols}; got {node.get('rows')}x{node.get('cols')}")
    data = np.asarray(node["data"], dtype=np.float64).reshape(-1)
    if data.size != rows * cols or not np.all(np.isfinite(data)):
        raise CalibrationError(f"{where}: {name} needs {rows * cols} finite values; got {data.size}")
    return data.reshape(rows, cols)


def _check_principal_point(K: np.ndarray, width: int, height: int, where: str) -> None:
    """A principal point outside the image means the file belongs to another resolution."""
    cx, cy = K[0, 2], K[1, 2]
    if not (0.0 <= cx <= width and 0.0 <= cy <= height):
        raise CalibrationError(
            f"{where}: principal point ({cx:.1f}, {cy:.1f}) px lies outside the {width}x{height} image; "
            "image_width/image_height do not match camera_matrix (a file for another resolution?)"
        )


def camera_to_yaml_dict(cam: CameraModel, camera_name: str | None = None) -> dict:
    """The ROS `camera_calibration` YAML mapping for a camera."""
    model, d = _ros_dist(cam)

    def node(M: np.ndarray) -> dict:
        return {"rows": int(M.shape[0]), "cols": int(M.shape[1]), "data": [float(v) for v in M.reshape(-1)]}

    return {
        "image_width": cam.width,
        "image_height": cam.height,
        "camera_name": camera_name or cam.frame_id,
        "camera_matrix": node(cam.K),
        "distortion_model": model,
        "distortion_coefficients": {"rows": 1, "cols": len(d), "data": d},
        "rectification_matrix": node(cam.R_rect),
        "projection_matrix": node(cam.P),
    }


def camera_from_yaml_dict(data: dict, where: str = "camera_info", frame_id: str | None = None) -> CameraModel:
    """A CameraModel from a ROS camera_info YAML mapping (frame id defaults to camera_name)."""
    missing = [k for k in ("image_width", "image_height", "camera_matrix", "distortion_coefficients") if k not in data]
    if missing:
        raise CalibrationError(f"{where}: missing keys {missing} (ROS camera_info YAML format)")
    try:
        width, height = int(data["image_width"]), int(data["image_height"])
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: image_width and image_height must be integers") from None
    K = _matrix(data["camera_matrix"], 3, 3, where, "camera_matrix")
    _check_principal_point(K, width, height, where)
    dnode = data["distortion_coefficients"]
    model = str(data.get("distortion_model", "plumb_bob"))
    dist = _ros_dist_in(model, dnode.get("data") if isinstance(dnode, dict) else dnode, where)
    extra = {}
    if "rectification_matrix" in data:
        extra["R"] = _matrix(data["rectification_matrix"], 3, 3, where, "rectification_matrix")
    if "projection_matrix" in data:
        extra["P"] = _matrix(data["projection_matrix"], 3, 4, where, "projection_matrix")
    name = frame_id or str(data.get("camera_name") or "camera")
    return CameraModel(K=K, dist=dist, width=width, height=height, frame_id=name, distortion_model=model, extra=extra)


def save_camera_yaml(path: str | os.PathLike, cam: CameraModel, camera_name: str | None = None) -> Path:
    """Write a ROS camera_info YAML file atomically."""
    text = yaml.safe_dump(camera_to_yaml_dict(cam, camera_name), sort_keys=False, default_flow_style=None)
    return atomic_write_text(path, text)


def load_camera_yaml(
    path: str | os.PathLike, expected_size: tuple[int, int] | None = None, frame_id: str | None = None
) -> CameraModel:
    """Read a ROS camera_info YAML file; `expected_size` (width, height) px makes a resolution mismatch an error."""
    where = f"camera file {path}"
    cam = camera_from_yaml_dict(read_yaml_mapping(path, "camera"), where, frame_id)
    if expected_size is not None and tuple(int(v) for v in expected_size) != (cam.width, cam.height):
        raise CalibrationError(
            f"{where} is for {cam.width}x{cam.height} px images but the images are "
            f"{expected_size[0]}x{expected_size[1]} px; recalibrate or use the file for this resolution"
        )
    return cam


def _get(msg: Any, key: str, default: Any = None) -> Any:
    """Field of a dict or of a decoded message object (mcap_ros2 returns objects with attributes)."""
    if isinstance(msg, dict):
        return msg.get(key, default)
    return getattr(msg, key, default)


def camera_to_info_msg(cam: CameraModel, stamp_ns: int = 0) -> dict:
    """A ROS 2 sensor_msgs/CameraInfo as a plain dict (for the MCAP ROS 2 writer)."""
    model, d = _ros_dist(cam)
    return {
        "header": {"stamp": {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)},
                   "frame_id": cam.frame_id},
        "height": cam.height,
        "width": cam.width,
        "distortion_model": model,
        "d": d,
        "k": [float(v) for v in cam.K.reshape(-1)],
        "r": [float(v) for v in cam.R_rect.reshape(-1)],
        "p": [float(v) for v in cam.P.reshape(-1)],
        "binning_x": 0,
        "binning_y": 0,
        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
    }


def camera_from_info_msg(msg: Any) -> CameraModel:
    """A CameraModel from a CameraInfo dict or decoded message (keys k, d, r, p, width, height, header.frame_id)."""
    where = "CameraInfo message"
    width, height = int(_get(msg, "width", 0)), int(_get(msg, "height", 0))
    k = np.asarray(_get(msg, "k", []), dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise CalibrationError(f"{where}: k must hold 9 values; got {k.size}")
    K = k.reshape(3, 3)
    _check_principal_point(K, width, height, where)
    model = str(_get(msg, "distortion_model", "") or "plumb_bob")
    dist = _ros_dist_in(model, list(_get(msg, "d", []) or []), where)
    extra = {}
    r, p = list(_get(msg, "r", []) or []), list(_get(msg, "p", []) or [])
    if len(r) == 9 and any(r):
        extra["R"] = np.asarray(r, dtype=np.float64).reshape(3, 3)
    if len(p) == 12 and any(p):
        extra["P"] = np.asarray(p, dtype=np.float64).reshape(3, 4)
    header = _get(msg, "header")
    frame_id = str(_get(header, "frame_id", "") or "camera") if header is not None else "camera"
    return CameraModel(K=K, dist=dist, width=width, height=height, frame_id=frame_id, distortion_model=model,
                       extra=extra)
