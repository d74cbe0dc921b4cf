"""Eye-to-hand calibration: fixed camera, board on the robot hand -> X_WC and X_GM, with motion checks and residuals."""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec
from calibration.camera import CameraModel
from calibration.detect import MIN_PNP_CORNERS, BoardDetection, BoardDetector, board_pose, to_gray
from calibration.errors import CalibrationError
from calibration.extrinsics import ExtrinsicsResult, PoseResidual, invert, pose_error_mm, reprojection_rms

# cv2.calibrateHandEye methods (solved in eye-to-hand form) and cv2.calibrateRobotWorldHandEye methods.
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}
METHODS = tuple(HAND_EYE_METHODS) + tuple(ROBOT_WORLD_METHODS)

MIN_POSES = 4
MIN_ROTATION_DEG = 10.0  # largest relative hand rotation must reach this
MIN_AXIS_SPREAD_DEG = 5.0  # relative rotation axes must spread at least this far from a single line


def _rt(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return X[:3, :3].copy(), X[:3, 3].reshape(3, 1).copy()


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.asarray(t).reshape(3)
    return X


def rotation_diversity(X_WG: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Largest relative hand rotation (deg), spread of the relative-rotation axes off one line (deg), main axis (G)."""
    R = np.asarray(X_WG)[:, :3, :3]
    n = len(R)
    i, j = np.triu_indices(n, 1)
    rv = Rotation.from_matrix(np.einsum("nji,njk->nik", R[i], R[j])).as_rotvec()  # R_i^T R_j, in hand frame G_i
    ang = np.linalg.norm(rv, axis=1)
    if ang.size == 0 or ang.max() < 1e-9:
        return 0.0, 0.0, np.array([0.0, 0.0, 1.0])
    axes = rv[ang > np.deg2rad(2.0)] / ang[ang > np.deg2rad(2.0), None]
    if len(axes) < 2:
        return float(np.rad2deg(ang.max())), 0.0, rv[np.argmax(ang)] / ang.max()
    # axes are lines (a ~ -a): the second singular value of the axis matrix measures the spread off the main line
    _, s, vt = np.linalg.svd(axes, full_matrices=False)
    spread = float(np.rad2deg(np.arctan2(s[1], s[0])))
    axis = vt[0] * np.sign(vt[0][np.argmax(np.abs(vt[0]))])  # report the line with its largest component positive
    return float(np.rad2deg(ang.max())), spread, axis


def check_motion(X_WG: np.ndarray) -> None:
    """Raise CalibrationError when the hand poses cannot determine a hand-eye solution."""
    X_WG = np.asarray(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    if len(X_WG) < MIN_POSES:
        raise CalibrationError(f"hand-eye needs at least {MIN_POSES} usable poses; got {len(X_WG)}")
    max_deg, spread_deg, axis = rotation_diversity(X_WG)
    if max_deg < MIN_ROTATION_DEG:
        raise CalibrationError(
            f"degenerate hand-eye motion: the hand rotates at most {max_deg:.1f} deg between poses "
            f"(need >= {MIN_ROTATION_DEG:g} deg); tilt the hand about two different axes"
        )
    if spread_deg < MIN_AXIS_SPREAD_DEG:
        raise CalibrationError(
            f"degenerate hand-eye motion: all relative rotations are about one axis "
            f"({(np.round(axis, 3) + 0.0).tolist()} in the hand frame; "
            f"spread {spread_deg:.1f} deg < {MIN_AXIS_SPREAD_DEG:g} deg); "
            "the camera pose along that axis is unobservable, add poses tilted about a second, non-parallel axis"
        )


def select_diverse_poses(X_WG: np.ndarray, n: int, min_separation_deg: float = 8.0) -> list[int]:
    """Indices of up to n hand poses chosen greedily to maximise the smallest relative rotation between them."""
    X_WG = np.asarray(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    rots = Rotation.from_matrix(X_WG[:, :3, :3])
    chosen = [0]
    d = np.rad2deg((rots[0].inv() * rots).magnitude())
    while len(chosen) < min(n, len(X_WG)):
        k = int(np.argmax(d))
        if d[k] < min_separation_deg:
            break
        chosen.append(k)
        d = np.minimum(d, np.rad2deg((rots[k].inv() * rots).magnitude()))
    check_motion(X_WG[chosen])
    return chosen


def handeye_targets(X_WG_nominal: np.ndarray, n: int, max_tilt_deg: float = 25.0, max_shift_m: float = 0.04,
                    pivot_G: np.ndarray | None = None, seed: int = 0) -> list[np.ndarray]:
    """n diverse hand poses around a nominal one: tilts up to max_tilt_deg about pivot_G (e.g. the board centre,
    metres in the hand frame G, so the board stays in view), shifts up to max_shift_m in W."""
    rng = np.random.default_rng(seed)
    X0 = np.asarray(X_WG_nominal, dtype=np.float64)
    c_G = np.zeros(3) if pivot_G is None else np.asarray(pivot_G, dtype=np.float64).reshape(3)
    cands = [X0]
    for _ in range(8 * n):
        axis = rng.normal(size=3)
        dR = Rotation.from_rotvec(np.deg2rad(rng.uniform(0.3, 1.0) * max_tilt_deg) * axis / np.linalg.norm(axis))
        X_pivot = _pose(np.eye(3), c_G)
        X = X0 @ X_pivot @ _pose(dR.as_matrix(), np.zeros(3)) @ invert(X_pivot)
        X[:3, 3] += rng.uniform(-max_shift_m, max_shift_m, 3)
        cands.append(X)
    return [cands[i] for i in select_diverse_poses(np.array(cands), n)]


def solve_hand_eye(X_WG: np.ndarray, X_CM: np.ndarray, method: str = "park") -> tuple[np.ndarray, np.ndarray]:
    """Closed-form eye-to-hand solution: X_WC (camera in W) and X_GM (board on the hand), from paired poses."""
    X_WG = np.asarray(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    X_CM = np.asarray(X_CM, dtype=np.float64).reshape(-1, 4, 4)
    if len(X_WG) != len(X_CM):
        raise CalibrationError(f"hand-eye needs one board pose per hand pose; got {len(X_WG)} and {len(X_CM)}")
    check_motion(X_WG)
    if method in HAND_EYE_METHODS:
        # Eye-to-hand as eye-in-hand: pass base->gripper (X_GW) as "gripper2base"; "cam2gripper" is then X_WC.
        Rg, tg = zip(*(_rt(X) for X in invert(X_WG)))
        Rc, tc = zip(*(_rt(X) for X in X_CM))
        R, t = cv2.calibrateHandEye(list(Rg), list(tg), list(Rc), list(tc), method=HAND_EYE_METHODS[method])
        X_WC = _pose(R, t)
        X_GM = _mean_pose(invert(X_WG) @ X_WC @ X_CM)
    elif method in ROBOT_WORLD_METHODS:
        # A_i X = Z B_i with A_i = X_WG_i ("world2cam"), B_i = X_CM_i ("base2gripper"): X = X_GM, Z = X_WC.
        Ra, ta = zip(*(_rt(X) for X in X_WG))
        Rb, tb = zip(*(_rt(X) for X in X_CM))
        R_x, t_x, R_z, t_z = cv2.calibrateRobotWorldHandEye(list(Ra), list(ta), list(Rb), list(tb),
                                                             method=ROBOT_WORLD_METHODS[method])
        X_GM, X_WC = _pose(R_x, t_x), _pose(R_z, t_z)
    else:
        raise CalibrationError(f"unknown hand-eye method {method!r}; valid: {', '.join(METHODS)}")
    if not (np.all(np.isfinite(X_WC)) and np.all(np.isfinite(X_GM))):
        raise CalibrationError(f"hand-eye method {method!r} returned a non-finite pose; check the pose pairing")
    return X_WC, X_GM


def _mean_pose(X: np.ndarray) -> np.ndarray:
    """Chordal mean of a batch of poses."""
    return _pose(Rotation.from_matrix(X[:, :3, :3]).mean().as_matrix(), X[:, :3, 3].mean(axis=0))


def refine_hand_eye(X_WG: np.ndarray, dets: Sequence[BoardDetection], camera: CameraModel,
                    X_WC: np.ndarray, X_GM: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jointly refine X_WC and X_GM by minimising the corner reprojection error over all poses (px)."""

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (_pose(Rotation.from_rotvec(x[0:3]).as_matrix(), x[3:6]),
                _pose(Rotation.from_rotvec(x[6:9]).as_matrix(), x[9:12]))

    def residual(x: np.ndarray) -> np.ndarray:
        A, B = unpack(x)
        X_CW = invert(A)
        out = []
        for X, det in zip(X_WG, dets):
            X_CM = X_CW @ X @ B
            img, _ = cv2.projectPoints(det.obj_pts, cv2.Rodrigues(X_CM[:3, :3])[0], X_CM[:3, 3], camera.K, camera.dist)
            out.append((img.reshape(-1, 2) - det.img_pts).ravel())
        return np.concatenate(out)

    x0 = np.concatenate([Rotation.from_matrix(X_WC[:3, :3]).as_rotvec(), X_WC[:3, 3],
                         Rotation.from_matrix(X_GM[:3, :3]).as_rotvec(), X_GM[:3, 3]])
    # Huber loss: one misdetected corner should not pull the camera pose.
    sol = least_squares(residual, x0, loss="huber", f_scale=1.0, x_scale="jac", max_nfev=200)
    return unpack(sol.x)


def hand_eye_from_detections(X_WG: np.ndarray, dets: Sequence[BoardDetection], camera: CameraModel,
                             method: str = "park", refine: bool = True,
                             stamps: Sequence[Any] | None = None) -> ExtrinsicsResult:
    """X_WC and X_GM from hand poses X_WG (robot FK) and the board detections made at them, with residuals per pose."""
    t0 = time.perf_counter()
    X_WG = np.asarray(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    X_CM = np.array([board_pose(d, camera)[0] for d in dets])
    X_WC, X_GM = solve_hand_eye(X_WG, X_CM, method)
    t1 = time.perf_counter()
    if refine:
        X_WC, X_GM = refine_hand_eye(X_WG, dets, camera, X_WC, X_GM)
    t2 = time.perf_counter()
    X_CW = invert(X_WC)
    residuals, sq, n = [], 0.0, 0
    for i, (X, det, X_meas) in enumerate(zip(X_WG, dets, X_CM)):
        X_pred = X_CW @ X @ X_GM
        dt, dr = pose_error_mm(X_pred, X_meas)
        rms = reprojection_rms(det, camera, X_pred)
        residuals.append(PoseResidual(i, None if stamps is None else stamps[i], det.n_corners, dt, dr, rms))
        sq, n = sq + rms**2 * det.n_corners, n + det.n_corners
    return ExtrinsicsResult(X_WC=X_WC, method=f"handeye-{method}" + ("+refine" if refine else ""), residuals=residuals,
                            rms_px=float(np.sqrt(sq / n)), X_GM=X_GM,
                            timings_s={"solve": t1 - t0, "refine": t2 - t1})


def run_hand_eye(
    move_to: Callable[[np.ndarray], np.ndarray],
    capture: Callable[[], np.ndarray],
    targets_X_WG: Sequence[np.ndarray],
    camera: CameraModel,
    board: BoardSpec,
    method: str = "park",
    refine: bool = True,
) -> ExtrinsicsResult:
    """Visit each target hand pose, capture the board, and solve eye-to-hand.

    `move_to(X_WG)` moves the hand and returns the pose actually reached (robot FK); `capture()` returns an image
    taken after the robot has settled. Poses where the board is not seen are skipped with a reason.
    """
    if method not in METHODS:
        raise CalibrationError(f"unknown hand-eye method {method!r}; valid: {', '.join(METHODS)}")
    t0 = time.perf_counter()
    detector = BoardDetector(board, camera)
    reached, dets, idx, skipped = [], [], [], []
    for i, X_target in enumerate(targets_X_WG):
        X_reached = np.asarray(move_to(np.asarray(X_target, dtype=np.float64)), dtype=np.float64)
        if X_reached.shape != (4, 4) or not np.all(np.isfinite(X_reached)):
            raise CalibrationError(f"move_to returned {X_reached.shape} for pose {i}; expected the reached 4x4 X_WG")
        gray = to_gray(capture())
        camera.check_image_size(gray.shape[1], gray.shape[0], what=f"the image captured at pose {i}")
        det = detector.detect(gray)
        if det.n_corners < MIN_PNP_CORNERS:
            skipped.append((i, f"board not seen: {det.n_corners} ChArUco corners < {MIN_PNP_CORNERS}"))
            continue
        reached.append(X_reached)
        dets.append(det)
        idx.append(i)
    t_capture = time.perf_counter() - t0
    if len(dets) < MIN_POSES:
        detail = "; ".join(f"pose {i}: {r}" for i, r in skipped[:4])
        raise CalibrationError(f"only {len(dets)} of {len(targets_X_WG)} poses saw the board (need {MIN_POSES}): "
                               f"{detail}")
    result = hand_eye_from_detections(np.array(reached), dets, camera, method, refine, stamps=idx)
    result.skipped = skipped
    result.timings_s["capture"] = t_capture
    return result
