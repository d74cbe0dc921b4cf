"""Benchmark of calibration/: errors against synthetic ground truth and the time each step takes.

Run: .venv/bin/python benchmarks/bench_calibration.py [--seeds 3]
Images come from perception.synthetic (blur 0.7 px, noise 3 DN). Cameras: a VGA camera with k1 = -0.12, k2 = 0.08
and an off-centre principal point, and the demo camera of cell/assets/demo_cell.yaml perception.synthetic
(1280x720, f = 1000 px).
Extrinsics use the demo camera; the calibrated intrinsics (not the truth) feed the table and hand-eye steps.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.camera import CameraModel  # noqa: E402
from calibration.check import check_reprojection  # noqa: E402
from calibration.detect import BoardDetector, board_pose  # noqa: E402
from calibration.extrinsics import extrinsics_from_table, pose_error_mm  # noqa: E402
from calibration.handeye import METHODS, hand_eye_from_detections  # noqa: E402
from calibration.intrinsics import calibrate_intrinsics  # noqa: E402
from cell.board_views import (  # noqa: E402
    HAND_BOARD, TABLE_BOARD, SyntheticCamera, demo_camera, hand_board_mount, hand_poses, intrinsic_frames,
    parse_board, pose, render_board, table_board_pose,
)

VGA = CameraModel(K=np.array([[610.0, 0.0, 322.0], [0.0, 608.0, 236.0], [0.0, 0.0, 1.0]]),
                  dist=np.array([-0.12, 0.08, 0.0, 0.0, 0.0]), width=640, height=480, frame_id="vga")
VGA_BOARD = parse_board("charuco:7x5:0.04:0.03:DICT_4X4_50")


def med(xs) -> float:
    return float(statistics.median(xs))


def row(*cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def bench_intrinsics(seeds: list[int], views: tuple[int, int] = (24, 30)) -> dict:
    """Intrinsics errors and timings for both cameras; returns the demo camera's calibrated models per seed."""
    print("\n### Intrinsics (calibrateCamera, CALIB_FIX_K3)\n")
    print(row("camera", "views", "RMS px", "fx err %", "fy err %", "cx err px", "cy err px", "detect+checks ms/frame",
              "calibrateCamera ms"))
    print(row(*["---"] * 9))
    calibrated = {}
    demo, _ = demo_camera()
    for name, truth, board, n in (("VGA k1=-0.12", VGA, VGA_BOARD, views[0]),
                                  ("demo 1280x720", demo, TABLE_BOARD, views[1])):
        rms, fx, fy, cx, cy, det, cal = [], [], [], [], [], [], []
        for s in seeds:
            frames = intrinsic_frames(truth, board, n, seed=s)
            r = calibrate_intrinsics(frames, board, frame_id=truth.frame_id)
            K = r.camera.K
            rms.append(r.rms_px)
            fx.append(100 * abs(K[0, 0] / truth.K[0, 0] - 1))
            fy.append(100 * abs(K[1, 1] / truth.K[1, 1] - 1))
            cx.append(abs(K[0, 2] - truth.K[0, 2]))
            cy.append(abs(K[1, 2] - truth.K[1, 2]))
            det.append(1000 * r.timings_s["detect"] / len(r.views))
            cal.append(1000 * r.timings_s["calibrate"])
            if truth is demo:
                calibrated[s] = r.camera
        print(row(name, n, f"{med(rms):.3f}", f"{med(fx):.3f} (max {max(fx):.3f})",
                  f"{med(fy):.3f} (max {max(fy):.3f})",
                  f"{med(cx):.2f} (max {max(cx):.2f})", f"{med(cy):.2f} (max {max(cy):.2f})", f"{med(det):.1f}",
                  f"{med(cal):.0f}"))
    return calibrated


def bench_table(seeds: list[int], calibrated: dict) -> None:
    """Board-on-table extrinsics with the calibrated intrinsics."""
    truth, X_WC = demo_camera()
    X_WM = table_board_pose()
    print("\n### Extrinsics, board on the table (3 frames, one PnP over all corners)\n")
    print(row("seed", "X_WC err mm", "X_WC err deg", "RMS px", "time ms (3 frames)"))
    print(row(*["---"] * 5))
    for s in seeds:
        synth = SyntheticCamera(truth, X_WC, seed=100 + s)
        frames = [(render_board(synth, TABLE_BOARD, X_WM, table=True), i) for i in range(3)]
        r = extrinsics_from_table(frames, calibrated[s], TABLE_BOARD, X_WM)
        dt, dr = pose_error_mm(r.X_WC, X_WC)
        print(row(s, f"{dt:.2f}", f"{dr:.3f}", f"{r.rms_px:.3f}", f"{1000 * r.timings_s['total']:.0f}"))


