"""Cell-side calibration: intrinsics to a camera file, X_WC (board on the table or hand-eye) to the extrinsics file.

Frames: W robot base, C camera, M calibration's board frame (outer top-left chessboard corner, z into the board),
G the hand TCP. Lengths in metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.board import BoardSpec, parse_board
from calibration.camera import CameraModel, save_camera_yaml
from calibration.check import check_reprojection
from calibration.errors import CalibrationError
from calibration.extrinsics import ExtrinsicsResult, extrinsics_from_table
from calibration.files import Extrinsics, save_extrinsics
from calibration.handeye import handeye_targets
from calibration.intrinsics import IntrinsicsResult, calibrate_intrinsics
from cell.build import Cell
from cell.errors import CellError
from cell.teachfile import write_keeping_backup
from cell.vision import cell_camera, perception_config
from perception.sources import FrameSource

HANDEYE_NEEDS_ROBOT = "hand-eye needs a connected robot: start `cell bridge`"


def board_spec(spec: str, what: str = "--board") -> BoardSpec:
    """Parse a ChArUco board string; errors name where it came from."""
    try:
        return parse_board(spec)
    except CalibrationError as exc:
        raise CellError(f"{what}: {exc}") from exc


def _pairs(source: FrameSource, max_frames: int):
    """(image, stamp_ns) of up to max_frames frames: the input calibration's functions take."""
    with source:
        for i, frame in enumerate(source.frames()):
            if i >= max_frames:
                return
            yield frame.image, frame.stamp_ns


def intrinsics(source: FrameSource, board: BoardSpec, out: str | Path, frame_id: str = "camera",
               max_frames: int = 400) -> tuple[IntrinsicsResult, Path]:
    """Calibrate K and distortion from ChArUco views of `source` and write the ROS camera_info YAML `out`."""
    res = calibrate_intrinsics(_pairs(source, max_frames), board, frame_id=frame_id)
    return res, save_camera_yaml(out, res.camera)


def extrinsics_path(cell: Cell) -> Path:
    """The cell's extrinsics file: perception.extrinsics_file, else calibration/extrinsics.yaml beside the cell."""
    pc = perception_config(cell)
    return Path(pc.extrinsics_file or cell.path.parent / "calibration" / "extrinsics.yaml")


def table_board(cell: Cell, board: str | None = None, X_WM: np.ndarray | None = None) -> tuple[BoardSpec, np.ndarray]:
    """The table board and its pose X_WM: from the arguments, else perception.table_board in the cell file."""
    tb = perception_config(cell).table_board
    if (board is None or X_WM is None) and tb is None:
        raise CellError(f"{cell.path}: give --board and --board-pose, or perception.table_board {{board, pose}}")
    spec = board_spec(board, "--board") if board is not None else board_spec(tb.board, "perception.table_board.board")
    return spec, (np.asarray(X_WM, float) if X_WM is not None else tb.pose.matrix())


def extrinsics_table(cell: Cell, source: FrameSource, board: BoardSpec, X_WM: np.ndarray,
                     max_frames: int = 20) -> tuple[ExtrinsicsResult, CameraModel]:
    """X_WC from views of a board lying at X_WM; refuses when the result does not reproject within 1 px."""
    camera = cell_camera(cell)
    frames = list(_pairs(source, max_frames))
    res = extrinsics_from_table(frames, camera, board, X_WM)
    check_reprojection(frames, camera, res.X_WC, board, X_WM).raise_if_bad()
    return res, camera


def hand_board(cell: Cell, board: str | None = None):
    """(board spec, perception.hand_board, pivot_G): the board on the hand and its centre in G (m) to tilt about."""
    hb = perception_config(cell).hand_board
    if hb is None:
        raise CellError(f"{cell.path}: hand-eye needs perception.hand_board {{board, arm, mount, nominal_hand_pose}}")
    spec = board_spec(board or hb.board, "--board" if board else "perception.hand_board.board")
    pivot = None
    if hb.mount is not None:  # tilt about the board centre so it stays in view
        w, h = spec.size_m
        X_GM = hb.mount.matrix()
        pivot = X_GM[:3, :3] @ np.array([w / 2, h / 2, 0.0]) + X_GM[:3, 3]
    return spec, hb, pivot


def hand_targets(cell: Cell, board: str | None = None) -> list[np.ndarray]:
    """Hand-eye targets X_WG: tilts and shifts around perception.hand_board.nominal_hand_pose about the board centre."""
    _, hb, pivot = hand_board(cell, board)
    return handeye_targets(hb.nominal_hand_pose.matrix(), hb.n_poses, hb.max_tilt_deg, hb.max_shift_m, pivot)


def write_extrinsics(cell: Cell, res: ExtrinsicsResult, camera: CameraModel) -> tuple[Path, Path | None]:
    """Write X_WC to the cell's extrinsics file atomically; an existing file is kept as `<name>.bak`."""
    path = extrinsics_path(cell)
    ext = Extrinsics(res.X_WC, camera_frame=camera.frame_id, method=res.method, residuals=res.summary())
    backup = write_keeping_backup(path, lambda p: save_extrinsics(p, ext))
    return path, backup
