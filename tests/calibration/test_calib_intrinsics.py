"""Intrinsics from synthetic ChArUco views: accuracy, per-view reports, rejected views and mismatched board specs."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.board import BoardSpec, parse_board
from calibration.camera import CameraModel, load_camera_yaml, save_camera_yaml
from calibration.errors import CalibrationError
from calibration.intrinsics import ViewQuality, calibrate_intrinsics
from cell.board_views import intrinsic_frames

# a VGA camera with visible barrel distortion and an off-centre principal point
TRUE = CameraModel(K=np.array([[610.0, 0.0, 322.0], [0.0, 608.0, 236.0], [0.0, 0.0, 1.0]]),
                   dist=np.array([-0.12, 0.08, 0.0, 0.0, 0.0]), width=640, height=480, frame_id="cam0")
BOARD = parse_board("charuco:7x5:0.04:0.03:DICT_4X4_50")


@pytest.fixture(scope="module")
def frames():
    return intrinsic_frames(TRUE, BOARD, 24, seed=1)


@pytest.fixture(scope="module")
def result(frames):
    return calibrate_intrinsics(frames, BOARD, frame_id="cam0")


@pytest.mark.slow
def test_recovers_focal_lengths_and_principal_point(result):
    K = result.camera.K
    assert abs(K[0, 0] / TRUE.K[0, 0] - 1) < 0.005 and abs(K[1, 1] / TRUE.K[1, 1] - 1) < 0.005
    assert np.hypot(K[0, 2] - TRUE.K[0, 2], K[1, 2] - TRUE.K[1, 2]) < 2.0
    assert result.camera.dist[4] == 0.0  # CALIB_FIX_K3 by default
    assert abs(result.camera.dist[0] - TRUE.dist[0]) < 0.02


def test_reports_rms_and_per_view_errors(result):
    assert 0.0 < result.rms_px < 0.3
    used = result.used
    assert len(used) >= 20 and all(v.error_px is not None and v.error_px < 0.5 for v in used)
    assert len(result.X_CM) == len(used) and result.coverage > 0.8
    # the RMS is the corner-weighted mean of the per-view errors
    n = np.array([v.n_corners for v in used])
    e = np.array([v.error_px for v in used])
    assert result.rms_px == pytest.approx(np.sqrt(np.sum(n * e**2) / n.sum()), rel=1e-3)


def test_calibrated_file_loads_for_its_resolution_only(result, tmp_path):
    path = save_camera_yaml(tmp_path / "camera.yaml", result.camera)
    assert load_camera_yaml(path, expected_size=(640, 480)).is_close(result.camera)
    with pytest.raises(CalibrationError, match="640x480 px images but the images are 1280x720"):
        load_camera_yaml(path, expected_size=(1280, 720))


def test_blurred_empty_and_duplicate_views_are_rejected_with_reasons(frames):
    blurred = intrinsic_frames(TRUE, BOARD, 3, seed=7, blur_px=2.2)
    blank = [(np.full((480, 640), 40, np.uint8), "blank")]
    dup = [(frames[0][0].copy(), "dup")]
    feed = frames[:12] + [(im, f"blur{i}") for i, (im, _) in enumerate(blurred)] + blank + dup
    res = calibrate_intrinsics(feed, BOARD)
    why = {v.stamp: " ".join(v.reasons) for v in res.rejected}
    assert "0 ChArUco corners < 10" in why["blank"]
    assert "duplicate of view 0" in why["dup"]
    blur_reasons = [why.get(f"blur{i}", "") for i in range(3)]
    assert all(("blurred" in r) or ("corners <" in r) for r in blur_reasons), blur_reasons
    assert any("blurred" in r for r in blur_reasons)
    assert len(res.used) == 12


def test_too_few_usable_views_is_an_error_listing_the_rejections(frames):
    with pytest.raises(CalibrationError,
                       match=r"only 3 usable views of 5 frames; need at least 8. Rejections: 2x too few corners"):
        calibrate_intrinsics(frames[:3] + [(np.zeros((480, 640), np.uint8), i) for i in range(2)], BOARD)


def test_mixed_resolutions_are_refused(frames):
    with pytest.raises(CalibrationError, match="is 320x240 px but earlier frames are 640x480"):
        calibrate_intrinsics(frames[:2] + [(np.zeros((240, 320), np.uint8), "small")], BOARD)


def test_wrong_dictionary_is_named():
    printed = parse_board("charuco:7x5:0.04:0.03:DICT_5X5_100")
    feed = intrinsic_frames(TRUE, BOARD, 3, seed=2, render_board_spec=printed)
    with pytest.raises(CalibrationError, match=r"markers of dictionary DICT_5X5_50 .* not DICT_4X4_50.*"
                                               r"--board charuco:7x5:0.04:0.03:DICT_5X5_50"):
        calibrate_intrinsics(feed, BOARD)


@pytest.mark.parametrize("printed_legacy", [True, False])
def test_legacy_pattern_mismatch_is_named(printed_legacy):
    # only boards with an even row count differ between the legacy and the current pattern
    spec = BoardSpec(7, 6, 0.035, 0.026, "DICT_4X4_50", legacy=not printed_legacy)
    printed = BoardSpec(7, 6, 0.035, 0.026, "DICT_4X4_50", legacy=printed_legacy)
    feed = intrinsic_frames(TRUE, spec, 3, seed=3, render_board_spec=printed)
    expected = r"legacy ChArUco pattern.*use --board \S+:legacy$" if printed_legacy else "non-legacy.*spec says legacy"
    with pytest.raises(CalibrationError, match=expected):
        calibrate_intrinsics(feed, spec)


def test_coverage_requirement_rejects_views_bunched_in_one_spot():
    from cell.board_views import SyntheticCamera, pose, render_board
    from scipy.spatial.transform import Rotation

    synth = SyntheticCamera(TRUE, np.eye(4), seed=5)
    feed = []
    for i in range(10):  # small board far away, always near the image centre
        R = Rotation.from_euler("xy", [15 * np.sin(i), 15 * np.cos(i)], degrees=True).as_matrix()
        feed.append((render_board(synth, BOARD, pose(R, [-0.14, -0.1, 1.0 + 0.03 * i])), i))
    with pytest.raises(CalibrationError, match=r"cover only \d+% of the image"):
        calibrate_intrinsics(feed, BOARD, quality=ViewQuality(min_area_frac=0.0, min_motion_px=0.0))
