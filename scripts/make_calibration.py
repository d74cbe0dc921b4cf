"""Make the demo cell's calibration files by calibrating the demo camera on synthetic ChArUco images.

Writes cell/assets/calibration/camera.yaml (ROS camera_info) and extrinsics.yaml (X_WC, board-on-table method).
The demo camera (true model and pose) is the demo cell's perception.synthetic (cell/assets/demo_cell.yaml).
Run: .venv/bin/python scripts/make_calibration.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from calibration.camera import save_camera_yaml  # noqa: E402
from calibration.check import check_reprojection  # noqa: E402
from calibration.extrinsics import extrinsics_from_table, pose_error_mm  # noqa: E402
from calibration.files import Extrinsics, save_extrinsics  # noqa: E402
from calibration.intrinsics import calibrate_intrinsics  # noqa: E402
from cell.board_views import (  # noqa: E402
    TABLE_BOARD,
    SyntheticCamera,
    demo_camera,
    intrinsic_frames,
    render_board,
    table_board_pose,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "cell" / "assets" / "calibration")
    ap.add_argument("--views", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    truth, X_WC_true = demo_camera()
    intr = calibrate_intrinsics(intrinsic_frames(truth, TABLE_BOARD, args.views, seed=args.seed), TABLE_BOARD,
                                frame_id=truth.frame_id)
    cam = intr.camera
    print(f"intrinsics: {len(intr.used)} views, RMS {intr.rms_px:.3f} px, "
          f"fx {cam.K[0, 0]:.2f} fy {cam.K[1, 1]:.2f} cx {cam.K[0, 2]:.2f} cy {cam.K[1, 2]:.2f} "
          f"(truth {truth.K[0, 0]:.1f} {truth.K[1, 1]:.1f} {truth.K[0, 2]:.1f} {truth.K[1, 2]:.1f})")

    synth = SyntheticCamera(truth, X_WC_true, seed=args.seed + 1)
    X_WM = table_board_pose()
    frames = [(render_board(synth, TABLE_BOARD, X_WM, table=True), i) for i in range(3)]
    ext = extrinsics_from_table(frames, cam, TABLE_BOARD, X_WM)
    dt, dr = pose_error_mm(ext.X_WC, X_WC_true)
    print(f"extrinsics (table board): RMS {ext.rms_px:.3f} px, X_WC error {dt:.2f} mm / {dr:.3f} deg vs truth")
    check_reprojection(frames, cam, ext.X_WC, TABLE_BOARD, X_WM).raise_if_bad()

    cam_path = save_camera_yaml(args.out / "camera.yaml", cam)
    ext_path = save_extrinsics(args.out / "extrinsics.yaml",
                               Extrinsics(ext.X_WC, camera_frame=cam.frame_id, method="table", residuals=ext.summary()))
    print(f"wrote {cam_path} and {ext_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
