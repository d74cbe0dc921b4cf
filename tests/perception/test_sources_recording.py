"""Recording and replay: MCAP files readable by mcap and rosbags; bad files and topics give clear errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.writer import Writer as Ros2Writer

from calibration.camera import CameraModel
from perception.errors import PerceptionError
from perception.recording import COMPRESSED_IMAGE_DEF, McapRecorder
from perception.sources import McapSource, OpenCVCamera
from tests.perception.replay import DATA, TOPICS

CAM = CameraModel.ideal(64, 48, 60.0, frame_id="cam0")


def _image(i: int) -> np.ndarray:
    img = np.zeros((48, 64, 3), np.uint8)
    cv2.rectangle(img, (5 + i, 5), (30 + i, 30), (255, 255, 255), -1)
    return img


@pytest.fixture()
def small_recording(tmp_path):
    path = tmp_path / "small.mcap"
    X = np.eye(4)
    X[:3, 3] = (0.4, -0.25, -0.15)
    with McapRecorder(path) as rec:
        for i in range(3):
            rec.write(_image(i), 1_000 + i * 100, CAM, {"block": X})
    return path, X


def test_recording_replays_images_camera_and_truth(small_recording):
    path, X = small_recording
    with McapSource(path, **TOPICS) as src:
        frames = list(src.frames())
    assert [f.stamp_ns for f in frames] == [1000, 1100, 1200]
    assert np.allclose(frames[0].camera.K, CAM.K) and frames[0].camera.frame_id == "cam0"
    assert np.abs(frames[2].image.astype(int) - _image(2)).mean() < 3.0  # JPEG round trip
    assert np.allclose(frames[1].truth["block"], X)


def test_recording_is_ros2_profile_and_readable_by_rosbags(small_recording):
    from pathlib import Path

    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path, _ = small_recording
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schemas == {"sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo", "tf2_msgs/msg/TFMessage"}
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        msgs = [reader.deserialize(raw, con.msgtype) for con, _, raw in reader.messages()]
    infos = [m for m in msgs if hasattr(m, "k")]
    assert len(msgs) == 9 and infos[0].width == 64 and np.allclose(np.array(infos[0].k).reshape(3, 3), CAM.K)


def test_committed_recordings_are_small():
    total = sum(p.stat().st_size for p in DATA.glob("*.mcap"))
    assert 0 < total < 8e6


def test_truncated_file_is_reported(small_recording, tmp_path):
    path, _ = small_recording
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(PerceptionError, match="truncated|not a readable MCAP"):
        with McapSource(cut, **TOPICS) as src:
            list(src.frames())


def test_foreign_file_is_reported(tmp_path):
    path = tmp_path / "notes.mcap"
    path.write_text("this is not an mcap file\n" * 10)
    with pytest.raises(PerceptionError, match="not a readable MCAP"):
        with McapSource(path, **TOPICS) as src:
            list(src.frames())


def test_missing_topic_lists_the_image_topics(small_recording):
    path, _ = small_recording
    with pytest.raises(PerceptionError, match=r"topic '/cam1/image' is not in .*\['/camera/image_raw/compressed'\]"):
        with McapSource(path, "/cam1/image", "/camera/camera_info") as src:
            list(src.frames())


def test_recording_without_camera_model_is_refused(tmp_path):
    path = tmp_path / "nocam.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        s = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE_DEF)
        jpg = cv2.imencode(".jpg", _image(0))[1].tobytes()
        w.write_message("/img", s, {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "c"},
                                    "format": "jpeg", "data": jpg}, log_time=0)
        w.finish()
    with pytest.raises(PerceptionError, match="no camera model"):
        with McapSource(path, "/img", "/camera/camera_info") as src:
            list(src.frames())
    with McapSource(path, "/img", camera=CAM) as src:  # a camera model given from elsewhere is fine
        assert len(list(src.frames())) == 1


def test_foxglove_json_compressed_image_replays(tmp_path):
    import base64

    path = tmp_path / "fox.mcap"
    jpg = cv2.imencode(".jpg", _image(1))[1].tobytes()
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foxglove.CompressedImage", "jsonschema", b"{}")
        cid = w.register_channel("/fox/image", "json", sid)
        msg = {"timestamp": {"sec": 0, "nsec": 5}, "frame_id": "c", "format": "jpeg",
               "data": base64.b64encode(jpg).decode()}
        w.add_message(cid, log_time=5, data=json.dumps(msg).encode(), publish_time=5)
        w.finish()
    with McapSource(path, "/fox/image", camera=CAM) as src:
        frames = list(src.frames())
    assert len(frames) == 1 and frames[0].image.shape == (48, 64, 3)


def test_live_camera_that_does_not_exist_is_a_clear_error():
    with pytest.raises(PerceptionError, match="cannot open camera 97"):
        with OpenCVCamera(97, CAM, max_frames=1) as cam:
            list(cam.frames())
