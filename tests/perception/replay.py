"""Test helpers: the demo perception setup, stable placements of the demo parts, recording replay."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
sys.path.insert(0, str(ROOT / "scripts"))

import make_test_data  # noqa: E402

from perception.markers import DetectorConfig, MarkerDetector  # noqa: E402
from perception.parts import PartPoseEstimator  # noqa: E402
from perception.sources import McapSource  # noqa: E402

TOPICS = dict(topic="/camera/image_raw/compressed", info_topic="/camera/camera_info", truth_topic="/ground_truth/tf")


class Demo:
    """The demo camera, layouts, meshes, detector and estimator."""

    def __init__(self) -> None:
        (self.camera, self.X_WC, self.layouts, self.dictionary, self.quiet,
         self.meshes) = make_test_data.load_demo()
        self.detector = MarkerDetector(DetectorConfig("DICT_4X4_50", "model", quiet_zone_frac=self.quiet))
        self.estimator = PartPoseEstimator(list(self.layouts.values()), self.camera)
        self.X_WT = np.eye(4)
        self.X_WT[2, 3] = make_test_data.TABLE_Z
        # stable placements X_TP on z = 0 (what planner/placements.py provides to the cell, computed here directly)
        self.placements = {n: trimesh.poses.compute_stable_poses(m)[0] for n, m in self.meshes.items()}


def replay(name: str):
    """All frames of tests/data/<name> (regenerate with scripts/make_test_data.py)."""
    path = DATA / name
    if not path.exists():
        pytest.fail(f"{path} missing: run .venv/bin/python scripts/make_test_data.py")
    with McapSource(path, **TOPICS) as src:
        return list(src.frames())


def pose_error(X: np.ndarray, X_true: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation error deg)."""
    dR = X[:3, :3].T @ X_true[:3, :3]
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(X[:3, 3] - X_true[:3, 3])), float(ang)


def fcl_overlap_test(mesh_a: trimesh.Trimesh, mesh_b: trimesh.Trimesh):
    """overlaps(X_AB) with python-fcl, the independent checker (the cell passes the planner's coal test)."""
    import fcl

    def bvh(mesh):
        m = fcl.BVHModel()
        m.beginModel(len(mesh.vertices), len(mesh.faces))
        m.addSubModel(mesh.vertices, mesh.faces)
        m.endModel()
        return m

    a, b = fcl.CollisionObject(bvh(mesh_a), fcl.Transform()), bvh(mesh_b)

    def overlaps(X_AB: np.ndarray) -> bool:
        other = fcl.CollisionObject(b, fcl.Transform(X_AB[:3, :3], X_AB[:3, 3]))
        return fcl.collide(a, other, fcl.CollisionRequest(), fcl.CollisionResult()) > 0

    return overlaps
