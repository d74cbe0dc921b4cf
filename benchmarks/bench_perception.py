"""Benchmark perception on synthetic data with ground truth: time per frame, pose errors, teach error, data size,
and robustness under camera conditions on the independent generator (tests/perception/imagegen.py).

Part 1: cameras at 640x480 (f 500 px) and 1280x720 (f 1000 px), 0.6 and 0.9 m from the table centre, looking down
34 deg from vertical like the demo camera; random upright block and peg poses; per frame: detect (edge refinement)
+ joint PnP + table snap (perception/synthetic.py renders).
Part 2 (robustness): random demo table scenes (block upright or on a side, peg upright or on its side, random yaw)
rendered by the independent generator, JPEG-encoded like a camera, under clean, noise, motion blur 6 px, defocus
2 px, gamma 2.2, JPEG q40, a lighting gradient, specular blobs, a hand-sized occluder and a combined setting; per
part found rate and position / rotation median, p95, max of the table-snapped pose; time per frame split into
decode, detect and estimate (poses of both parts + table snap); detection rate by marker size.
Run: .venv/bin/python benchmarks/bench_perception.py [--robustness-only] [--scenes 30] [--frames 3]
"""

from __future__ import annotations

import argparse
import os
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


def run(w, h, f, dist_m, demo, rng, n_scenes=N_SCENES, n_frames=N_FRAMES, cpu_times=None):
    """Time per frame (wall, s) and pose errors over generated scenes; CPU seconds per frame go to cpu_times."""
    cam = CameraModel.ideal(w, h, f)
    target = np.array([0.45, 0.0, mtd.TABLE_Z])
    X_WC = look_at(target + dist_m * np.array([-0.5547, 0.0, 0.8321]), target)
    camera, _, layouts, dictionary, quiet, meshes = demo
    det, est = MarkerDetector(DetectorConfig()), PartPoseEstimator(list(layouts.values()), cam)
    X_WT = np.eye(4)
    X_WT[2, 3] = mtd.TABLE_Z
    placements = {n: trimesh.poses.compute_stable_poses(m)[0] for n, m in meshes.items()}
    times, single, fused, missed = [], [], [], 0
    for k in range(n_scenes):
        truth = {"block": pose_from_xyz_rpy([rng.uniform(0.3, 0.5), rng.uniform(-0.3, -0.15), mtd.TABLE_Z],
                                            [0, 0, rng.uniform(-0.8, 0.8)]),
                 "peg": pose_from_xyz_rpy([rng.uniform(0.3, 0.5), rng.uniform(0.15, 0.3), mtd.TABLE_Z],
                                          [0, 0, rng.uniform(-0.8, 0.8)])}
        scene = Scene(items=[body_with_markers(n, meshes[n], X, layouts[n], dictionary, quiet)
                             for n, X in truth.items()], table=Table(z_m=mtd.TABLE_Z))
        sim = SyntheticCamera(cam, X_WC, seed=k)
        per = {n: [] for n in truth}
        for i in range(n_frames):
            img = sim.render(scene).image
            t0, c0 = time.perf_counter(), time.process_time()
            poses = est.estimate(det.detect(img, est.wanted_ids()))
            snapped = {n: snap_to_table(p, cam, X_WC, X_WT, placements[n]) for n, p in poses.items()}
            times.append(time.perf_counter() - t0)
            if cpu_times is not None:
                cpu_times.append(time.process_time() - c0)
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


