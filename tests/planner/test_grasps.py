"""Free-space antipodal grasps: every grasp re-checked independently (trimesh normals, python-fcl), plus the cache."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import fcl
import numpy as np
import pytest
import trimesh

from planner.cache import GraspCache, cached_grasps, grasp_cache_key
from planner.grasps import GraspError, GraspSettings, plan_grasps, smallest_width
from planner.gripper import GripperSpec
from planner.parts import PartModel, load_part

PARTS = Path(__file__).resolve().parents[2] / "cell" / "assets" / "parts"
GRIPPER = GripperSpec()
SETTINGS = GraspSettings()


@pytest.fixture(scope="module", params=["block", "peg"])
def planned(request):
    part = load_part(PARTS / f"{request.param}.stl")
    return part, plan_grasps(part, GRIPPER, SETTINGS)


def fcl_mesh(mesh: trimesh.Trimesh) -> fcl.CollisionObject:
    g = fcl.BVHModel()
    g.beginModel(len(mesh.vertices), len(mesh.faces))
    g.addSubModel(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    g.endModel()
    return fcl.CollisionObject(g, fcl.Transform())


def gripper_hits_part(part_obj: fcl.CollisionObject, X_PG: np.ndarray, opening: float) -> bool:
    """Independent check with python-fcl of the gripper boxes (palm + fingers) against the part mesh."""
    for _, X_GB, size in GRIPPER.boxes(opening):
        X_PB = X_PG @ X_GB
        box = fcl.CollisionObject(fcl.Box(*size), fcl.Transform(X_PB[:3, :3], X_PB[:3, 3]))
        if fcl.collide(box, part_obj, fcl.CollisionRequest(), fcl.CollisionResult()):
            return True
    return False


def test_every_grasp_is_antipodal_within_the_friction_cone_and_fits_the_stroke(planned):
    part, grasps = planned
    assert 100 <= len(grasps) <= 1000
    mesh = part.mesh
    half_angle = math.atan(SETTINGS.mu)
    for p in (grasps.p0, grasps.p1):
        _, dist, _ = trimesh.proximity.closest_point(mesh, p)
        assert dist.max() < 1e-6  # both contacts lie on the surface
    _, _, tri0 = trimesh.proximity.closest_point(mesh, grasps.p0)
    _, _, tri1 = trimesh.proximity.closest_point(mesh, grasps.p1)
    axis = grasps.p1 - grasps.p0
    width = np.linalg.norm(axis, axis=1)
    axis /= width[:, None]
    # finger 0 pushes along +axis into its face, finger 1 along −axis: each push within atan(mu) of the inward normal
    angle0 = np.arccos(np.clip(np.einsum("ij,ij->i", axis, -mesh.face_normals[tri0]), -1, 1))
    angle1 = np.arccos(np.clip(np.einsum("ij,ij->i", -axis, -mesh.face_normals[tri1]), -1, 1))
    assert angle0.max() <= half_angle + 1e-6 and angle1.max() <= half_angle + 1e-6
    np.testing.assert_allclose(width, grasps.widths, atol=1e-9)
    assert np.all((width >= GRIPPER.min_opening_m) & (width <= GRIPPER.max_opening_m))
    # pose convention: origin midway, y_G along p1 − p0, proper rotation
    np.testing.assert_allclose(grasps.X_PG[:, :3, 3], (grasps.p0 + grasps.p1) / 2, atol=1e-12)
    np.testing.assert_allclose(grasps.X_PG[:, :3, 1], axis, atol=1e-9)
    R = grasps.X_PG[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)


def test_every_grasp_is_collision_free_with_its_part_and_the_checker_can_see_collisions(planned):
    part, grasps = planned
    part_obj = fcl_mesh(part.mesh)
    openings = np.minimum(grasps.widths + GRIPPER.open_margin_m, GRIPPER.max_opening_m)
    hits = [gripper_hits_part(part_obj, X, w) for X, w in zip(grasps.X_PG, openings)]
    assert not any(hits)
    # the same hand pushed 3 cm deeper along its approach, or closed to zero, must collide
    deeper = grasps.X_PG[0].copy()
    deeper[:3, 3] += 0.03 * deeper[:3, 2]
    assert gripper_hits_part(part_obj, deeper, openings[0])
    assert gripper_hits_part(part_obj, grasps.X_PG[0], 0.0)


@pytest.mark.slow
def test_grasps_are_sorted_by_com_axis_distance_and_have_no_near_duplicates(planned):
    part, grasps = planned
    u = grasps.X_PG[:, :3, 1]
    d = part.com - grasps.p0
    dist = np.linalg.norm(d - np.einsum("ij,ij->i", d, u)[:, None] * u, axis=1)
    np.testing.assert_allclose(grasps.scores, dist, atol=1e-9)
    assert np.all(np.diff(grasps.scores) >= -1e-12)
    np.testing.assert_array_equal(grasps.ids, np.arange(len(grasps)))
    pos = grasps.X_PG[:, :3, 3]
    R = grasps.X_PG[:, :3, :3]
    flip = np.diag([-1.0, -1.0, 1.0])  # the two-finger hand looks the same turned 180° about z_G
    for i in range(len(grasps)):
        close = np.flatnonzero(np.linalg.norm(pos - pos[i], axis=1) < SETTINGS.dedup_position_m)
        close = close[close != i]
        for j in close:
            angle = min(np.linalg.norm(_rotvec(R[i].T @ R[j])), np.linalg.norm(_rotvec(R[i].T @ R[j] @ flip)))
            assert angle >= SETTINGS.dedup_angle_rad - 1e-9


def _rotvec(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_rotvec()


def test_cube_contacts_keep_the_pad_margin_from_face_edges():
    a = 0.05
    cube = PartModel.from_mesh("cube", trimesh.creation.box((a, a, a)))
    s = GraspSettings(edge_margin_m=0.006)
    grasps = plan_grasps(cube, GRIPPER, s)
    for p in (grasps.p0, grasps.p1):
        # on a face |p_k| = a/2 for one axis k; the distance to that face's boundary is a/2 − max of the others
        inner = np.sort(np.abs(p), axis=1)[:, :2]
        assert np.all(a / 2 - inner.max(axis=1) >= s.edge_margin_m - 1e-9)
    np.testing.assert_allclose(grasps.widths, a, atol=1e-6)


def test_same_seed_same_grasps_other_seed_other_samples():
    part = load_part(PARTS / "peg.stl")
    first, again = plan_grasps(part, GRIPPER, SETTINGS), plan_grasps(part, GRIPPER, SETTINGS)
    for name, value in first.arrays().items():
        np.testing.assert_array_equal(value, again.arrays()[name])
    other = plan_grasps(part, GRIPPER, GraspSettings(seed=1))
    assert len(other) != len(first) or not np.array_equal(other.p0, first.p0)


def test_part_too_big_for_the_stroke_names_its_smallest_width():
    big = PartModel.from_mesh("crate", trimesh.creation.box((0.2, 0.15, 0.12)))
    assert smallest_width(big) == pytest.approx(0.12)
    with pytest.raises(GraspError, match=r"'crate'.*smallest width is 0\.1200 m.*stroke is \[0\.0, 0\.085\]"):
        plan_grasps(big, GRIPPER, SETTINGS)


def test_bad_settings_are_rejected_with_the_setting_name():
    with pytest.raises(GraspError, match="mu"):
        GraspSettings(mu=-0.1)
    with pytest.raises(GraspError, match="n_rotations"):
        GraspSettings(n_rotations=0)


def test_cache_miss_stores_hit_loads_corrupt_recomputes(tmp_path, caplog):
    part = PartModel.from_mesh("cube", trimesh.creation.box((0.04, 0.04, 0.04)))
    cache = GraspCache(tmp_path)
    key = grasp_cache_key(part, GRIPPER, SETTINGS)
    with caplog.at_level(logging.INFO, logger="planner.cache"):
        cold = cached_grasps(part, GRIPPER, SETTINGS, cache)
        assert "grasp cache miss" in caplog.text and cache.path(key).is_file()
        caplog.clear()
        warm = cached_grasps(part, GRIPPER, SETTINGS, cache)
        assert "grasp cache hit" in caplog.text
        for name, value in cold.arrays().items():
            np.testing.assert_array_equal(value, warm.arrays()[name])
        caplog.clear()
        cache.path(key).write_bytes(b"not an npz file")
        again = cached_grasps(part, GRIPPER, SETTINGS, cache)
        assert "unreadable" in caplog.text and "recomputing" in caplog.text
    np.testing.assert_array_equal(again.X_PG, cold.X_PG)
    assert cache.load(key) is not None  # the recomputed entry replaced the corrupt file


def test_cache_key_changes_with_mesh_gripper_and_settings():
    cube = PartModel.from_mesh("cube", trimesh.creation.box((0.04, 0.04, 0.04)))
    other = PartModel.from_mesh("cube", trimesh.creation.box((0.04, 0.04, 0.041)))
    base = grasp_cache_key(cube, GRIPPER, SETTINGS)
    assert base == grasp_cache_key(PartModel.from_mesh("renamed", cube.mesh), GRIPPER, SETTINGS)
    assert base != grasp_cache_key(other, GRIPPER, SETTINGS)
    assert base != grasp_cache_key(cube, GripperSpec(max_opening_m=0.06), SETTINGS)
    assert base != grasp_cache_key(cube, GRIPPER, GraspSettings(mu=0.5))
