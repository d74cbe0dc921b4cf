"""Benchmark: storyboard rendering (8 panels, target < 3 s), run-log write/read throughput, and the cost of the
3-D view in the log (FrameTransforms of every link, hand and part with each joint state), interleaved with plain
joint states in one process.

Run: `.venv/bin/python benchmarks/bench_runlog_storyboard.py [--repeats N]`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from cell.replay import replay_story
from cell.runlog import PLAN_TOPIC, RunLog, read_runlog
from cell.storyboard import KeyFrame, render_storyboard
from planner.collision import TableSpec
from planner.gripper import GripperSpec
from planner.parts import load_part
from planner.robot import NEXTAGE_GO_INITIAL_DEG, Arm, RobotModel

ASSETS = Path(__file__).resolve().parents[1] / "cell" / "assets"
INIT_POSE_DEG = NEXTAGE_GO_INITIAL_DEG
TABLE_HEIGHT_M = -0.15


def _at(x: float, y: float, z: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = [x, y, z]
    return X


def bench_storyboard(out: Path, repeats: int) -> list[tuple[str, float]]:
    robot = RobotModel(ASSETS / "nextage_open.urdf", GripperSpec())
    q = robot.q_from_named({k: np.deg2rad(v) for k, v in INIT_POSE_DEG.items()})
    parts = {n: load_part(ASSETS / "parts" / f"{n}.stl").mesh for n in ("block", "peg")}
    X_WG = robot.fk_tcp(Arm.RIGHT, q)
    frames = [KeyFrame(f"moment {k}", q, {"block": _at(0.40, -0.25 + 0.03 * k, TABLE_HEIGHT_M),
                                          "peg": X_WG @ _at(0, 0, 0.035)}, held={"peg": Arm.RIGHT})
              for k in range(8)]
    rows = []
    for n in (3, 8):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            render_storyboard(frames[:n], robot, parts, TableSpec(TABLE_HEIGHT_M), out / f"story{n}.png")
            times.append(time.perf_counter() - t)
        rows.append((f"storyboard, {n} panels (s)", float(np.median(times))))
    return rows


def bench_runlog(out: Path) -> list[tuple[str, float]]:
    frame = (np.random.default_rng(0).random((480, 640, 3)) * 255).astype(np.uint8)
    jpeg = cv2.imencode(".jpg", frame)[1].tobytes()
    path = out / "run.mcap"
    n_js, n_img = 5000, 50
    t = time.perf_counter()
    with RunLog(path) as log:
        log.event("start", "bench")
        log.json(PLAN_TOPIC, {"steps": [{"q": np.zeros((50, 15))} for _ in range(10)]})
        for k in range(n_js):
            log.joint_state(k, [f"j{i}" for i in range(15)], np.zeros(15), np.zeros(15))
        for k in range(n_img):
            log.image("/camera/image/compressed", jpeg, k, "cam0")
        log.event("done", "bench")
    t_write = time.perf_counter() - t
    t = time.perf_counter()
    contents = read_runlog(path)
    t_read = time.perf_counter() - t
    t = time.perf_counter()
    replay_story(path)
    t_story = time.perf_counter() - t
    assert contents.topics["/robot/joint_states"] == n_js
    return [(f"runlog write {n_js} joint states + {n_img} JPEG 640x480 (s)", t_write),
            ("  per joint state (us)", 1e6 * t_write / (n_js + n_img)),
            ("runlog read (s)", t_read), ("replay_story (s)", t_story),
            ("file size (MB)", path.stat().st_size / 1e6)]


def bench_runlog_scene(out: Path, rounds: int = 5, n: int = 400) -> list[tuple[str, float]]:
    from cell.build import Cell
    from cell.scene3d import CellScene

    cell = Cell.load(ASSETS / "demo_cell.yaml")
    scene = CellScene(cell)
    names, q = list(cell.robot.joint_names), np.asarray(cell.q_rest)
    per = {"plain": [], "with TF tree": []}
    for r in range(rounds):                  # interleaved: plain, with TF, plain, with TF, ...
        for kind in per:
            with RunLog(out / f"{kind}{r}.mcap") as log:
                if kind != "plain":
                    log.scene(scene, q)
                    log.place_part("block", _at(0.4, -0.2, TABLE_HEIGHT_M))
                    log.attach_part("peg", Arm.LEFT, _at(0, 0, 0.03))
                t = time.perf_counter()
                for k in range(n):
                    log.joint_state(k, names, q + 1e-4 * k, np.zeros(len(names)))
                per[kind].append((time.perf_counter() - t) / n)
    plain, tf = float(np.median(per["plain"])), float(np.median(per["with TF tree"]))
    size = {k: (out / f"{k}0.mcap").stat().st_size / n for k in per}
    return [("joint state, plain JointStates (us)", 1e6 * plain), ("joint state + TF tree of 20 frames (us)", 1e6 * tf),
            ("  ratio with TF / plain", tf / plain), ("  bytes per state on disk, plain (zstd)", size["plain"]),
            ("  bytes per state on disk, with TF (zstd)", size["with TF tree"])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = (bench_storyboard(Path(tmp), max(1, min(args.repeats, 20))) + bench_runlog(Path(tmp))
                + bench_runlog_scene(Path(tmp)))
    print(f"| {'measure':<58} | {'value':>9} |\n|{'-' * 60}|{'-' * 11}|")
    for name, value in rows:
        print(f"| {name:<58} | {value:9.3f} |")


if __name__ == "__main__":
    main()
