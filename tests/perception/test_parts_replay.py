"""Replaying the committed recordings: part poses on the table and the taught X_AB against ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from tests.perception.replay import fcl_overlap_test, make_test_data, pose_error, replay

from perception.parts import fuse_poses, snap_to_table
from perception.teach import refine_to_contact, teach_relative_pose


def table_poses(demo, frame):
    poses = demo.estimator.estimate(demo.detector.detect(frame.image))
    return {n: snap_to_table(p, frame.camera, demo.X_WC, demo.X_WT, demo.placements[n]) for n, p in poses.items()}


@pytest.mark.parametrize("name", ["scene_upright.mcap", "scene_regrasp.mcap"])
def test_parts_on_table_within_2mm_and_half_degree(demo, name):
    for frame in replay(name):
        for part, tp in table_poses(demo, frame).items():
            assert tp.found, tp.reason
            dt, dr = pose_error(tp.X_WP, frame.truth[part])
            assert dt < 0.002 and dr < 0.5, (name, part, dt, dr)


def test_peg_on_its_side_snaps_to_a_different_placement_than_upright(demo):
    up = table_poses(demo, replay("scene_upright.mcap")[0])["peg"]
    side = table_poses(demo, replay("scene_regrasp.mcap")[0])["peg"]
    z_up, z_side = up.X_WP[:3, 2], side.X_WP[:3, 2]
    assert z_up[2] > 0.999 and abs(z_side[2]) < 1e-6  # part z axis vertical vs horizontal: a regrasp is needed


def test_missing_peg_is_not_found_with_reason(demo):
    frame = replay("scene_no_peg.mcap")[0]
    tp = table_poses(demo, frame)
    assert tp["block"].found
    assert not tp["peg"].found and "no marker of part 'peg' visible" in tp["peg"].reason


def test_fusing_scene_frames_keeps_accuracy_and_reports_spread(demo):
    frames = replay("scene_upright.mcap")
    X = np.array([table_poses(demo, f)["block"].X_WP for f in frames])
    fused = fuse_poses(X)
    assert fused.n_used >= len(frames) - 1 and fused.spread_t_m < 5e-4
    dt, dr = pose_error(fused.X, frames[0].truth["block"])
    assert dt < 0.002 and dr < 0.5


def test_teach_recording_gives_X_AB_within_1_5mm_and_half_degree(demo):
    frames = replay("teach.mcap")
    per_frame = [demo.estimator.estimate(demo.detector.detect(f.image)) for f in frames]
    res = teach_relative_pose(per_frame, "block", "peg")
    dt, dr = pose_error(res.X_AB, make_test_data.X_AB_TRUE)
    assert dt < 0.0015 and dr < 0.5, (dt, dr)
    assert res.n_used >= 15 and res.n_frames == len(frames) and res.spread_t_m < 0.002


def test_teach_refuses_when_the_peg_is_never_seen(demo):
    frames = replay("scene_no_peg.mcap")
    per_frame = [demo.estimator.estimate(demo.detector.detect(f.image)) for f in frames]
    from perception.errors import PerceptionError

    with pytest.raises(PerceptionError, match=r"only 0 of 4 frames show both parts.*no marker of part 'peg'"):
        teach_relative_pose(per_frame, "block", "peg")


@pytest.mark.parametrize("dz", [-0.0012, 0.0009])
def test_contact_refinement_removes_a_millimetre_of_teaching_error(demo, dz, overlap):
    X = make_test_data.X_AB_TRUE.copy()
    X[2, 3] += dz  # -: the cap penetrates the block top; +: it floats above it
    X_ref, shift = refine_to_contact(demo.meshes["block"], demo.meshes["peg"], X, overlap)
    assert abs(X_ref[2, 3] - 0.025) < 5e-5 and abs(shift + dz) < 5e-5
    # independent check with python-fcl: free where it stopped, touching 0.1 mm lower
    fcl_overlaps = fcl_overlap_test(demo.meshes["block"], demo.meshes["peg"])
    assert not fcl_overlaps(X_ref)
    X_low = X_ref.copy()
    X_low[2, 3] -= 1e-4
    assert fcl_overlaps(X_low)


def test_ambiguous_single_marker_is_resolved_by_the_table_when_one_solution_rests_on_it(demo):
    frame = replay("scene_regrasp.mcap")[0]
    only_11 = [d for d in demo.detector.detect(frame.image) if d.marker_id == 11]   # one 15 mm cap-side marker
    pose = demo.estimator.estimate(only_11)["peg"]
    assert not pose.found and pose.ambiguous and "ambiguous (IPPE two-fold)" in pose.reason
    tp = snap_to_table(pose, frame.camera, demo.X_WC, demo.X_WT, demo.placements["peg"])
    assert tp.found, tp.reason
    dt, dr = pose_error(tp.X_WP, frame.truth["peg"])
    assert dt < 0.001 and dr < 0.5, (dt, dr)
