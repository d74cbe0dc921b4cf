"""Synthetic ChArUco views of the demo camera for the calibration files, benchmarks and tests (perception.synthetic)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec, parse_board
from calibration.camera import CameraModel
from perception.synthetic import Scene, SyntheticCamera, TexturedQuad

DEMO_CELL = Path(__file__).resolve().parent / "assets" / "demo_cell.yaml"
# 5x5 dictionary: the demo parts carry DICT_4X4_50 markers, so a board left in view cannot be mistaken for a part.
TABLE_BOARD = parse_board("charuco:9x7:0.04:0.03:DICT_5X5_100")
HAND_BOARD = parse_board("charuco:5x4:0.03:0.022:DICT_5X5_100")

PX_PER_SQUARE = 100
MARGIN_SQUARES = 0.5


def pose(R: np.ndarray, t) -> np.ndarray:
    """4x4 pose from a rotation matrix and a translation (metres)."""
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, np.asarray(t, float)
    return X


def board_quad(board: BoardSpec, X_WM: np.ndarray) -> TexturedQuad:
    """The board texture as a world quad for a board frame M at X_WM."""
    tex = board.texture(PX_PER_SQUARE, MARGIN_SQUARES)
    margin_m = round(MARGIN_SQUARES * PX_PER_SQUARE) / PX_PER_SQUARE * board.square_m
    c_M = board.outline_M(margin_m)
    return TexturedQuad(texture=tex, corners_W=c_M @ X_WM[:3, :3].T + X_WM[:3, 3], name="board")


def render_board(synth: SyntheticCamera, board: BoardSpec, X_WM: np.ndarray, stamp_ns: int = 0,
                 table: bool = False) -> np.ndarray:
    """Image of the board at X_WM seen by `synth` (no table by default, so only the board is in view)."""
    scene = Scene(items=[board_quad(board, X_WM)], table=None) if not table else Scene(items=[board_quad(board, X_WM)])
    return synth.render(scene, stamp_ns).image


def intrinsic_view_poses(camera: CameraModel, board: BoardSpec, n: int, seed: int = 0,
                         dist_m: tuple[float, float] = (0.35, 0.75), max_tilt_deg: float = 45.0) -> list[np.ndarray]:
    """Board poses X_CM facing the camera, tilted up to max_tilt_deg, with centres spread over the whole image."""
    rng = np.random.default_rng(seed)
    w, h = board.size_m
    c_M = np.array([w / 2, h / 2, 0.0])
    K_inv = np.linalg.inv(camera.K)
    poses = []
    for i in range(n):
        d = rng.uniform(*dist_m)
        # aim the board centre at a pixel on a jittered grid so the corners reach every part of the image
        gx, gy = (i % 4 + rng.uniform(0.1, 0.9)) / 4, ((i // 4) % 3 + rng.uniform(0.1, 0.9)) / 3
        ray = K_inv @ np.array([(0.15 + 0.7 * gx) * camera.width, (0.15 + 0.7 * gy) * camera.height, 1.0])
        p_C = ray / ray[2] * d
        axis = rng.normal(size=3)
        axis[2] = 0.0
        tilt = np.deg2rad(rng.uniform(15.0, max_tilt_deg))
        R = (Rotation.from_rotvec(tilt * axis / np.linalg.norm(axis))
             * Rotation.from_euler("z", rng.uniform(-30, 30), degrees=True)).as_matrix()
        poses.append(pose(R, p_C - R @ c_M))
    return poses


def intrinsic_frames(camera: CameraModel, board: BoardSpec, n: int, seed: int = 0, blur_px: float = 0.7,
                     noise_dn: float = 3.0, render_board_spec: BoardSpec | None = None) -> list[tuple[np.ndarray, int]]:
    """(image, stamp_ns) frames of a board in `n` poses; `render_board_spec` prints a different board than `board`."""
    synth = SyntheticCamera(camera, np.eye(4), blur_px=blur_px, noise_dn=noise_dn, seed=seed)
    printed = render_board_spec or board
    return [(render_board(synth, printed, X_CM, stamp_ns=i * 100_000_000), i * 100_000_000)
            for i, X_CM in enumerate(intrinsic_view_poses(camera, board, n, seed))]


def look_at(eye_W, target_W, up_W=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera pose X_WC at eye_W looking at target_W (z forward, y down in the image)."""
    eye, target = np.asarray(eye_W, float), np.asarray(target_W, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_W, float))
    x /= np.linalg.norm(x)
    return pose(np.column_stack([x, np.cross(z, x), z]), eye)


def hand_poses(n: int, X_WC: np.ndarray, X_GM: np.ndarray, board: BoardSpec, seed: int = 0,
               max_tilt_deg: float = 35.0) -> list[np.ndarray]:
    """Hand poses X_WG in front of the robot (x 0.3-0.5, y -0.2-0.2, z -0.1-0.15) with the board facing the camera."""
    rng = np.random.default_rng(seed)
    c_M = np.array([board.size_m[0] / 2, board.size_m[1] / 2, 0.0])
    out = []
    while len(out) < n:
        p = np.array([rng.uniform(0.3, 0.5), rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.15)])
        # board facing the camera: its z (into the board) along the camera's view ray, then a random tilt
        R_facing = look_at(X_WC[:3, 3], p)[:3, :3]
        axis = rng.normal(size=3)
        tilt = np.deg2rad(rng.uniform(10.0, max_tilt_deg))
        R_WM = R_facing @ Rotation.from_rotvec(tilt * axis / np.linalg.norm(axis)).as_matrix()
        X_WM = pose(R_WM, p - R_WM @ c_M)
        out.append(X_WM @ np.linalg.inv(X_GM))
    return out



def demo_camera() -> tuple[CameraModel, np.ndarray]:
    """The demo camera model and its true X_WC: perception.synthetic of the demo cell file."""
    from cell.build import Cell
    from cell.vision import synthetic_truth

    return synthetic_truth(Cell.load(DEMO_CELL))


def table_board_pose(board: BoardSpec = TABLE_BOARD, centre_xy=(0.45, 0.0), table_z_m: float = -0.15) -> np.ndarray:
    """X_WM of a board lying face up on the table, centred at centre_xy, its x along W's -y (reads from the robot)."""
    R_WM = np.column_stack([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # z_M into the table
    w, h = board.size_m
    c_M = np.array([w / 2, h / 2, 0.0])
    return pose(R_WM, np.array([centre_xy[0], centre_xy[1], table_z_m + 1e-4]) - R_WM @ c_M)


def hand_board_mount() -> np.ndarray:
    """X_GM of the hand board: 5 cm ahead of the TCP along z_G, board centre on the axis, board facing -z_G."""
    w, h = HAND_BOARD.size_m
    R_GM = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    return pose(R_GM, np.array([0.0, 0.0, 0.05]) - R_GM @ np.array([w / 2, h / 2, 0.0]))
