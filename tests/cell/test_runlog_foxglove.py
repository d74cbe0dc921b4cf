"""A `cell demo` run log, read back without the project's reader: every channel decodes with the schema stored in
the file (protobuf descriptors for Foxglove types, JSON schemas for ours), the Foxglove types carry the fields the
official schemas define, and the TF tree puts the robot's links (checked with yourdfpy's FK on the logged URDF)
and the parts (checked against perception's and the plan's poses) where they were."""

from __future__ import annotations

import io
import json
import re
import os
import subprocess
import sys
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
import yourdfpy
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[2]

# field names of the official Foxglove schemas (https://docs.foxglove.dev/docs/visualization/message-schemas)
OFFICIAL_FIELDS = {
    "foxglove.Log": {"timestamp", "level", "message", "name", "file", "line"},
    "foxglove.FrameTransforms": {"transforms"},
    "foxglove.SceneUpdate": {"deletions", "entities"},
    "foxglove.JointStates": {"timestamp", "joints"},
    "foxglove.CompressedImage": {"timestamp", "frame_id", "data", "format"},
    "foxglove.CameraCalibration": {"timestamp", "frame_id", "width", "height", "distortion_model", "D", "K", "R",
                                   "P"},
    "foxglove.ImageAnnotations": {"circles", "points", "texts"},
}
EXPECTED_SCHEMAS = {
    "/cell/events": "foxglove.Log", "/tf": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate",
    "/robot/joint_states": "foxglove.JointStates", "/camera/image/compressed": "foxglove.CompressedImage",
    "/camera/calibration": "foxglove.CameraCalibration", "/camera/annotations": "foxglove.ImageAnnotations",
    "/robot_description": "std_msgs/msg/String",
}


def _X(translation, rotation) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = Rotation.from_quat([rotation.x, rotation.y, rotation.z, rotation.w]).as_matrix()
    X[:3, 3] = [translation.x, translation.y, translation.z]
    return X


