"""Camera-to-robot extrinsics on the demo camera: board on the table, hand-eye, degenerate motion, reprojection
check."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration.camera import CameraModel
from calibration.check import check_reprojection
from calibration.errors import CalibrationError
from calibration.extrinsics import extrinsics_from_table, pose_error_mm
from calibration.handeye import check_motion, handeye_targets, run_hand_eye, select_diverse_poses, solve_hand_eye
from cell.board_views import (
    HAND_BOARD,
    TABLE_BOARD,
    SyntheticCamera,
    demo_camera,
    hand_board_mount,
    hand_poses,
    pose,
    render_board,
    table_board_pose,
)

CAMERA, X_WC_TRUE = demo_camera()
X_WM_TABLE = table_board_pose()
X_GM_TRUE = hand_board_mount()


class MockArm:
    """The simulated robot hand: misses each target by up to ~1 mm / 0.3 deg and reports where it really is."""

    def __init__(self, synth: SyntheticCamera, seed: int = 0) -> None:
        self.synth, self.rng, self.X_WG = synth, np.random.default_rng(seed), None

    def move_to(self, X_target: np.ndarray) -> np.ndarray:
        dR = Rotation.from_rotvec(self.rng.normal(0, np.deg2rad(0.15), 3)).as_matrix()
        self.X_WG = pose(X_target[:3, :3] @ dR, X_target[:3, 3] + self.rng.normal(0, 5e-4, 3))
        return self.X_WG

    def capture(self) -> np.ndarray:
        return render_board(self.synth, HAND_BOARD, self.X_WG @ X_GM_TRUE)


@pytest.fixture(scope="module")
def synth():
    return SyntheticCamera(CAMERA, X_WC_TRUE, seed=11)


@pytest.fixture(scope="module")
def table_frames(synth):
    return [(render_board(synth, TABLE_BOARD, X_WM_TABLE, table=True), i) for i in range(3)]


@pytest.fixture(scope="module")
def targets():
    return hand_poses(14, X_WC_TRUE, X_GM_TRUE, HAND_BOARD, seed=4)


@pytest.mark.slow
def test_table_board_gives_camera_pose_within_2mm_and_0_2deg(table_frames):
    res = extrinsics_from_table(table_frames, CAMERA, TABLE_BOARD, X_WM_TABLE)
    dt, dr = pose_error_mm(res.X_WC, X_WC_TRUE)
    assert dt < 2.0 and dr < 0.2, (dt, dr)
    assert len(res.residuals) == 3 and all(r.reproj_rms_px < 0.5 for r in res.residuals)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["park", "li"])
def test_hand_eye_gives_camera_pose_within_2mm_and_0_2deg(synth, targets, method):
    arm = MockArm(synth, seed=1)
    res = run_hand_eye(arm.move_to, arm.capture, targets, CAMERA, HAND_BOARD, method=method)
    dt, dr = pose_error_mm(res.X_WC, X_WC_TRUE)
    assert dt < 2.0 and dr < 0.2, (dt, dr)
    dt_m, dr_m = pose_error_mm(res.X_GM, X_GM_TRUE)
    assert dt_m < 2.0 and dr_m < 0.2, (dt_m, dr_m)
    # one residual per pose that saw the board; the rest are reported as skipped with a reason
    assert len(res.residuals) + len(res.skipped) == len(targets) and len(res.residuals) >= 10
    assert all(r.reproj_rms_px < 0.5 and r.translation_mm < 2.0 for r in res.residuals)
    assert all("corners" in why for _, why in res.skipped)


def test_closed_form_alone_also_recovers_the_pose_from_exact_pairs():
    X_WG = np.array(hand_poses(10, X_WC_TRUE, X_GM_TRUE, HAND_BOARD, seed=9))
    X_CM = np.linalg.inv(X_WC_TRUE) @ X_WG @ X_GM_TRUE
    for method in ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li"):
        X_WC, X_GM = solve_hand_eye(X_WG, X_CM, method)
        assert pose_error_mm(X_WC, X_WC_TRUE)[0] < 0.01 and pose_error_mm(X_GM, X_GM_TRUE)[1] < 0.001, method


def test_rotations_about_one_axis_are_degenerate():
    X0 = hand_poses(1, X_WC_TRUE, X_GM_TRUE, HAND_BOARD, seed=2)[0]
    spin = [X0 @ pose(Rotation.from_euler("z", a, degrees=True).as_matrix(), [0.01 * i, 0.0, 0.0])
            for i, a in enumerate(range(0, 60, 10))]
    X_CM = np.linalg.inv(X_WC_TRUE) @ np.array(spin) @ X_GM_TRUE
    with pytest.raises(CalibrationError, match=r"all relative rotations are about one axis \(\[0\.0, 0\.0, 1\.0\]"):
        solve_hand_eye(np.array(spin), X_CM)
    shifts = [pose(X0[:3, :3], X0[:3, 3] + [0.02 * i, 0.0, 0.0]) for i in range(6)]
    with pytest.raises(CalibrationError, match=r"rotates at most 0\.0 deg"):
        check_motion(np.array(shifts))


def test_pose_selection_keeps_rotation_diversity():
    cands = np.array(hand_poses(40, X_WC_TRUE, X_GM_TRUE, HAND_BOARD, seed=5))
    idx = select_diverse_poses(cands, 8)
    assert len(idx) == 8 and len(set(idx)) == 8
    rots = Rotation.from_matrix(cands[idx, :3, :3])
    pair = [np.rad2deg((rots[i].inv() * rots[j]).magnitude()) for i in range(8) for j in range(i)]
    rand = Rotation.from_matrix(cands[:8, :3, :3])
    pair_rand = [np.rad2deg((rand[i].inv() * rand[j]).magnitude()) for i in range(8) for j in range(i)]
    assert min(pair) > min(pair_rand)  # greedy selection spreads the poses better than taking the first 8
    check_motion(cands[idx])


def test_unknown_method_and_wrong_image_size_are_errors(synth, targets, table_frames):
    arm = MockArm(synth)
    with pytest.raises(CalibrationError, match="unknown hand-eye method 'best'; valid: tsai, park"):
        run_hand_eye(arm.move_to, arm.capture, targets, CAMERA, HAND_BOARD, method="best")
    vga = CameraModel.ideal(640, 480, 500.0)
    with pytest.raises(CalibrationError, match="1280x720 px but camera 'camera' is calibrated for 640x480"):
        extrinsics_from_table(table_frames, vga, TABLE_BOARD, X_WM_TABLE)


def test_reprojection_check_passes_the_truth_and_flags_perturbed_calibrations(table_frames):
    good = check_reprojection(table_frames, CAMERA, X_WC_TRUE, TABLE_BOARD, X_WM_TABLE)
    assert good.ok and good.rms_px < 0.3
    good.raise_if_bad()
    shifted = X_WC_TRUE @ pose(np.eye(3), [0.003, 0.0, 0.0])
    tilted = X_WC_TRUE @ pose(Rotation.from_euler("y", 0.3, degrees=True).as_matrix(), [0.0, 0.0, 0.0])
    K = CAMERA.K.copy()
    K[0, 0] *= 1.01
    zoomed = CameraModel(K, CAMERA.dist, CAMERA.width, CAMERA.height, CAMERA.frame_id)
    for cam, X_WC in ((CAMERA, shifted), (CAMERA, tilted), (zoomed, X_WC_TRUE)):
        bad = check_reprojection(table_frames, cam, X_WC, TABLE_BOARD, X_WM_TABLE)
        assert not bad.ok and bad.rms_px > 5 * good.rms_px
        with pytest.raises(CalibrationError, match="calibration check failed: .* recalibrate"):
            bad.raise_if_bad()


@pytest.mark.slow
def test_target_generator_gives_diverse_poses_that_keep_the_board_in_view(synth):
    X0 = hand_poses(1, X_WC_TRUE, X_GM_TRUE, HAND_BOARD, seed=3, max_tilt_deg=10.0)[0]
    pivot_G = X_GM_TRUE[:3, :3] @ [HAND_BOARD.size_m[0] / 2, HAND_BOARD.size_m[1] / 2, 0] + X_GM_TRUE[:3, 3]
    targets = handeye_targets(X0, 10, max_tilt_deg=25.0, pivot_G=pivot_G, seed=1)
    assert len(targets) == 10
    check_motion(np.array(targets))
    for X in targets:
        assert pose_error_mm(X, X0)[1] <= 25.0 + 1e-6
        assert np.linalg.norm((X @ X_GM_TRUE)[:3, 3] - (X0 @ X_GM_TRUE)[:3, 3]) < 0.2
    arm = MockArm(synth, seed=2)
    res = run_hand_eye(arm.move_to, arm.capture, targets, CAMERA, HAND_BOARD)
    assert len(res.skipped) <= 1 and pose_error_mm(res.X_WC, X_WC_TRUE)[0] < 2.0


def test_pose_error_mm_units():
    """Hand-derived: 10 mm apart along y and 90 deg about z."""
    X_b = np.eye(4)
    X_b[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    X_b[1, 3] = 0.010
    dt, dr = pose_error_mm(np.eye(4), X_b)
    assert dt == pytest.approx(10.0) and dr == pytest.approx(90.0)
