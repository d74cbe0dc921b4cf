"""ChArUco board detection, board pose (X_CM) by PnP, and diagnosis of a board spec that does not match the images."""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from calibration.board import DICTIONARIES, BoardSpec
from calibration.camera import CameraModel
from calibration.errors import CalibrationError

MIN_PNP_CORNERS = 6  # matchImagePoints + a planar PnP need at least this many


@dataclass
class BoardDetection:
    """ChArUco corners found in one image: ids, pixel coordinates (N, 2) and board-frame points (N, 3) in metres."""

    ids: np.ndarray
    img_pts: np.ndarray
    obj_pts: np.ndarray
    marker_corners: list[np.ndarray]
    marker_ids: np.ndarray

    @property
    def n_corners(self) -> int:
        """Number of ChArUco corners found."""
        return int(self.ids.size)


def to_gray(image: np.ndarray) -> np.ndarray:
    """8-bit single-channel view of a gray, BGR or BGRA image."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif img.ndim != 2:
        raise CalibrationError(f"image must be HxW, HxWx3 or HxWx4; got shape {img.shape}")
    if img.dtype != np.uint8:
        raise CalibrationError(f"image must be 8-bit (uint8); got {img.dtype}")
    return img


class BoardDetector:
    """Detects one ChArUco board. Holds OpenCV detector state: one per thread."""

    def __init__(self, board: BoardSpec, camera: CameraModel | None = None) -> None:
        self.board = board
        self._cv_board = board.cv_board()
        ch_params = cv2.aruco.CharucoParameters()
        if camera is not None:
            # With known intrinsics OpenCV interpolates corners by pose instead of local homographies
            # (better under distortion).
            ch_params.cameraMatrix, ch_params.distCoeffs = camera.K, camera.dist
        det_params = cv2.aruco.DetectorParameters()
        self._detector = cv2.aruco.CharucoDetector(self._cv_board, ch_params, det_params)

    def detect(self, image: np.ndarray) -> BoardDetection:
        """ChArUco corners in an image (possibly none: check `n_corners`)."""
        gray = to_gray(image)
        ch_corners, ch_ids, mk_corners, mk_ids = self._detector.detectBoard(gray)
        mk_ids = np.zeros(0, int) if mk_ids is None else np.asarray(mk_ids).reshape(-1)
        mk_corners = [np.asarray(c, np.float64).reshape(4, 2) for c in (mk_corners or ())]
        if ch_ids is None or len(ch_ids) == 0 or ch_corners is None or len(ch_corners) == 0:
            empty = np.zeros((0, 2))
            return BoardDetection(np.zeros(0, int), empty, np.zeros((0, 3)), mk_corners, mk_ids)
        obj, img = self._cv_board.matchImagePoints(ch_corners, ch_ids)
        return BoardDetection(
            ids=np.asarray(ch_ids).reshape(-1).astype(int),
            img_pts=np.asarray(img, np.float64).reshape(-1, 2),
            obj_pts=np.asarray(obj, np.float64).reshape(-1, 3),
            marker_corners=mk_corners,
            marker_ids=mk_ids,
        )


def board_pose(det: BoardDetection, camera: CameraModel) -> tuple[np.ndarray, float]:
    """Board pose X_CM (4x4, metres) from one detection and the RMS reprojection error in px."""
    if det.n_corners < MIN_PNP_CORNERS:
        raise CalibrationError(f"board pose needs at least {MIN_PNP_CORNERS} ChArUco corners; got {det.n_corners}")
    # IPPE gives the planar solution without a seed; LM refinement then polishes it on all corners.
    ok, rvec, tvec = cv2.solvePnP(det.obj_pts, det.img_pts, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("solvePnP failed on the board corners (degenerate corner layout?)")
    rvec, tvec = cv2.solvePnPRefineLM(det.obj_pts, det.img_pts, camera.K, camera.dist, rvec, tvec)
    proj, _ = cv2.projectPoints(det.obj_pts, rvec, tvec, camera.K, camera.dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - det.img_pts) ** 2, axis=1))))
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
    return X, rms


def _count_markers(gray: np.ndarray, dictionary_name: str) -> int:
    """Number of markers of one dictionary found in the image."""
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary_name]))
    _, ids, _ = det.detectMarkers(gray)
    return 0 if ids is None else len(ids)


def diagnose_board_mismatch(images: list[np.ndarray], board: BoardSpec) -> tuple[bool, str]:
    """Why `board` yields few ChArUco corners in `images`: (True, fix) for a wrong dictionary, legacy flag or size."""
    grays = [to_gray(im) for im in images[:3]]
    own = BoardDetector(board)
    dets = [own.detect(g) for g in grays]
    n_own = max(len(d.marker_ids) for d in dets)
    if n_own >= 2:
        flipped = replace(board, legacy=not board.legacy)
        n_flip = max(BoardDetector(flipped).detect(g).n_corners for g in grays)
        if n_flip > max(d.n_corners for d in dets):
            if flipped.legacy:
                return True, ("the images show the legacy ChArUco pattern (OpenCV < 4.6 / calib.io boards with an "
                              f"even row count) but the spec is not legacy; use --board {flipped.to_string()}")
            return True, ("the images show the current (non-legacy) ChArUco pattern but the spec says legacy; "
                          f"use --board {flipped.to_string()}")
        max_id = max((int(d.marker_ids.max()) for d in dets if d.marker_ids.size), default=-1)
        if max_id >= board.n_markers:
            return True, (f"markers with ids up to {max_id} are visible but a {board.squares_x}x{board.squares_y} "
                          f"board has ids 0..{board.n_markers - 1}; the squares count in the spec is wrong")
        return False, (f"{n_own} {board.dictionary} markers are visible but they do not form ChArUco corners of a "
                f"{board.squares_x}x{board.squares_y} board; check the squares count and the square/marker ratio")
    counts = {name: max(_count_markers(g, name) for g in grays) for name in DICTIONARIES if name != board.dictionary}
    best = max(counts.values(), default=0)
    if best >= 2:
        # Dictionaries nest (4X4_50 is a prefix of 4X4_100); name the smallest one that explains the markers.
        sizes = {n: cv2.aruco.getPredefinedDictionary(DICTIONARIES[n]).bytesList.shape[0] for n in counts}
        name = min((n for n, c in counts.items() if c == best), key=lambda n: (sizes[n], n))
        try:
            hint = f"use --board {replace(board, dictionary=name).to_string()}"
        except CalibrationError as exc:
            hint = str(exc)
        return True, (f"the images show markers of dictionary {name} ({best} in one image), not {board.dictionary}; "
                      f"{hint}")
    return False, (f"no ArUco markers of any dictionary were found: the board {board.to_string()} is not visible in "
                   "the images")