def _world_poses(tf_msg, root: str = "WAIST") -> dict[str, np.ndarray]:
    """X_root_frame of every frame reachable from root in one FrameTransforms message."""
    parent = {t.child_frame_id: (t.parent_frame_id, _X(t.translation, t.rotation)) for t in tf_msg.transforms}
    out = {root: np.eye(4)}

    def pose(frame, depth=0):
        if frame not in out:
            assert depth < 50 and frame in parent, f"frame {frame} is not connected to {root}"
            p, X = parent[frame]
            out[frame] = pose(p, depth + 1) @ X
        return out[frame]

    for frame in parent:
        pose(frame)
    return out


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run([sys.executable, "-m", "cell.cli", "demo", "--out", str(out), "--json"], cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out / "run.mcap"


@pytest.fixture(scope="module")
def decoded(demo_log):
    """[(schema name, schema encoding, schema data, topic, log_time, decoded)] in file order, and the summary."""
    rows = []
    with open(demo_log, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "protobuf":
                value = DecoderFactory().decoder_for("protobuf", schema)(message.data)
            else:
                assert channel.message_encoding == "json"
                value = json.loads(message.data)
            rows.append((schema.name, schema.encoding, schema.data, channel.topic, message.log_time, value))
        attachments = list(reader.iter_attachments())
    return rows, summary, attachments


@pytest.mark.slow
def test_every_channel_decodes_with_its_stored_schema(decoded):
    rows, summary, attachments = decoded
    schemas = {topic: name for name, _, _, topic, _, _ in rows}
    for topic, name in EXPECTED_SCHEMAS.items():
        assert schemas.get(topic) == name, f"{topic}: {schemas.get(topic)}"
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    seen_json = set()
    for name, encoding, data, topic, _, value in rows:
        if encoding == "protobuf":
            fields = {f.name for f in value.DESCRIPTOR.fields}
            assert OFFICIAL_FIELDS[name] <= fields, f"{name} lacks {OFFICIAL_FIELDS[name] - fields}"
        else:
            assert encoding == "jsonschema"
            schema = json.loads(data)
            assert schema.get("properties") or schema.get("additionalProperties"), f"{name}: empty schema"
            jsonschema.Draft202012Validator(schema).validate(value)
            seen_json.add(name)
    assert {"assembly_cell.Plan", "assembly_cell.Trajectory", "assembly_cell.EventData",
            "std_msgs/msg/String"} <= seen_json
    logs = [v for n, _, _, _, _, v in rows if n == "foxglove.Log"]
    assert all(v.timestamp.seconds > 0 and v.message and v.name and v.file for v in logs)
    assert logs[-1].name == "done"
    (urdf,) = [a for a in attachments if a.name == "robot.urdf"]
    description = next(v["data"] for n, _, _, _, _, v in rows if n == "std_msgs/msg/String")
    assert urdf.data.decode() == description and "<visual>" in description and "right_hand" in description


@pytest.mark.slow
def test_images_annotations_and_camera_frame(decoded):
    rows, _, _ = decoded
    images = [v for n, _, _, _, _, v in rows if n == "foxglove.CompressedImage"]
    calibrations = [v for n, _, _, _, _, v in rows if n == "foxglove.CameraCalibration"]
    overlays = [v for n, _, _, _, _, v in rows if n == "foxglove.ImageAnnotations"]
    assert len(images) == len(calibrations) == len(overlays) >= 1
    img = cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR)
    cal = calibrations[0]
    assert img.shape[:2] == (cal.height, cal.width) and cal.frame_id == images[0].frame_id
    loops = overlays[0].points
    assert len(loops) >= 3  # markers of both parts and at least one part outline
    for loop in loops:
        pts = np.array([[p.x, p.y] for p in loop.points])
        assert np.all((pts >= -1) & (pts <= [cal.width + 1, cal.height + 1])), "overlay outside the image"
    tf = [v for n, _, _, _, _, v in rows if n == "foxglove.FrameTransforms"][-1]
    assert images[0].frame_id in _world_poses(tf)


@pytest.mark.slow
def test_transforms_put_links_and_parts_where_they_were(decoded):
    rows, _, _ = decoded
    urdf_text = next(v["data"] for n, _, _, _, _, v in rows if n == "std_msgs/msg/String")
    robot = yourdfpy.URDF.load(io.StringIO(urdf_text), load_meshes=False, load_collision_meshes=False)
    states = [(v.timestamp.ToNanoseconds(), {j.name: j.position for j in v.joints})
              for n, _, _, _, _, v in rows if n == "foxglove.JointStates"]
    tfs = [v for n, _, _, _, _, v in rows if n == "foxglove.FrameTransforms"]
    assert len(states) > 50 and len(tfs) >= len(states)
    by_stamp = {tf.transforms[0].timestamp.ToNanoseconds(): tf for tf in tfs}
    moved = 0
    for stamp, joints in states[:: max(1, len(states) // 25)]:
        poses = _world_poses(by_stamp[stamp])
        robot.update_cfg({name: joints[name] for name in robot.actuated_joint_names})
        for link in robot.link_map:
            X_fk = robot.get_transform(link, "WAIST")
            assert np.allclose(poses[link], X_fk, atol=1e-6), f"{link} at state {stamp}"
        moved += not np.allclose(poses["RARM_JOINT5_Link"], _world_poses(tfs[0])["RARM_JOINT5_Link"], atol=1e-3)
    assert moved > 5, "the robot does not move in the TF tree"

    perceived = next(v for n, _, _, _, _, v in rows if n == "assembly_cell.PartPoses")
    plan = [v for n, _, _, _, _, v in rows if n == "assembly_cell.Plan"][-1]
    first = next(tf for tf in tfs if {t.child_frame_id for t in tf.transforms} >= set(perceived))
    last = _world_poses(tfs[-1])
    for part, p in perceived.items():
        assert np.allclose(_world_poses(first)[part], np.array(p["X_WP"]), atol=1e-6)
        X_final = np.array(plan["final_poses"][part])
        assert np.linalg.norm(last[part][:3, 3] - X_final[:3, 3]) < 1e-3, part   # within 1 mm of the plan's goal
        dR = last[part][:3, :3].T @ X_final[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 0.5
    # while carried, the held part moves with its hand
    carried = [tf for tf in tfs if any(t.child_frame_id == "peg" and t.parent_frame_id.endswith("_hand")
                                       for t in tf.transforms)]
    assert len(carried) > 5


@pytest.mark.slow
def test_viewer_timeline_of_the_run_log_follows_the_parts(demo_log, decoded):
    from cell.view import load_timeline

    rows, _, _ = decoded
    plan = [v for n, _, _, _, _, v in rows if n == "assembly_cell.Plan"][-1]
    scene, timeline = load_timeline(demo_log)
    for part, X in plan["final_poses"].items():
        assert np.linalg.norm(timeline.parts[part][-1][:3, 3] - np.array(X)[:3, 3]) < 1e-3
    kinds = [s.kind for s in timeline.steps]
    assert kinds.count("grasp") == kinds.count("release") == 3 and "insert" in kinds
    assert any("regrasp" in s.words for s in timeline.steps)
    assert any(c.chosen for c in timeline.candidates)


@pytest.mark.slow
def test_replay_tells_the_story_and_points_to_the_3d_view(demo_log):
    from cell.replay import format_story, replay_story

    text = format_story(replay_story(demo_log))
    assert "finished in stage done" in text
    assert re.search(r"3-D: \d{2,} transform sets, [1-9]\d* camera frames with [1-9]\d* overlays", text), text
