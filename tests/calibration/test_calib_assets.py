"""The demo cell's shipped calibration files load and match the demo cell's simulated camera."""

from __future__ import annotations

import numpy as np

from calibration.camera import load_camera_yaml
from calibration.extrinsics import pose_error_mm
from calibration.files import load_extrinsics
from cell.board_views import DEMO_CELL, demo_camera

CALIB = DEMO_CELL.parent / "calibration"


def test_shipped_camera_file_matches_the_demo_camera():
    truth, _ = demo_camera()
    cam = load_camera_yaml(CALIB / "camera.yaml", expected_size=(truth.width, truth.height))
    assert cam.frame_id == truth.frame_id
    assert np.all(np.abs(np.diag(cam.K)[:2] / np.diag(truth.K)[:2] - 1) < 0.005)
    assert np.hypot(*(cam.K[:2, 2] - truth.K[:2, 2])) < 2.0


def test_shipped_extrinsics_match_the_demo_camera_pose():
    _, X_WC = demo_camera()
    ext = load_extrinsics(CALIB / "extrinsics.yaml")
    dt, dr = pose_error_mm(ext.X_WC, X_WC)
    assert dt < 2.0 and dr < 0.2 and ext.camera_frame == "demo_camera" and ext.parent_frame == "WAIST"
