"""Camera intrinsics from ChArUco views: per-view quality checks with reasons, calibrateCamera, reprojection errors."""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Iterable

import cv2
import numpy as np

from calibration.board import BoardSpec
from calibration.camera import CameraModel
from calibration.detect import BoardDetection, BoardDetector, diagnose_board_mismatch, to_gray
from calibration.errors import CalibrationError

log = logging.getLogger(__name__)

_COVERAGE_GRID = (8, 6)  # image cells (x, y) used to measure how much of the image the corners cover


@dataclass(frozen=True)
class ViewQuality:
    """Thresholds a view must pass to be used for calibration."""

    min_corners: int = 10  # ChArUco corners in the view
    min_area_frac: float = 0.02  # convex hull of the corners / image area
    max_blur_px: float = 1.6  # estimated Gaussian edge blur sigma (px)
    min_motion_px: float = 4.0  # mean corner shift to every accepted view; below it the view is a duplicate
    max_view_error_px: float = 1.0  # per-view RMS after calibration (also > 3x the median) rejects the view
    min_coverage: float = 0.25  # fraction of the image cells the corners of all used views hit


@dataclass
class ViewReport:
    """What happened to one input frame: its measurements and, if rejected, why."""

    stamp: Any
    n_corners: int
    area_frac: float
    blur_px: float | None
    reasons: list[str] = field(default_factory=list)
    error_px: float | None = None  # per-view RMS reprojection error, for views used in the calibration

    @property
    def used(self) -> bool:
        """True when the view went into the final calibration."""
        return not self.reasons


@dataclass
class IntrinsicsResult:
    """A calibrated camera with its RMS error (px), the per-frame reports and the board pose X_CM per used view."""

    camera: CameraModel
    rms_px: float
    views: list[ViewReport]
    X_CM: list[np.ndarray]
    coverage: float
    std_K: np.ndarray  # standard deviations of fx, fy, cx, cy (px) from OpenCV
    timings_s: dict[str, float]

    @property
    def used(self) -> list[ViewReport]:
        """Reports of the views used."""
        return [v for v in self.views if v.used]

    @property
    def rejected(self) -> list[ViewReport]:
        """Reports of the views rejected, each with its reasons."""
        return [v for v in self.views if not v.used]

    def position_error_m(self, distance_m: float) -> tuple[float, float]:
        """(at the image centre, worst over the image) 1-sigma position error (m) at `distance_m` from std_K."""
        return position_error_m(self.camera, self.std_K, distance_m)


def position_error_m(camera: CameraModel, std_K: np.ndarray, distance_m: float, grid: int = 9) -> tuple[float, float]:
    """1-sigma lateral position error (m) of a point `distance_m` in front of the camera, from the standard deviations
    of fx, fy, cx, cy (px): each parameter moved by its sigma, the point re-found on its pixel's ray at the same depth,
    the four shifts added in quadrature. Returns (at the image centre, worst over a grid across the image)."""
    std = np.asarray(std_K, float).reshape(-1)[:4]
    if not (np.isfinite(distance_m) and distance_m > 0) or std.size != 4 or not np.all(np.isfinite(std)):
        raise CalibrationError(f"position error needs a distance > 0 m and four finite sigmas; got {distance_m}, {std}")
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, grid), np.linspace(0, camera.height - 1, grid))
    px = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    px = np.vstack([[camera.K[0, 2], camera.K[1, 2], 1.0], px])
    p = distance_m * px @ np.linalg.inv(camera.K).T
    sq = np.zeros(len(px))
    for (r, c), s in zip(((0, 0), (1, 1), (0, 2), (1, 2)), std):
        K = camera.K.copy()
        K[r, c] += s
        sq += np.sum((distance_m * px @ np.linalg.inv(K).T - p) ** 2, axis=1)
    err = np.sqrt(sq)
    return float(err[0]), float(err[1:].max())