def bench_handeye(seeds: list[int], calibrated: dict, n_poses: int = 14) -> None:
    """Eye-to-hand per OpenCV method, closed form and with the joint reprojection refinement."""
    truth, X_WC = demo_camera()
    X_GM = hand_board_mount()
    errs = {(m, ref): [] for m in METHODS for ref in (False, True)}
    times = {(m, ref): [] for m in METHODS for ref in (False, True)}
    t_detect = []
    for s in seeds:
        cam = calibrated[s]
        synth = SyntheticCamera(truth, X_WC, seed=200 + s)
        rng = np.random.default_rng(s)
        detector = BoardDetector(HAND_BOARD, cam)
        X_WG, dets = [], []
        for X in hand_poses(n_poses, X_WC, X_GM, HAND_BOARD, seed=s):
            # the robot misses the target a little and reports (FK) where it really is
            X_real = pose(X[:3, :3] @ Rotation.from_rotvec(rng.normal(0, np.deg2rad(0.15), 3)).as_matrix(),
                          X[:3, 3] + rng.normal(0, 5e-4, 3))
            img = render_board(synth, HAND_BOARD, X_real @ X_GM)
            t0 = time.perf_counter()
            d = detector.detect(img)
            if d.n_corners >= 6:
                board_pose(d, cam)
                X_WG.append(X_real)
                dets.append(d)
            t_detect.append(time.perf_counter() - t0)
        for m in METHODS:
            for ref in (False, True):
                r = hand_eye_from_detections(np.array(X_WG), dets, cam, m, refine=ref)
                errs[(m, ref)].append(pose_error_mm(r.X_WC, X_WC))
                times[(m, ref)].append(r.timings_s["solve"] + r.timings_s["refine"])
    print(f"\n### Extrinsics, hand-eye (eye-to-hand, {n_poses} target poses, board {HAND_BOARD.to_string()})\n")
    print(f"detect + PnP per pose: {1000 * med(t_detect):.1f} ms\n")
    print(row("method", "refine", "X_WC err mm (median / max)", "X_WC err deg (median / max)", "solve ms"))
    print(row(*["---"] * 5))
    for (m, ref), e in errs.items():
        dt, dr = [x[0] for x in e], [x[1] for x in e]
        print(row(m, "yes" if ref else "no", f"{med(dt):.2f} / {max(dt):.2f}", f"{med(dr):.3f} / {max(dr):.3f}",
                  f"{1000 * med(times[(m, ref)]):.1f}"))


def bench_check(calibrated: dict) -> None:
    """Reprojection check RMS for the true calibration and perturbed ones."""
    truth, X_WC = demo_camera()
    X_WM = table_board_pose()
    synth = SyntheticCamera(truth, X_WC, seed=300)
    frames = [(render_board(synth, TABLE_BOARD, X_WM, table=True), i) for i in range(2)]
    K = truth.K.copy()
    K[0, 0] *= 1.01
    cases = [
        ("truth", truth, X_WC),
        ("calibrated (seed 0)", calibrated[min(calibrated)], X_WC),
        ("X_WC shifted 1 mm", truth, X_WC @ pose(np.eye(3), [0.001, 0, 0])),
        ("X_WC shifted 3 mm", truth, X_WC @ pose(np.eye(3), [0.003, 0, 0])),
        ("X_WC rotated 0.1 deg", truth,
         X_WC @ pose(Rotation.from_euler("y", 0.1, degrees=True).as_matrix(), [0, 0, 0])),
        ("X_WC rotated 0.3 deg", truth,
         X_WC @ pose(Rotation.from_euler("y", 0.3, degrees=True).as_matrix(), [0, 0, 0])),
        ("fx +1 %", CameraModel(K, truth.dist, truth.width, truth.height, truth.frame_id), X_WC),
    ]
    print("\n### Reprojection check (board on the table, limit 1.0 px)\n")
    print(row("calibration", "RMS px", "max px", "flagged", "time ms (2 frames)"))
    print(row(*["---"] * 5))
    for name, cam, X in cases:
        t0 = time.perf_counter()
        c = check_reprojection(frames, cam, X, TABLE_BOARD, X_WM)
        dt = time.perf_counter() - t0
        print(row(name, f"{c.rms_px:.2f}", f"{c.max_px:.2f}", "yes" if not c.ok else "no", f"{1000 * dt:.0f}"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="10 and 12 intrinsics views, 6 hand-eye poses")
    args = ap.parse_args()
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    calibrated = bench_intrinsics(seeds, (10, 12) if args.quick else (24, 30))
    bench_table(seeds, calibrated)
    bench_handeye(seeds, calibrated, 6 if args.quick else 14)
    bench_check(calibrated)
    print(f"\ntotal {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
