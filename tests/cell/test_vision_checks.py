"""Honest perception answers at the cell level: recorded CameraInfo vs the camera file, agreeing frames, refusals
naming their first cause, frame numbers in teach messages, marker-size warnings, calibration's expected error."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.camera import CameraModel
from calibration.intrinsics import position_error_m
from cell.build import Cell
from cell.errors import CellError
from cell.vision import marker_size_report, open_source, perceive
from perception.parts import PartPose, snap_to_table
from perception.recording import McapRecorder, camera_info_msg
from perception.sources import McapSource
from perception.teach import teach_relative_pose
from tests.perception.replay import Demo, make_test_data

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "cell" / "assets" / "demo_cell.yaml"
DATA = ROOT / "tests" / "data"
TOPICS = ("/camera/image_raw/compressed", "/camera/camera_info")


def frames_of(name: str):
    with McapSource(DATA / name, *TOPICS) as src:
        return list(src.frames())


def record(path: Path, frames, camera: CameraModel | None = None) -> Path:
    """A recording of `frames` with `camera` as its CameraInfo (default: each frame's own); the images unchanged."""
    with McapRecorder(path) as rec:
        for i, f in enumerate(frames):
            t = (i + 1) * 100_000_000
            if camera is not None and (camera.width, camera.height) != (f.camera.width, f.camera.height):
                # a CameraInfo that disagrees with its own images: the recorder refuses it, so it goes in directly
                rec._w.write_message(rec.info_topic, rec._s_info, camera_info_msg(camera, t), log_time=t,
                                     publish_time=t)
                rec.info_topic, saved = "/unused_info", rec.info_topic
                rec.write(f.image, t, f.camera)
                rec.info_topic = saved
            else:
                rec.write(f.image, t, camera or f.camera)
    return path


def test_recording_with_another_resolution_is_refused(tmp_path):
    cell = Cell.load(DEMO)
    cam = frames_of("scene_regrasp.mcap")[0].camera
    K = cam.K.copy()
    K[:2] *= 0.5
    small = CameraModel(K=K, dist=cam.dist, width=640, height=360, frame_id=cam.frame_id)
    path = record(tmp_path / "small.mcap", frames_of("scene_regrasp.mcap"), small)
    with pytest.raises(CellError, match=r"CameraInfo is 640x360 px but the camera file .*camera.yaml is 1280x720 px"):
        perceive(cell, open_source(cell, path))


def test_recording_with_other_intrinsics_warns_and_can_be_used_instead(tmp_path, caplog):
    cell = Cell.load(DEMO)
    frames = frames_of("scene_regrasp.mcap")
    cam = frames[0].camera
    K = cam.K.copy()
    K[0, 0] *= 1.03
    K[1, 1] *= 1.03
    other = dataclasses.replace(cam, K=K)
    path = record(tmp_path / "other_f.mcap", frames, other)
    with caplog.at_level(logging.WARNING, logger="cell.vision"):
        by_file = perceive(cell, open_source(cell, path))
    assert any("differs from the camera file" in r.getMessage() for r in caplog.records)
    recorded = perceive(cell, open_source(cell, path), use_recorded_camera=True)
    for part in ("block", "peg"):
        assert by_file[part].found and recorded[part].found
        shift = np.linalg.norm(by_file[part].X_WP[:3, 3] - recorded[part].X_WP[:3, 3])
        assert shift > 0.002, (part, shift)  # a 3 % focal length change moves parts by millimetres
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="cell.vision"):
        perceive(cell, open_source(cell, DATA / "scene_regrasp.mcap"))  # its own CameraInfo: within tolerance
    assert not any("differs from the camera file" in r.getMessage() for r in caplog.records)


def test_a_part_seen_in_one_of_five_frames_is_not_accepted(tmp_path):
    cell = Cell.load(DEMO)
    frames = frames_of("scene_no_peg.mcap") + frames_of("scene_regrasp.mcap")[:1]
    path = record(tmp_path / "peg_once.mcap", frames)
    parts = perceive(cell, open_source(cell, path))
    assert not parts["peg"].found
    assert "peg found in only 1 agreeing of 5 frames (frames 4), need 3 (perception.min_frames)" in parts["peg"].reason
    assert parts["block"].found and parts["block"].n_found == 4


def test_spread_is_not_reported_from_a_single_frame(tmp_path):
    cell = Cell.load(DEMO)
    path = record(tmp_path / "one.mcap", frames_of("scene_regrasp.mcap")[:1])
    parts = perceive(cell, open_source(cell, path))
    assert parts["peg"].found and parts["peg"].n_found == 1
    assert np.isnan(parts["peg"].spread_t_m) and np.isnan(parts["peg"].spread_r_rad)
    four = perceive(cell, open_source(cell, DATA / "scene_regrasp.mcap"))
    assert four["peg"].n_found == 4 and np.isfinite(four["peg"].spread_t_m)


