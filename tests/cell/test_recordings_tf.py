"""The recordings in tests/data put their camera in their own TF tree: the images' frame_id is a TF child frame."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.parametrize("name", sorted(p.name for p in DATA.glob("*.mcap")))
def test_camera_frame_is_in_the_recordings_tf_tree(name):
    image_frames, tf_children, tf_parents = set(), set(), set()
    with open(DATA / name, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, _, _, msg in reader.iter_decoded_messages():
            if schema.name in ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"):
                image_frames.add(msg.header.frame_id)
            elif schema.name == "tf2_msgs/msg/TFMessage":
                tf_children |= {t.child_frame_id for t in msg.transforms}
                tf_parents |= {t.header.frame_id for t in msg.transforms}
    assert image_frames and image_frames <= tf_children, f"{name}: images in {image_frames}, TF has {tf_children}"
    assert tf_parents == {"WAIST"}
