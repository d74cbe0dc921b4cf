"""Regenerate tests/data/*.mcap: synthetic recordings of the demo parts with ground truth (issue 6).

Recordings (ROS 2 CompressedImage + CameraInfo, ground truth as tf2_msgs/TFMessage from WAIST to block, peg and the
camera frame the images are stamped with):
  teach.mcap           block and peg assembled (X_AB = (0, 0, 0.025)), held in the air and moving, TEACH_FRAMES frames
  scene_upright.mcap   block upright near (0.40, -0.25), peg upright near (0.40, +0.25)
  scene_regrasp.mcap   block upright, peg lying on its side (cap top facing the camera): needs a regrasp
  scene_no_peg.mcap    block only: the peg is "not found"
The simulated camera (perception.synthetic) and the marker layouts (parts.<name>.markers) come from the
demo cell file cell/assets/demo_cell.yaml. Run: .venv/bin/python scripts/make_test_data.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cell.build import Cell  # noqa: E402
from cell.vision import marker_layouts, synthetic_teach_pose, synthetic_truth  # noqa: E402
from perception.markers import DICTIONARIES  # noqa: E402
from perception.parts import pose_from_xyz_rpy  # noqa: E402
from perception.recording import McapRecorder  # noqa: E402
from perception.synthetic import Scene, SyntheticCamera, Table, body_with_markers  # noqa: E402

OUT = ROOT / "tests" / "data"
CELL = ROOT / "cell" / "assets" / "demo_cell.yaml"
TABLE_Z = -0.15  # the demo cell's table.height_m
X_AB_TRUE = pose_from_xyz_rpy([0.0, 0.0, 0.025], [0.0, 0.0, 0.0])

# initial poses on the table (x, y in W; yaw about the table normal), all in metres / radians
BLOCK_UPRIGHT = pose_from_xyz_rpy([0.40, -0.25, TABLE_Z], [0.0, 0.0, 0.35])
PEG_UPRIGHT = pose_from_xyz_rpy([0.40, 0.25, TABLE_Z], [0.0, 0.0, -0.45])
# peg on its side: rotated -90 deg about its y axis (cap top towards -x_W, the camera), resting on a 40x20 cap face
PEG_ON_SIDE = pose_from_xyz_rpy([0.42, 0.22, TABLE_Z], [0.0, 0.0, 0.25]) @ pose_from_xyz_rpy(
    [0.0, 0.0, 0.030], [0.0, -np.pi / 2, 0.0])
BLOCK_ALONE = pose_from_xyz_rpy([0.46, -0.12, TABLE_Z], [0.0, 0.0, -0.6])
SCENE_FRAMES = 4
TEACH_FRAMES = 24


def load_demo(cell_path: Path = CELL):
    """(camera, X_WC, layouts by part, dictionary id, quiet fraction, meshes in metres) of the demo cell's setup."""
    cell = Cell.load(cell_path)
    pc = cell.config.perception
    camera, X_WC = synthetic_truth(cell)
    layouts = {lay.part: lay for lay in marker_layouts(cell)}
    meshes = {}
    for name, part in cell.config.parts.items():
        m = trimesh.load(part.mesh)
        m.apply_scale(part.scale)  # the demo STL files are in millimetres
        meshes[name] = m
    return camera, X_WC, layouts, DICTIONARIES[pc.dictionary], float(pc.quiet_zone_frac), meshes


teach_pose = synthetic_teach_pose  # X_WA of the assembled pair in teach frame i of n (shared with `--source synthetic`)


def record(path: Path, sim: SyntheticCamera, scenes: list[tuple[Scene, dict]]) -> int:
    """Render and record each (scene, truth poses X_W*) as one frame, 100 ms apart; returns the file size."""
    with McapRecorder(path) as rec:
        for i, (scene, truth) in enumerate(scenes):
            fr = sim.render(scene, stamp_ns=1_000_000_000 + i * 100_000_000)
            # the camera pose under the images' frame_id, so the image sits in the recording's TF tree
            rec.write(fr.image, fr.stamp_ns, sim.camera, {**truth, sim.camera.frame_id: sim.X_WC})
    return path.stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="output folder (default: tests/data)")
    out = ap.parse_args().out
    camera, X_WC, layouts, dictionary, quiet, meshes = load_demo()
    out.mkdir(parents=True, exist_ok=True)

    def body(name, X_WP):
        return body_with_markers(name, meshes[name], X_WP, layouts[name], dictionary, quiet)

    def static(bodies: dict[str, np.ndarray]) -> list[tuple[Scene, dict]]:
        scene = Scene(items=[body(n, X) for n, X in bodies.items()], table=Table(z_m=TABLE_Z))
        return [(scene, bodies)] * SCENE_FRAMES

    teach = []
    for i in range(TEACH_FRAMES):
        X_WA = teach_pose(i, TEACH_FRAMES)
        X_WB = X_WA @ X_AB_TRUE
        teach.append((Scene(items=[body("block", X_WA), body("peg", X_WB)], table=Table(z_m=TABLE_Z)),
                      {"block": X_WA, "peg": X_WB}))
    jobs = {
        "teach.mcap": (teach, 11),
        "scene_upright.mcap": (static({"block": BLOCK_UPRIGHT, "peg": PEG_UPRIGHT}), 12),
        "scene_regrasp.mcap": (static({"block": BLOCK_UPRIGHT, "peg": PEG_ON_SIDE}), 13),
        "scene_no_peg.mcap": (static({"block": BLOCK_ALONE}), 14),
    }
    total = 0
    for name, (scenes, seed) in jobs.items():
        sim = SyntheticCamera(camera, X_WC, blur_px=0.7, noise_dn=3.0, seed=seed, supersample=2)
        size = record(out / name, sim, scenes)
        total += size
        print(f"{name}: {len(scenes)} frames, {size / 1e6:.2f} MB")
    print(f"total {total / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
