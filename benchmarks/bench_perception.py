"""Benchmark perception on synthetic data with ground truth: time per frame, pose errors, teach error, data size.

Cameras at 640x480 (f 500 px) and 1280x720 (f 1000 px), 0.6 and 0.9 m from the table centre, looking down 34 deg
from vertical like the demo camera. Random upright block and peg poses on the table; per frame: detect (edge
refinement) + joint PnP + table snap. Run: .venv/bin/python benchmarks/bench_perception.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import make_test_data as mtd  # noqa: E402
import trimesh  # noqa: E402

from calibration.camera import CameraModel  # noqa: E402
from perception.markers import DetectorConfig, MarkerDetector  # noqa: E402
from perception.parts import PartPoseEstimator, fuse_poses, pose_from_xyz_rpy, snap_to_table  # noqa: E402
from perception.sources import McapSource  # noqa: E402
from perception.synthetic import Scene, SyntheticCamera, Table, body_with_markers  # noqa: E402
from perception.teach import teach_relative_pose  # noqa: E402

N_SCENES, N_FRAMES = 5, 20


def look_at(eye, target):
    z = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = np.column_stack([x, np.cross(z, x), z]), eye
    return X


def err(X, X_true):
    c = (np.trace(X[:3, :3].T @ X_true[:3, :3]) - 1) / 2
    return np.linalg.norm(X[:3, 3] - X_true[:3, 3]) * 1000, np.degrees(np.arccos(np.clip(c, -1, 1)))


def run(w, h, f, dist_m, demo, rng):
    cam = CameraModel.ideal(w, h, f)
    target = np.array([0.45, 0.0, mtd.TABLE_Z])
    X_WC = look_at(target + dist_m * np.array([-0.5547, 0.0, 0.8321]), target)
    camera, _, layouts, dictionary, quiet, meshes = demo
    det, est = MarkerDetector(DetectorConfig()), PartPoseEstimator(list(layouts.values()), cam)
    X_WT = np.eye(4)
    X_WT[2, 3] = mtd.TABLE_Z
    placements = {n: trimesh.poses.compute_stable_poses(m)[0] for n, m in meshes.items()}
    times, single, fused, missed = [], [], [], 0
    for k in range(N_SCENES):
        truth = {"block": pose_from_xyz_rpy([rng.uniform(0.3, 0.5), rng.uniform(-0.3, -0.15), mtd.TABLE_Z],
                                            [0, 0, rng.uniform(-0.8, 0.8)]),
                 "peg": pose_from_xyz_rpy([rng.uniform(0.3, 0.5), rng.uniform(0.15, 0.3), mtd.TABLE_Z],
                                          [0, 0, rng.uniform(-0.8, 0.8)])}
        scene = Scene(items=[body_with_markers(n, meshes[n], X, layouts[n], dictionary, quiet)
                             for n, X in truth.items()], table=Table(z_m=mtd.TABLE_Z))
        sim = SyntheticCamera(cam, X_WC, seed=k)
        per = {n: [] for n in truth}
        for i in range(N_FRAMES):
            img = sim.render(scene).image
            t0 = time.perf_counter()
            poses = est.estimate(det.detect(img))
            snapped = {n: snap_to_table(p, cam, X_WC, X_WT, placements[n]) for n, p in poses.items()}
            times.append(time.perf_counter() - t0)
            for n, tp in snapped.items():
                if tp.found:
                    per[n].append(tp.X_WP)
                    single.append(err(tp.X_WP, truth[n]))
                else:
                    missed += 1
        for n, Xs in per.items():
            if Xs:
                fused.append(err(fuse_poses(np.array(Xs)).X, truth[n]))
    s, fu = np.array(single), np.array(fused)
    return times, s, fu, missed


def main() -> None:
    demo = mtd.load_demo()
    rng = np.random.default_rng(0)
    print(f"{N_SCENES} scenes x {N_FRAMES} frames x 2 parts per row; errors of table-snapped poses vs truth")
    print("| camera | dist | time/frame median (p95) | single t med/p95 | single rot med/p95 | 20-frame fused t "
          "med/max | fused rot med/max | not found |")
    print("|---|---|---|---|---|---|---|---|")
    for w, h, f in ((640, 480, 500.0), (1280, 720, 1000.0)):
        for d in (0.6, 0.9):
            times, s, fu, missed = run(w, h, f, d, demo, rng)
            t = np.array(times) * 1000
            print(f"| {w}x{h} f{f:.0f} | {d} m | {np.median(t):.1f} ms ({np.percentile(t, 95):.1f}) | "
                  f"{np.median(s[:, 0]):.2f} / {np.percentile(s[:, 0], 95):.2f} mm | "
                  f"{np.median(s[:, 1]):.2f} / {np.percentile(s[:, 1], 95):.2f} deg | "
                  f"{np.median(fu[:, 0]):.2f} / {fu[:, 0].max():.2f} mm | "
                  f"{np.median(fu[:, 1]):.2f} / {fu[:, 1].max():.2f} deg | {missed} |")
    det = MarkerDetector(DetectorConfig())
    with McapSource(ROOT / "tests/data/teach.mcap", "/camera/image_raw/compressed", "/camera/camera_info") as src:
        frames = list(src.frames())
    est = PartPoseEstimator(list(demo[2].values()), frames[0].camera)
    t0 = time.perf_counter()
    res = teach_relative_pose([est.estimate(det.detect(fr.image)) for fr in frames], "block", "peg")
    dt = (time.perf_counter() - t0) / len(frames) * 1000
    et, er = err(res.X_AB, mtd.X_AB_TRUE)
    print(f"\nteach (tests/data/teach.mcap, 1280x720): X_AB error {et:.2f} mm / {er:.3f} deg, "
          f"{res.n_used}/{res.n_frames} frames, spread {res.spread_t_m * 1000:.2f} mm, {dt:.1f} ms/frame")
    sizes = {p.name: p.stat().st_size for p in sorted((ROOT / "tests/data").glob("*.mcap"))}
    print("recordings: " + ", ".join(f"{k} {v / 1e6:.2f} MB" for k, v in sizes.items())
          + f"; total {sum(sizes.values()) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