def test_refusal_of_an_ambiguous_pose_off_the_table_names_the_ambiguity_first():
    demo = Demo()
    X_WP = make_test_data.PEG_UPRIGHT.copy()
    X_WP[2, 3] += 0.10  # held 10 cm above the table
    X_CP = np.linalg.inv(demo.X_WC) @ X_WP
    flip = X_CP.copy()
    flip[:3, :3] = flip[:3, :3] @ np.array([[1, 0, 0], [0, np.cos(0.6), -np.sin(0.6)], [0, np.sin(0.6), np.cos(0.6)]])
    why = "pose of part 'peg' is ambiguous (IPPE two-fold): the flipped solution fits markers [11] almost as well"
    pose = PartPose("peg", False, why, X_CP, [11], ambiguous=True, alternative_X_CP=flip)
    tp = snap_to_table(pose, demo.camera, demo.X_WC, demo.X_WT, demo.placements["peg"])
    assert not tp.found and tp.reason.startswith(why) and "not lying on the table" in tp.reason


def test_teach_names_the_frame_number_of_an_outlier():
    demo = Demo()
    with McapSource(DATA / "teach.mcap", *TOPICS) as src:
        frames = list(src.frames())[:8]
    per_frame = [demo.estimator.estimate(demo.detector.detect(f.image)) for f in frames]
    per_frame[1]["peg"] = PartPose("peg", False, "no marker of part 'peg' visible")
    moved = per_frame[3]["peg"].X_CP.copy()
    moved[:3, 3] += 0.02
    per_frame[3]["peg"] = dataclasses.replace(per_frame[3]["peg"], X_CP=moved)
    res = teach_relative_pose(per_frame, "block", "peg")
    assert "frame 3: X_blockpeg disagrees with the other frames" in res.rejected
    assert any(r.startswith("frame 1: peg") for r in res.rejected)


def test_the_demo_obeys_its_marker_size_rule_and_smaller_markers_are_named(tmp_path):
    report = marker_size_report(Cell.load(DEMO))
    f, d = report["f_px"], report["working_distance_m"]
    assert report["marker_side_px"]["peg"][11] == pytest.approx(f * 0.024 / d, abs=0.1)
    assert report["warnings"] == []          # every demo marker images at >= 32 px at the working distance
    doc = yaml.safe_load(DEMO.read_text())
    for part in doc["parts"].values():       # the layout before issue 14: 15 mm cap sides, 22 mm block top
        for m in part["markers"]:
            m["size_m"] = {11: 0.015, 12: 0.015, 13: 0.015, 14: 0.015, 0: 0.022, 1: 0.022}.get(m["id"], m["size_m"])
    for key in ("camera_file", "extrinsics_file"):
        doc["perception"][key] = str(DEMO.parent / doc["perception"][key])
    for part in doc["parts"].values():
        part["mesh"] = str(DEMO.parent / part["mesh"])
    doc["robot"]["urdf"] = str(DEMO.parent / doc["robot"]["urdf"])
    path = tmp_path / "small_markers.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    warnings = "\n".join(marker_size_report(Cell.load(path))["warnings"])
    # hand-derived: 1000 px * 15 mm / 0.721 m = 20.8 px; 22 mm -> 30.5 px; the rule asks 32 px * 0.721 m / f = 23 mm
    assert "part 'peg': markers [11, 12, 13, 14] image at 21-21 px" in warnings
    assert "part 'block': markers [0, 1] image at 30-30 px" in warnings
    assert "use markers of >= 23 mm" in warnings


def test_expected_position_error_from_a_half_percent_focal_length_sigma():
    cam = CameraModel.ideal(1280, 720, 1000.0)
    centre, worst = position_error_m(cam, np.array([5.0, 0.0, 0.0, 0.0]), 0.72)
    # hand-derived: the corner pixel is 639.5 px from the centre; x = d u / fx, so |dx| = d u (1/1000 - 1/1005)
    assert centre == pytest.approx(0.0, abs=1e-12)
    assert worst == pytest.approx(0.72 * 639.5 * (1 / 1000 - 1 / 1005), rel=1e-9)
    _, worst_c = position_error_m(cam, np.array([0.0, 0.0, 2.0, 0.0]), 0.72)
    assert worst_c == pytest.approx(0.72 * 2.0 / 1000, rel=0.01)  # a principal-point sigma shifts everything alike


def test_perceive_json_has_no_spread_for_a_single_frame(tmp_path, capsys):
    from cell import cli
    from cell.cli_vision import register

    path = record(tmp_path / "one.mcap", frames_of("scene_regrasp.mcap")[:1])
    parser = cli.build_parser()
    if "perceive" not in parser._subparsers._group_actions[0].choices:
        register(parser._subparsers._group_actions[0])
    args = parser.parse_args(["perceive", str(DEMO), "--source", str(path), "--json"])
    assert args.func(args) == 0
    parts = json.loads(capsys.readouterr().out)["parts"]
    assert parts["peg"]["spread_mm"] is None and parts["peg"]["frames_found"] == 1
    args = parser.parse_args(["perceive", str(DEMO), "--source", str(path)])
    args.func(args)
    assert "spread not measured (1 frame)" in capsys.readouterr().out