def estimate_blur_px(gray: np.ndarray, det: BoardDetection) -> float | None:
    """Gaussian edge-blur sigma (px) over the board region: contrast / (sqrt(2 pi) * peak gradient).

    Unlike the variance of the Laplacian this does not depend on how many edges the board shows (its distance)
    or on the contrast, so one threshold works at every distance.
    """
    pts = det.img_pts if det.n_corners else (np.concatenate(det.marker_corners) if det.marker_corners else None)
    if pts is None or len(pts) < 3:
        return None
    x, y, w, h = cv2.boundingRect(pts.astype(np.float32))
    roi = gray[max(y, 0):y + h, max(x, 0):x + w].astype(np.float32)
    if roi.size < 64:
        return None
    g = np.hypot(cv2.Sobel(roi, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(roi, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
    lo, hi = np.percentile(roi, [5, 95])
    peak = float(np.percentile(g, 99.5))
    return float((hi - lo) / (np.sqrt(2.0 * np.pi) * peak)) if peak > 0 else None


def _hull_area_frac(pts: np.ndarray, width: int, height: int) -> float:
    """Convex-hull area of image points over the image area."""
    if len(pts) < 3:
        return 0.0
    return float(cv2.contourArea(cv2.convexHull(pts.astype(np.float32)))) / float(width * height)


def _duplicate_of(det: BoardDetection, accepted: list[tuple[Any, BoardDetection]], min_motion_px: float) -> Any:
    """Stamp of an accepted view whose shared corners moved less than `min_motion_px` on average, else None."""
    for stamp, other in accepted:
        common, ia, ib = np.intersect1d(det.ids, other.ids, return_indices=True)
        if len(common) >= 0.5 * min(det.n_corners, other.n_corners):
            shift = np.linalg.norm(det.img_pts[ia] - other.img_pts[ib], axis=1).mean()
            if shift < min_motion_px:
                return stamp
    return None


def check_view(det: BoardDetection, gray: np.ndarray, quality: ViewQuality) -> ViewReport:
    """Measure one detection and list the quality checks it fails (stamp is filled by the caller)."""
    h, w = gray.shape
    area = _hull_area_frac(det.img_pts, w, h)
    blur = estimate_blur_px(gray, det)
    reasons = []
    if det.n_corners < quality.min_corners:
        reasons.append(f"{det.n_corners} ChArUco corners < {quality.min_corners} needed")
    elif area < quality.min_area_frac:
        reasons.append(f"corners span {100 * area:.1f}% of the image < {100 * quality.min_area_frac:.1f}% "
                       "(board too small or edge-on)")
    if blur is not None and blur > quality.max_blur_px:
        reasons.append(f"blurred: edge sigma {blur:.2f} px > {quality.max_blur_px:.2f} px")
    return ViewReport(stamp=None, n_corners=det.n_corners, area_frac=area, blur_px=blur, reasons=reasons)


def _coverage(dets: list[BoardDetection], width: int, height: int) -> float:
    """Fraction of the coverage-grid cells that contain at least one corner."""
    gx, gy = _COVERAGE_GRID
    hit = np.zeros((gy, gx), bool)
    for d in dets:
        ix = np.clip((d.img_pts[:, 0] / width * gx).astype(int), 0, gx - 1)
        iy = np.clip((d.img_pts[:, 1] / height * gy).astype(int), 0, gy - 1)
        hit[iy, ix] = True
    return float(hit.mean())


_REASON_KINDS = (("corners <", "too few corners"), ("span", "board too small"), ("blurred", "blurred"),
                 ("duplicate", "duplicate view"), ("reprojection", "outlier view"))


def _reason_summary(reports: list[ViewReport]) -> str:
    """Counts of rejection kinds, for error messages."""
    kinds = Counter(next((k for key, k in _REASON_KINDS if key in r), r) for v in reports for r in v.reasons)
    return ", ".join(f"{n}x {k}" for k, n in kinds.most_common()) or "none"


def calibrate_intrinsics(
    source_frames: Iterable[tuple[np.ndarray, Any]],
    board: BoardSpec,
    *,
    quality: ViewQuality = ViewQuality(),
    min_views: int = 8,
    max_views: int = 60,
    flags: int = cv2.CALIB_FIX_K3,
    frame_id: str = "camera",
) -> IntrinsicsResult:
    """Calibrate K and distortion from (image, stamp) frames of a ChArUco board (folder, MCAP or live camera).

    Stops reading after `max_views` accepted views, so a live source ends. `flags` are OpenCV calibrateCamera
    flags; CALIB_FIX_K3 by default because k3 drifts with few views (to 0.26 on zero-distortion data).
    """
    t0 = time.perf_counter()
    detector = BoardDetector(board)
    reports: list[ViewReport] = []
    accepted: list[tuple[Any, BoardDetection]] = []
    report_of: dict[int, ViewReport] = {}
    first_images: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    for image, stamp in source_frames:
        gray = to_gray(image)
        h, w = gray.shape
        if size is None:
            size = (w, h)
        elif (w, h) != size:
            raise CalibrationError(f"frame {stamp!r} is {w}x{h} px but earlier frames are {size[0]}x{size[1]} px; "
                                   "calibrate one resolution at a time")
        if len(first_images) < 3:
            first_images.append(gray)
        det = detector.detect(gray)
        rep = check_view(det, gray, quality)
        rep.stamp = stamp
        if not rep.reasons:
            dup = _duplicate_of(det, accepted, quality.min_motion_px)
            if dup is not None:
                rep.reasons.append(f"duplicate of view {dup!r} (corners moved < {quality.min_motion_px:g} px)")
        reports.append(rep)
        if not rep.reasons:
            accepted.append((stamp, det))
            report_of[len(accepted) - 1] = rep
            if len(accepted) >= max_views:
                break
    t_detect = time.perf_counter() - t0
    if size is None:
        raise CalibrationError("the frame source gave no images; expected (image, stamp) pairs")
    if all(r.n_corners == 0 for r in reports):
        _, why = diagnose_board_mismatch(first_images, board)
        raise CalibrationError(f"no ChArUco corners in any of {len(reports)} frames: {why}")
    if len(accepted) < min_views:
        mismatch, why = diagnose_board_mismatch(first_images, board)
        if mismatch:  # few corners because the spec is wrong, not because the views are bad
            raise CalibrationError(f"only {len(accepted)} usable views of {len(reports)} frames: {why}")
        raise CalibrationError(
            f"only {len(accepted)} usable views of {len(reports)} frames; need at least {min_views}. "
            f"Rejections: {_reason_summary(reports)}. Show the board tilted, at several distances and across the image"
        )

    def run(keep: list[int]):
        objs = [accepted[i][1].obj_pts.astype(np.float32) for i in keep]
        imgs = [accepted[i][1].img_pts.astype(np.float32) for i in keep]
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        out = cv2.calibrateCameraExtended(objs, imgs, size, None, None, flags=flags, criteria=criteria)
        return out[:6] + (np.asarray(out[7]).reshape(-1),)

    t1 = time.perf_counter()
    keep = list(range(len(accepted)))
    rms, K, dist, rvecs, tvecs, std_int, per_view = run(keep)
    # One outlier pass: a view far above the others (a misdetected corner, motion) would bias every parameter.
    limit = max(quality.max_view_error_px, 3.0 * float(np.median(per_view)))
    bad = {i for i, e in zip(keep, per_view) if e > limit}
    if bad and len(keep) - len(bad) >= min_views:
        for i, e in zip(keep, per_view):
            if i in bad:
                report_of[i].reasons.append(f"reprojection error {e:.2f} px > {limit:.2f} px (outlier view)")
        keep = [i for i in keep if i not in bad]
        rms, K, dist, rvecs, tvecs, std_int, per_view = run(keep)
    t_calib = time.perf_counter() - t1
    for i, e in zip(keep, per_view):
        report_of[i].error_px = float(e)

    camera = CameraModel(K=K, dist=np.asarray(dist).reshape(-1), width=size[0], height=size[1], frame_id=frame_id)
    if not (0 <= K[0, 2] < size[0] and 0 <= K[1, 2] < size[1]):
        raise CalibrationError(f"calibration diverged: principal point ({K[0, 2]:.1f}, {K[1, 2]:.1f}) px is outside "
                               f"the {size[0]}x{size[1]} image; add views with the board tilted in different "
                               "directions")
    coverage = _coverage([accepted[i][1] for i in keep], *size)
    if coverage < quality.min_coverage:
        raise CalibrationError(
            f"the corners of the {len(keep)} used views cover only {100 * coverage:.0f}% of the image "
            f"(need {100 * quality.min_coverage:.0f}%); move the board into the corners and along the edges"
        )
    X_CM = []
    for rvec, tvec in zip(rvecs, tvecs):
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = cv2.Rodrigues(rvec)[0], np.asarray(tvec).reshape(3)
        X_CM.append(X)
    log.info("intrinsics: %d views used, %d rejected, RMS %.3f px", len(keep), len(reports) - len(keep), rms)
    return IntrinsicsResult(
        camera=camera,
        rms_px=float(rms),
        views=reports,
        X_CM=X_CM,
        coverage=coverage,
        std_K=np.asarray(std_int).reshape(-1)[:4].copy(),
        timings_s={"detect": t_detect, "calibrate": t_calib, "total": time.perf_counter() - t0},
    )