def robustness(n_scenes: int, n_frames: int) -> None:
    """The robustness tables (markdown) over generated conditions; see the module docstring."""
    import cv2

    from cell.build import Cell
    from cell.vision import Vision, table_frame
    from tests.perception.imagegen import CONDITIONS, ImageGenerator

    cell = Cell.load(ROOT / "cell" / "assets" / "demo_cell.yaml")
    vision = Vision.of(cell)
    gen = ImageGenerator()
    s = gen.setup
    cam = CameraModel(K=s.K, dist=np.zeros(5), width=s.width, height=s.height)   # the generator's true camera
    X_WT = table_frame(cell)
    est = PartPoseEstimator(vision.layouts, cam)
    wanted = est.wanted_ids()
    rng = np.random.default_rng(7)
    t0 = time.perf_counter()
    scenes = [gen.random_scene(rng) for _ in range(n_scenes)]
    lins = [gen.render_linear(sc) for sc in scenes]
    print(f"\nrobustness: {n_scenes} scenes x {n_frames} frames per condition, 1280x720 JPEG (q92 unless the condition "
          f"sets it), truth camera; rendered in {time.perf_counter() - t0:.0f} s; load {os.getloadavg()[0]:.1f}")
    runs = ([(c, DetectorConfig()) for c in CONDITIONS]
            + [("gamma_2.2 (image_gamma 2.2)", DetectorConfig(image_gamma=2.2))])
    rows, by_size = [], {}
    times = {k: [] for k in ("decode", "detect", "estimate", "opencv", "edge", "cpu detect", "cpu estimate",
                             "cpu opencv", "cpu edge")}
    edge = MarkerDetector(DetectorConfig(corner_refinement="edge"))  # the previous default refinement, interleaved
    plain = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))  # the peer, interleaved
    bins = [0, 16, 20, 26, 32, 1e9]
    for name, config in runs:
        cond = name.split(" ")[0]
        det = MarkerDetector(config)
        stats = {p: {"found": 0, "n": 0, "all_hidden": 0, "t": [], "r": [], "why": []} for p in ("block", "peg")}
        wrong_ids = 0   # detected ids of markers not facing the camera (false detections)
        for k, (sc, lin) in enumerate(zip(scenes, lins)):
            for i in range(n_frames):
                occluded = ("block", "peg")[(k + i) % 2]
                sc.occluded_ids.clear()
                buf = gen.jpeg(lin, cond, np.random.default_rng(10_000 * k + i), sc, occluded)
                t1 = time.perf_counter()
                img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR)
                t2, c2 = time.perf_counter(), time.process_time()
                dets = det.detect(img, wanted)
                t3, c3 = time.perf_counter(), time.process_time()
                wrong_ids += len({d.marker_id for d in dets} - set(sc.marker_corners_px))
                poses = est.estimate(dets)
                snapped = {n: snap_to_table(p, cam, s.X_WC, X_WT, vision.placements[n]) for n, p in poses.items()}
                t4, c4 = time.perf_counter(), time.process_time()
                if config.image_gamma == 1.0:
                    times["decode"].append(t2 - t1), times["detect"].append(t3 - t2), times["estimate"].append(t4 - t3)
                    times["cpu detect"].append(c3 - c2), times["cpu estimate"].append(c4 - c3)
                    t5, c5 = time.perf_counter(), time.process_time()
                    plain.detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
                    times["opencv"].append(time.perf_counter() - t5)
                    times["cpu opencv"].append(time.process_time() - c5)
                    t6, c6 = time.perf_counter(), time.process_time()
                    edge.detect(img, wanted)
                    times["edge"].append(time.perf_counter() - t6)
                    times["cpu edge"].append(time.process_time() - c6)
                    seen = {d.marker_id for d in dets}
                    for m in sc.marker_corners_px:
                        if m in sc.occluded_ids:
                            continue
                        area = cv2.contourArea(sc.marker_corners_px[m].astype(np.float32))
                        b = int(np.digitize(np.sqrt(area), bins)) - 1
                        hit = by_size.setdefault(cond, [[0, 0] for _ in bins[:-1]])
                        hit[b][0] += m in seen
                        hit[b][1] += 1
                for n, tp in snapped.items():
                    st = stats[n]
                    st["n"] += 1
                    mine = {m for m in sc.marker_corners_px if (m >= 10) == (n == "peg")}
                    if cond == "occluder" and n == occluded and mine and mine <= sc.occluded_ids:
                        st["all_hidden"] += 1
                    if tp.found:
                        st["found"] += 1
                        et, er = err(tp.X_WP, sc.X_WP[n])
                        st["t"].append(et), st["r"].append(er)
                    else:
                        st["why"].append(tp.reason)
        for n, st in stats.items():
            t, r = np.array(st["t"] or [np.nan]), np.array(st["r"] or [np.nan])
            hidden = f" ({st['all_hidden']} all markers hidden)" if st["all_hidden"] else ""
            rows.append(f"| {name} | {n} | {st['found']}/{st['n']} = {100 * st['found'] / st['n']:.0f} %{hidden} | "
                        f"{np.median(t):.2f} / {np.percentile(t, 95):.2f} / {t.max():.2f} | "
                        f"{np.median(r):.2f} / {np.percentile(r, 95):.2f} / {r.max():.2f} | {wrong_ids} |")
    print("| condition | part | found | position median / p95 / max (mm) | rotation median / p95 / max (deg) | "
          "wrong ids (all frames) |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    ms = {k: 1000 * np.array(v) for k, v in times.items()}
    total = ms["detect"] + ms["estimate"]
    print(f"\ntime per frame (ms, median / p95 over {len(total)} frames, load {os.getloadavg()[0]:.1f}): decode "
          f"{np.median(ms['decode']):.1f} / {np.percentile(ms['decode'], 95):.1f}, "
          f"detect {np.median(ms['detect']):.1f} / "
          f"{np.percentile(ms['detect'], 95):.1f}, estimate {np.median(ms['estimate']):.1f} / "
          f"{np.percentile(ms['estimate'], 95):.1f}; detect + estimate {np.median(total):.1f} / "
          f"{np.percentile(total, 95):.1f}; OpenCV's plain detectMarkers (default parameters, no refinement) on the "
          f"same frames, interleaved: {np.median(ms['opencv']):.1f} ms median, so detect + estimate = "
          f"{np.median(total) / np.median(ms['opencv']):.1f}x that")
    cpu = ms["cpu detect"] + ms["cpu estimate"]
    print(f"CPU time per frame (ms, median / p95): detect {np.median(ms['cpu detect']):.1f} / "
          f"{np.percentile(ms['cpu detect'], 95):.1f}, estimate {np.median(ms['cpu estimate']):.1f} / "
          f"{np.percentile(ms['cpu estimate'], 95):.1f}; detect + estimate {np.median(cpu):.1f} / "
          f"{np.percentile(cpu, 95):.1f}; plain detectMarkers {np.median(ms['cpu opencv']):.1f}, so "
          f"{np.median(cpu) / np.median(ms['cpu opencv']):.1f}x that")
    print(f"detect with the default refinement against `edge` corners on the same frames, interleaved: "
          f"{np.median(ms['detect']):.1f} vs {np.median(ms['edge']):.1f} ms wall, "
          f"{np.median(ms['cpu detect']):.1f} vs {np.median(ms['cpu edge']):.1f} ms CPU (median)")
    print("\nmarker detection rate by projected size (px, square root of the imaged area), "
          "markers facing the camera and not occluded")
    labels = ["< 16", "16-20", "20-26", "26-32", ">= 32"]
    print("| condition | " + " | ".join(labels) + " |")
    print("|---|" + "---|" * len(labels))
    for cond, hits in by_size.items():
        print(f"| {cond} | " + " | ".join(f"{100 * h / n:.0f} % ({n})" if n else "-" for h, n in hits) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robustness-only", action="store_true")
    ap.add_argument("--scenes", type=int, default=30)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="1 scene x 2 frames per camera row")
    args = ap.parse_args()
    if args.robustness_only:
        robustness(args.scenes, args.frames)
        return
    demo = mtd.load_demo()
    rng = np.random.default_rng(0)
    n_scenes, n_frames = (1, 2) if args.quick else (N_SCENES, N_FRAMES)
    print(f"{n_scenes} scenes x {n_frames} frames x 2 parts per row; errors of table-snapped poses vs truth")
    print("| camera | dist | time/frame median (p95) | single t med/p95 | single rot med/p95 | 20-frame fused t "
          "med/max | fused rot med/max | not found |")
    print("|---|---|---|---|---|---|---|---|")
    for w, h, f in ((640, 480, 500.0), (1280, 720, 1000.0)):
        for d in (0.6, 0.9):
            times, s, fu, missed = run(w, h, f, d, demo, rng, n_scenes, n_frames)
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
    robustness(args.scenes, args.frames)


if __name__ == "__main__":
    main()
