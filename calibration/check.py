"""Reprojection check of a calibration (K, dist, X_WC) against images of a board at a known pose X_WM."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from calibration.board import BoardSpec
from calibration.camera import CameraModel
from calibration.detect import BoardDetector, to_gray
from calibration.errors import CalibrationError
from calibration.extrinsics import invert


@dataclass
class ReprojectionCheck:
    """Distances (px) between detected board corners and the corners predicted by the calibration."""

    rms_px: float
    max_px: float
    n_corners: int
    n_images: int
    limit_px: float
    mean_offset_px: np.ndarray  # mean (du, dv): a shift means a pose error, a radial pattern an intrinsics error

    @property
    def ok(self) -> bool:
        """True when the RMS error is within the limit."""
        return self.rms_px <= self.limit_px

    def raise_if_bad(self) -> None:
        """Raise CalibrationError when the calibration no longer predicts the board."""
        if not self.ok:
            du, dv = self.mean_offset_px
            raise CalibrationError(
                f"calibration check failed: board corners reproject with RMS {self.rms_px:.2f} px "
                f"(max {self.max_px:.2f} px) "
                f"> {self.limit_px:.2f} px over {self.n_corners} corners in {self.n_images} images, mean offset "
                f"({du:+.2f}, {dv:+.2f}) px; the camera or the board moved, or the camera file is stale: recalibrate"
            )


def check_reprojection(
    frames: Iterable[tuple[np.ndarray, Any]],
    camera: CameraModel,
    X_WC: np.ndarray,
    board: BoardSpec,
    X_WM: np.ndarray | Iterable[np.ndarray],
    limit_px: float = 1.0,
) -> ReprojectionCheck:
    """Compare detections of the board with its projection through X_WC; X_WM is one pose or one per frame."""
    frames = list(frames)
    X_WM = np.asarray(X_WM, dtype=np.float64)
    poses = np.broadcast_to(X_WM, (len(frames), 4, 4)) if X_WM.shape == (4, 4) else X_WM.reshape(-1, 4, 4)
    if len(poses) != len(frames):
        raise CalibrationError(f"check_reprojection got {len(frames)} frames but {len(poses)} board poses")
    X_CW = invert(np.asarray(X_WC, dtype=np.float64))
    detector = BoardDetector(board, camera)
    errs = []
    for (image, stamp), X in zip(frames, poses):
        gray = to_gray(image)
        camera.check_image_size(gray.shape[1], gray.shape[0], what=f"frame {stamp!r}")
        det = detector.detect(gray)
        if det.n_corners == 0:
            continue
        X_CM = X_CW @ X
        p_C = det.obj_pts @ X_CM[:3, :3].T + X_CM[:3, 3]
        if np.any(p_C[:, 2] <= 0):
            raise CalibrationError(f"frame {stamp!r}: the calibration puts the detected board behind the camera")
        errs.append(det.img_pts - camera.project(p_C))
    if not errs:
        raise CalibrationError(f"calibration check: the board {board.to_string()} was not found in any of "
                               f"{len(frames)} frames")
    e = np.concatenate(errs)
    d = np.linalg.norm(e, axis=1)
    return ReprojectionCheck(rms_px=float(np.sqrt(np.mean(d**2))), max_px=float(d.max()), n_corners=len(d),
                             n_images=len(errs), limit_px=limit_px, mean_offset_px=e.mean(axis=0))
