"""The fast paths of perception give the answers of the plain ones: the table snap's own solver against scipy's
least_squares, the batched edge-line fits against per-edge SVD fits, markers refined together against alone."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from calibration.camera import CameraModel
from perception.markers import DetectorConfig, MarkerDetector, _fit_lines, _group_median, refine_corners_edges
from perception.parts import PartPose, snap_to_table
from tests.perception.imagegen import ImageGenerator


def _look_down(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = np.column_stack([x, np.cross(z, x), z]), eye
    return X


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_table_snap_matches_scipy_soft_l1_on_a_distorted_camera_with_outliers(seed):
    """x, y, yaw from snap_to_table equal scipy's soft-L1 least_squares (finite differences) on the same pixels."""
    rng = np.random.default_rng(seed)
    K = np.array([[1000.0, 0.0, 640.0], [0.0, 1010.0, 360.0], [0.0, 0.0, 1.0]])
    cam = CameraModel(K=K, dist=np.array([-0.12, 0.05, 0.001, -0.0005, 0.01]), width=1280, height=720)
    X_WT = np.eye(4)
    X_WT[2, 3] = 0.8
    X_WC = _look_down(np.array([0.05, 0.0, 1.4]), np.array([0.45, 0.0, 0.8]))
    placement = np.eye(4)  # the part rests on a face with its frame 2 cm above the table, turned about z
    placement[:3, :3] = Rotation.from_euler("z", rng.uniform(-1, 1)).as_matrix()
    placement[2, 3] = 0.02
    obj_P = rng.uniform(-0.03, 0.03, (12, 3))
    q_true = np.array([rng.uniform(0.35, 0.55), rng.uniform(-0.2, 0.2), rng.uniform(-np.pi, np.pi)])

    def X_CP_of(q: np.ndarray) -> np.ndarray:
        X_TP = np.eye(4)
        X_TP[:3, :3] = Rotation.from_euler("z", q[2]).as_matrix()
        X_TP[:2, 3] = q[:2]
        return np.linalg.inv(X_WC) @ X_WT @ X_TP @ placement

    def pixels(q: np.ndarray) -> np.ndarray:
        X = X_CP_of(q)
        p, _ = cv2.projectPoints(obj_P, cv2.Rodrigues(X[:3, :3])[0], X[:3, 3], cam.K, cam.dist)
        return p.reshape(-1, 2)

    img = pixels(q_true) + rng.normal(0, 0.2, (12, 2))
    img[0] += rng.uniform(2, 3, 2)  # a corner damaged by glare
    seed_X = X_CP_of(q_true + rng.normal(0, [0.003, 0.003, 0.03]))
    pose = PartPose("p", True, X_CP=seed_X, marker_ids=[1], obj_P=obj_P, img_px=img)
    tp = snap_to_table(pose, cam, X_WC, X_WT, placement[None])
    assert tp.found, tp.reason
    ref = least_squares(lambda q: (pixels(q) - img).ravel(), q_true, x_scale=np.array([0.01, 0.01, 0.1]),
                        loss="soft_l1", f_scale=0.5, xtol=1e-12, ftol=1e-12, gtol=1e-12)
    assert abs(tp.x_m - ref.x[0]) < 5e-6 and abs(tp.y_m - ref.x[1]) < 5e-6
    assert abs((tp.yaw_rad - ref.x[2] + np.pi) % (2 * np.pi) - np.pi) < 5e-5
    assert tp.reproj_px == pytest.approx(float(np.sqrt(np.mean(ref.fun ** 2))), abs=1e-3)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 30), min_size=1, max_size=5))
def test_median_per_group_equals_numpys_median(seed, sizes):
    rng = np.random.default_rng(seed)
    group = np.repeat(np.arange(len(sizes)), sizes)
    values = rng.normal(size=len(group))
    got = _group_median(values, group, len(sizes))
    for g, n in enumerate(sizes):
        assert got[g] == (np.median(values[group == g]) if n else 0.0)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_edge_lines_equal_a_per_edge_svd_fit_with_one_outlier_pass(seed):
    """Four noisy edges with outliers: each batched line is the SVD total-least-squares line of its inliers."""
    rng = np.random.default_rng(seed)
    pts, edge = [], []
    for e in range(4):
        n = int(rng.integers(6, 80))
        ang, c = rng.uniform(0, np.pi), rng.uniform(0, 100, 2)
        p = c + np.outer(rng.uniform(-20, 20, n), [np.cos(ang), np.sin(ang)])
        p += rng.normal(0, 0.05, (n, 2))
        p[: int(rng.integers(0, 4))] += rng.uniform(-3, 3, 2)
        pts.append(p)
        edge += [e] * n
    c, d, ok = _fit_lines(np.concatenate(pts), np.array(edge), 4)
    assert ok.all()
    for e, p in enumerate(pts):
        for _ in range(2):  # the reference: fit, drop points beyond 3 robust sigmas (at least 0.05 px), refit
            mean = p.mean(axis=0)
            u = np.linalg.svd(p - mean)[2][0]
            res = np.abs((p - mean) @ np.array([-u[1], u[0]]))
            p = p[res <= max(3.0 * np.median(res) * 1.4826, 0.05)]
        assert np.allclose(c[e], mean, atol=1e-9)
        assert abs(abs(float(d[e] @ u)) - 1.0) < 1e-9


@pytest.mark.parametrize("gamma", [1.0, 2.2])
def test_markers_refined_together_get_the_corners_each_gets_alone(gamma):
    """All markers of a generated frame refined in one pass equal each marker refined on its own float crop."""
    gen = ImageGenerator()
    scene = gen.random_scene(np.random.default_rng(5))
    lin = gen.render_linear(scene)
    det = MarkerDetector(DetectorConfig(image_gamma=gamma))
    n = 0
    for k, condition in enumerate(("clean", "motion_blur_6px", "gamma_2.2")):
        img = cv2.imdecode(np.frombuffer(gen.jpeg(lin, condition, np.random.default_rng(k), scene), np.uint8), 0)
        raw = [d.corners_px for d in det._raw(img)]
        together = det._refine_edges(img, raw)
        for c, got in zip(raw, together):
            x0, y0 = np.maximum(np.floor(c.min(axis=0)).astype(int) - 10, 0)
            x1, y1 = np.ceil(c.max(axis=0)).astype(int) + 11
            crop = img[y0:y1, x0:x1].astype(np.float32)
            crop = 255.0 * (crop / 255.0) ** np.float32(gamma)
            alone = refine_corners_edges(crop, c - (x0, y0)) + (x0, y0)
            assert np.abs(got - alone).max() < 1e-3
            assert np.abs(det._refine_edges(img, c) - got).max() < 1e-3  # one marker through the same entry
            n += 1
    assert n >= 6
