"""Property tests for pose fusion: identical poses fuse to themselves, an outlier is rejected, spreads are honest."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from perception.parts import fuse_poses, rotation_angle

unit = st.floats(-1.0, 1.0, allow_nan=False)


def pose(rotvec, t):
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    X[:3, 3] = t
    return X


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, 3, elements=unit), arrays(np.float64, 3, elements=unit), st.integers(1, 12))
def test_identical_poses_fuse_to_themselves_with_zero_spread(w, t, n):
    X = pose(w * 3.0, t)
    f = fuse_poses(np.repeat(X[None], n, axis=0))
    assert np.allclose(f.X, X, atol=1e-9)
    assert f.n_used == n and f.spread_t_m < 1e-9 and f.spread_r_rad < 1e-6


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, 3, elements=unit), arrays(np.float64, 3, elements=unit), st.integers(0, 2**32 - 1))
def test_one_far_outlier_is_rejected_and_the_rest_average(w, t, seed):
    """Nine poses within 0.5 mm / 0.2 deg of a truth plus one 5 cm away: the fused pose stays within 0.5 mm /
    0.2 deg."""
    rng = np.random.default_rng(seed)
    truth = pose(w * 3.0, t)
    X = []
    for _ in range(9):
        d = pose(rng.normal(0, np.radians(0.05), 3), rng.normal(0, 0.0001, 3))
        X.append(truth @ d)
    X.append(truth @ pose(np.zeros(3), [0.05, 0.0, 0.0]))
    f = fuse_poses(np.array(X))
    assert not f.inliers[-1]
    assert np.linalg.norm(f.X[:3, 3] - truth[:3, 3]) < 5e-4
    assert rotation_angle(f.X[:3, :3], truth[:3, :3]) < np.radians(0.2)


@given(st.integers(0, 2**32 - 1), st.floats(0.0, 3.1))
def test_pose_error_gives_the_angle_and_distance_built_in(seed, angle):
    """A pose turned by a known angle about a random axis and moved by a known offset reads back both."""
    from perception.parts import pose_error

    axis = Rotation.random(random_state=seed).apply([0.0, 0.0, 1.0])
    X_a = np.eye(4)
    X_a[:3, :3] = Rotation.random(random_state=seed + 1).as_matrix()
    X_b = X_a.copy()
    X_b[:3, :3] = X_a[:3, :3] @ Rotation.from_rotvec(angle * axis).as_matrix()
    X_b[:3, 3] += (0.003, -0.004, 0.0)
    dt, dr = pose_error(X_a, X_b)
    assert abs(dt - 0.005) < 1e-12 and abs(dr - np.degrees(angle)) < 1e-4


def test_marker_corners_follow_opencv_order_tl_tr_br_bl():
    from perception.markers import marker_corners_M

    c = marker_corners_M(0.02)
    np.testing.assert_allclose(c, [[-0.01, 0.01, 0], [0.01, 0.01, 0], [0.01, -0.01, 0], [-0.01, -0.01, 0]])
