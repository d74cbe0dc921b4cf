"""Pinhole camera model: intrinsics K, distortion, image size and frame id."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration.errors import CalibrationError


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
            raise CalibrationError(f"camera distortion must have 0, 4, 5, 8, 12 or 14 finite values; got {dist.tolist()}")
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
