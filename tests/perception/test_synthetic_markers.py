"""The synthetic camera puts marker corners where the pinhole model says; edge refinement finds them unbiased."""

from __future__ import annotations

import cv2
import numpy as np
import trimesh

from calibration.camera import CameraModel
from perception.markers import DetectorConfig, MarkerDetector
from perception.parts import MarkerSpec, pose_from_xyz_rpy
from perception.synthetic import MeshBody, Scene, SyntheticCamera, TexturedQuad, marker_decal

CAM = CameraModel.ideal(640, 480, 600.0)
DICT = cv2.aruco.DICT_4X4_50


def _corner_errors(refinement: str, n: int = 8) -> np.ndarray:
    rng = np.random.default_rng(3)
    det = MarkerDetector(DetectorConfig(corner_refinement=refinement))
    sim = SyntheticCamera(CAM, np.eye(4), seed=4)
    errs = []
    for _ in range(n):
        X_CM = pose_from_xyz_rpy([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), 0.6],
                                 [np.pi + rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0, 6)])
        img = sim.render(Scene(items=[marker_decal(DICT, 5, 0.04, X_CM)], table=None, background=80)).image
        truth = CAM.project(MarkerSpec(5, 0.04, X_CM).corners_P())
        (d,) = det.detect(img)
        errs.append(d.corners_px - truth)
    return np.array(errs)


def test_edge_refined_corners_match_the_projection_without_bias():
    e = _corner_errors("edge")
    assert np.sqrt(np.mean(e ** 2)) < 0.2 and np.all(np.abs(e.reshape(-1, 2).mean(axis=0)) < 0.05)


def test_edge_refinement_beats_opencv_subpix():
    assert np.sqrt(np.mean(_corner_errors("edge") ** 2)) < 0.6 * np.sqrt(np.mean(_corner_errors("subpix") ** 2))


def test_board_texture_edges_land_on_its_world_corners():
    tex = np.zeros((100, 100), np.uint8)
    tex[:, 50:] = 255  # left half black, right half white: the step sits at the quad's centre line
    h = 0.05
    quad = TexturedQuad(tex, np.array([[-h, -h, 0.5], [h, -h, 0.5], [h, h, 0.5], [-h, h, 0.5]]))
    img = SyntheticCamera(CAM, np.eye(4), blur_px=0, noise_dn=0).render(Scene(items=[quad], table=None)).image
    row = img[240, :, 0].astype(float)
    lo, hi = row[300], row[340]
    u = 300 + np.argmax(row[300:340] >= (lo + hi) / 2)
    crossing = u - 1 + ((lo + hi) / 2 - row[u - 1]) / (row[u] - row[u - 1])
    assert abs(crossing - CAM.K[0, 2]) < 0.1


def test_a_part_in_front_hides_a_marker_behind_it():
    X_CM = pose_from_xyz_rpy([0, 0, 0.6], [np.pi, 0, 0])
    box = MeshBody("box", trimesh.creation.box((0.06, 0.06, 0.01)), pose_from_xyz_rpy([0, 0, 0.4], [0, 0, 0]))
    sim = SyntheticCamera(CAM, np.eye(4))
    seen = sim.render(Scene(items=[marker_decal(DICT, 2, 0.04, X_CM, name="m")], table=None))
    hidden = sim.render(Scene(items=[marker_decal(DICT, 2, 0.04, X_CM, name="m"), box], table=None))
    assert seen.truth["visible_fraction"]["m"] > 0.99 and hidden.truth["visible_fraction"]["m"] < 0.01
    assert [d.marker_id for d in MarkerDetector().detect(seen.image)] == [2]
    assert MarkerDetector().detect(hidden.image) == []


def test_model_refined_corners_match_the_projection_without_bias():
    # the marker model fit on the project's own renderer (the robustness tests use the independent generator)
    e = _corner_errors("model")
    assert np.sqrt(np.mean(e ** 2)) < 0.2 and np.all(np.abs(e.reshape(-1, 2).mean(axis=0)) < 0.05), e
