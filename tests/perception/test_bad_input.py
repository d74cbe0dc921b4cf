"""Each bad observation gives a per-part reason or a typed error, never a silently wrong pose."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import trimesh

from calibration.camera import CameraModel
from perception.errors import PerceptionError
from perception.markers import DetectorConfig, MarkerDetector
from perception.parts import MarkerSpec, PartMarkers, PartPoseEstimator, pose_from_xyz_rpy
from perception.synthetic import MeshBody, Scene, SyntheticCamera, Table, body_with_markers, marker_decal
from tests.perception.replay import make_test_data, pose_error

DICT = cv2.aruco.DICT_4X4_50


def render(demo, items, X_WC=None, camera=None, seed=0):
    sim = SyntheticCamera(camera or demo.camera, demo.X_WC if X_WC is None else X_WC, seed=seed)
    return sim.render(Scene(items=items, table=Table(z_m=make_test_data.TABLE_Z)))


def estimate(demo, image, estimator=None):
    return (estimator or demo.estimator).estimate(demo.detector.detect(image))


def test_empty_table_reports_no_marker_for_every_part(demo):
    poses = estimate(demo, render(demo, []).image)
    for part in ("block", "peg"):
        assert not poses[part].found and "ids seen: none" in poses[part].reason


def test_unknown_ids_are_listed_and_do_not_make_a_pose(demo):
    X = make_test_data.BLOCK_UPRIGHT @ pose_from_xyz_rpy([0, 0, 0.05], [0, 0, 0])
    quad = marker_decal(DICT, 33, 0.04, X)  # a world quad on the table; id 33 belongs to no part
    frame = render(demo, [quad])
    dets = demo.detector.detect(frame.image)
    assert demo.estimator.unknown_ids(dets) == [33]
    poses = demo.estimator.estimate(dets)
    assert not poses["block"].found and "ids seen: [33]" in poses["block"].reason


def test_part_with_only_some_markers_visible_still_gets_an_accurate_pose(demo):
    # a box in front of the block hides its side marker; the top markers remain
    wall = MeshBody("wall", trimesh.creation.box((0.01, 0.12, 0.07)),
                    make_test_data.BLOCK_UPRIGHT @ pose_from_xyz_rpy([-0.06, 0, 0.035], [0, 0, 0]))
    block = body_with_markers("block", demo.meshes["block"], make_test_data.BLOCK_UPRIGHT, demo.layouts["block"],
                              DICT, demo.quiet)
    frame = render(demo, [block, wall])
    assert frame.truth["visible_fraction"]["block/marker3"] < 0.3  # mostly hidden: not detectable
    p = estimate(demo, frame.image)["block"]
    assert p.found and 3 not in p.marker_ids and 0 in p.marker_ids
    dt, dr = pose_error(demo.X_WC @ p.X_CP, make_test_data.BLOCK_UPRIGHT)
    assert dt < 0.005 and dr < 2.0


def test_markers_too_small_are_refused_with_their_size(demo):
    far = CameraModel.ideal(640, 480, 250.0)  # a wide lens: the peg's markers shrink below 12 px
    frame = render(demo, [body_with_markers("peg", demo.meshes["peg"], make_test_data.PEG_UPRIGHT,
                                            demo.layouts["peg"], DICT, demo.quiet)], camera=far)
    est = PartPoseEstimator(list(demo.layouts.values()), far)
    dets = MarkerDetector(DetectorConfig()).detect(frame.image)
    assert dets, "the marker should still be detected, just too small"
    p = est.estimate(dets)["peg"]
    assert not p.found and "too small" in p.reason and "need >= 12 px" in p.reason


def test_single_fronto_parallel_marker_is_reported_ambiguous_not_flipped():
    cam = CameraModel.ideal(640, 480, 600.0)
    X_CM = pose_from_xyz_rpy([0.02, 0.01, 0.8], [np.pi + 0.05, 0.03, 0.4])  # nearly facing the camera, 20 px
    lay = PartMarkers("tag", (MarkerSpec(7, 0.03, np.eye(4)),))
    est = PartPoseEstimator([lay], cam)
    n_flagged = 0
    for seed in range(6):
        img = SyntheticCamera(cam, np.eye(4), seed=seed).render(
            Scene(items=[marker_decal(DICT, 7, 0.03, X_CM)], table=None, background=90)).image
        p = est.estimate(MarkerDetector().detect(img))["tag"]
        if p.ambiguous:
            n_flagged += 1
            assert not p.found and "ambiguous" in p.reason
        else:  # accepted: then it must be the right solution, not the flip
            assert p.found and pose_error(p.X_CP, X_CM)[1] < 3.0
    assert n_flagged >= 1


def test_marker_that_disagrees_with_the_others_is_rejected(demo):
    specs = list(demo.layouts["block"].markers)
    bad = specs[0]
    moved = bad.X_PM.copy()
    moved[0, 3] += 0.01  # the layout says marker 0 is 10 mm from where it really is
    specs[0] = MarkerSpec(bad.id, bad.size_m, moved)
    est = PartPoseEstimator([PartMarkers("block", tuple(specs)), demo.layouts["peg"]], demo.camera)
    block = body_with_markers("block", demo.meshes["block"], make_test_data.BLOCK_UPRIGHT, demo.layouts["block"],
                              DICT, demo.quiet)
    p = estimate(demo, render(demo, [block]).image, est)["block"]
    assert p.found and 0 in p.rejected and "disagrees" in p.rejected[0]
    assert pose_error(demo.X_WC @ p.X_CP, make_test_data.BLOCK_UPRIGHT)[0] < 0.003


def test_layout_and_detector_config_errors_name_the_valid_choices():
    with pytest.raises(PerceptionError, match="valid: .*DICT_4X4_50"):
        MarkerDetector(DetectorConfig(dictionary="DICT_4X4_51"))
    with pytest.raises(PerceptionError, match="valid: none, subpix"):
        MarkerDetector(DetectorConfig(corner_refinement="sharp"))
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(PerceptionError, match="quiet_zone_frac .* must be > 0"):
            MarkerDetector(DetectorConfig(quiet_zone_frac=bad))
    m = MarkerSpec(1, 0.02, np.eye(4))
    with pytest.raises(PerceptionError, match="unique"):
        PartPoseEstimator([PartMarkers("a", (m,)), PartMarkers("b", (m,))], CameraModel.ideal())
