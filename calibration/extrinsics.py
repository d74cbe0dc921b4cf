"""Camera extrinsics X_WC from a ChArUco board lying at a known pose X_WM (board on the table)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec
from calibration.camera import CameraModel
from calibration.detect import MIN_PNP_CORNERS, BoardDetection, BoardDetector, board_pose, to_gray
from calibration.errors import CalibrationError


@dataclass
class PoseResidual:
    """How well one view agrees with the solution: board pose error (mm, deg) and corner reprojection RMS (px)."""

    index: int
    stamp: Any
    n_corners: int
    translation_mm: float
    rotation_deg: float
    reproj_rms_px: float


@dataclass
class ExtrinsicsResult:
    """Camera pose X_WC, the method used, per-view residuals and (hand-eye only) the board pose on the hand X_GM."""

    X_WC: np.ndarray
    method: str
    residuals: list[PoseResidual]
    rms_px: float
    X_GM: np.ndarray | None = None
    skipped: list[tuple[Any, str]] = field(default_factory=list)  # (stamp or index, reason) of unusable views
    timings_s: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, float]:
        """Scalar residual summary for the calibration file."""
        t = [r.translation_mm for r in self.residuals]
        a = [r.rotation_deg for r in self.residuals]
        return {"rms_px": self.rms_px, "n_views": float(len(self.residuals)),
                "max_translation_mm": float(max(t, default=0.0)), "max_rotation_deg": float(max(a, default=0.0))}


def pose_error_mm(X_a: np.ndarray, X_b: np.ndarray) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) between two poses."""
    dt = 1000.0 * float(np.linalg.norm(X_a[:3, 3] - X_b[:3, 3]))
    dr = float(np.rad2deg(Rotation.from_matrix(X_a[:3, :3].T @ X_b[:3, :3]).magnitude()))
    return dt, dr


def invert(X: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (or a batch (N, 4, 4))."""
    X = np.asarray(X, dtype=np.float64)
    R = X[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(X)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, X[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def reprojection_rms(det: BoardDetection, camera: CameraModel, X_CM: np.ndarray) -> float:
    """RMS distance (px) between detected corners and the board corners projected with the board pose X_CM."""
    p_C = det.obj_pts @ X_CM[:3, :3].T + X_CM[:3, 3]
    if np.any(p_C[:, 2] <= 0):
        return float("inf")  # the predicted board is behind the camera: as wrong as it gets
    err = camera.project(p_C) - det.img_pts
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def detect_views(
    frames: Iterable[tuple[np.ndarray, Any]], camera: CameraModel, board: BoardSpec
) -> tuple[list[tuple[Any, BoardDetection]], list[tuple[Any, str]]]:
    """Detections with enough corners for a board pose, and (stamp, reason) for every unusable frame."""
    detector = BoardDetector(board, camera)
    good, skipped = [], []
    for image, stamp in frames:
        gray = to_gray(image)
        camera.check_image_size(gray.shape[1], gray.shape[0], what=f"frame {stamp!r}")
        det = detector.detect(gray)
        if det.n_corners < MIN_PNP_CORNERS:
            skipped.append((stamp, f"{det.n_corners} ChArUco corners < {MIN_PNP_CORNERS} needed for a board pose"))
        else:
            good.append((stamp, det))
    return good, skipped


def extrinsics_from_table(
    frames: Iterable[tuple[np.ndarray, Any]], camera: CameraModel, board: BoardSpec, X_WM: np.ndarray
) -> ExtrinsicsResult:
    """X_WC from images of a board at the known pose X_WM (board frame M: x right, y down, z into the board).

    All views come from the fixed camera and the fixed board, so their corners go into one PnP: extra frames
    average the corner noise instead of averaging poses.
    """
    t0 = time.perf_counter()
    X_WM = np.asarray(X_WM, dtype=np.float64)
    views, skipped = detect_views(frames, camera, board)
    if not views:
        reasons = "; ".join(f"{s!r}: {r}" for s, r in skipped[:3]) or "no frames given"
        raise CalibrationError(f"the table board {board.to_string()} was not found in any frame ({reasons})")
    merged = BoardDetection(
        ids=np.concatenate([d.ids for _, d in views]),
        img_pts=np.concatenate([d.img_pts for _, d in views]),
        obj_pts=np.concatenate([d.obj_pts for _, d in views]),
        marker_corners=[],
        marker_ids=np.zeros(0, int),
    )
    X_CM, rms = board_pose(merged, camera)
    X_WC = X_WM @ invert(X_CM)
    residuals = []
    for i, (stamp, det) in enumerate(views):
        X_CM_i, _ = board_pose(det, camera)
        dt, dr = pose_error_mm(X_CM_i, X_CM)
        residuals.append(PoseResidual(i, stamp, det.n_corners, dt, dr, reprojection_rms(det, camera, X_CM)))
    return ExtrinsicsResult(X_WC=X_WC, method="table", residuals=residuals, rms_px=rms, skipped=skipped,
                            timings_s={"total": time.perf_counter() - t0})
