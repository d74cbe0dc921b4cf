"""Camera file (ROS camera_info YAML), CameraInfo dict, extrinsics file and board-spec parsing."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calibration.board import DICTIONARIES, BoardSpec, parse_board
from calibration.camera import (
    CameraModel,
    camera_from_info_msg,
    camera_to_info_msg,
    load_camera_yaml,
    save_camera_yaml,
)
from calibration.errors import CalibrationError
from calibration.files import Extrinsics, load_extrinsics, save_extrinsics

K = np.array([[912.3, 0.0, 641.2], [0.0, 910.8, 362.7], [0.0, 0.0, 1.0]])


def _camera(dist) -> CameraModel:
    return CameraModel(K=K, dist=np.array(dist), width=1280, height=720, frame_id="cam0")


@pytest.mark.parametrize("dist", [[-0.12, 0.08, 1e-3, -5e-4, 0.01], [0.1, -0.02, 1e-4, 2e-4, 0.0, 0.3, -0.01, 0.002]])
def test_camera_yaml_round_trips_in_ros_format(tmp_path, dist):
    cam = _camera(dist)
    path = save_camera_yaml(tmp_path / "camera.yaml", cam)
    doc = yaml.safe_load(path.read_text())
    # the keys and shapes ROS camera_calibration writes, so ROS camera drivers can load the file
    assert doc["image_width"] == 1280 and doc["image_height"] == 720 and doc["camera_name"] == "cam0"
    assert doc["camera_matrix"]["rows"] == 3 and doc["camera_matrix"]["cols"] == 3
    assert doc["distortion_model"] == ("plumb_bob" if len(dist) == 5 else "rational_polynomial")
    assert doc["distortion_coefficients"]["cols"] == len(dist)
    assert doc["projection_matrix"]["cols"] == 4 and len(doc["rectification_matrix"]["data"]) == 9
    back = load_camera_yaml(path)
    assert back.is_close(cam)
    np.testing.assert_allclose(back.P[:, :3], K)
    assert not list(tmp_path.glob(".*tmp")), "the atomic write left its temp file behind"


def test_camera_info_dict_round_trips_and_keeps_the_stamp():
    cam = _camera([-0.12, 0.08, 1e-3, -5e-4, 0.01])
    msg = camera_to_info_msg(cam, stamp_ns=1_700_000_000_123_456_789)
    assert msg["header"]["stamp"] == {"sec": 1_700_000_000, "nanosec": 123_456_789}
    assert len(msg["k"]) == 9 and len(msg["r"]) == 9 and len(msg["p"]) == 12 and msg["distortion_model"] == "plumb_bob"
    assert camera_from_info_msg(msg).is_close(cam)


def test_camera_info_from_a_message_object():
    class Obj:
        def __init__(self, d):
            for k, v in d.items():
                setattr(self, k, Obj(v) if isinstance(v, dict) else v)

    cam = _camera([0.0] * 5)
    assert camera_from_info_msg(Obj(camera_to_info_msg(cam))).is_close(cam)


def test_camera_file_for_another_resolution_is_refused(tmp_path):
    path = save_camera_yaml(tmp_path / "camera.yaml", _camera([0.0] * 5))
    with pytest.raises(CalibrationError, match=r"1280x720 px images but the images are 640x480"):
        load_camera_yaml(path, expected_size=(640, 480))
    doc = yaml.safe_load(path.read_text())
    doc["image_width"], doc["image_height"] = 640, 480  # size edited without recalibrating: K no longer fits
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="principal point .* outside the 640x480 image"):
        load_camera_yaml(path)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("camera_matrix"), "missing keys"),
        (lambda d: d["distortion_coefficients"].update(cols=3, data=[0.1, 0.2, 0.3]), "plumb_bob needs 5"),
        (lambda d: d.update(distortion_model="fisheye"), "not supported"),
        (lambda d: d["camera_matrix"].update(data=[1.0] * 8), "camera_matrix needs 9"),
    ],
)
def test_malformed_camera_file_says_what_is_wrong(tmp_path, edit, message):
    path = save_camera_yaml(tmp_path / "camera.yaml", _camera([0.0] * 5))
    doc = yaml.safe_load(path.read_text())
    edit(doc)
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match=message):
        load_camera_yaml(path)


def test_camera_image_size_check_names_both_sizes():
    with pytest.raises(CalibrationError, match="640x480 px but camera 'cam0' is calibrated for 1280x720"):
        _camera([0.0] * 5).check_image_size(640, 480)


def test_extrinsics_file_round_trips_and_accepts_rpy(tmp_path):
    X = np.eye(4)
    X[:3, :3] = Rotation.from_euler("xyz", [-2.55, 0.01, -1.57]).as_matrix()
    X[:3, 3] = [0.05, 0.001, 0.45]
    path = save_extrinsics(tmp_path / "extrinsics.yaml", Extrinsics(X, camera_frame="cam0", method="table",
                                                                    residuals={"rms_px": 0.1}))
    back = load_extrinsics(path)
    np.testing.assert_allclose(back.X_WC, X, atol=1e-12)
    assert (back.camera_frame, back.method, back.residuals["rms_px"]) == ("cam0", "table", 0.1)
    doc = yaml.safe_load(path.read_text())
    del doc["X_WC"]["quaternion_xyzw"]  # a hand-written file with rpy only
    path.write_text(yaml.safe_dump(doc))
    np.testing.assert_allclose(load_extrinsics(path).X_WC, X, atol=1e-9)


def test_extrinsics_file_errors(tmp_path):
    with pytest.raises(CalibrationError, match="does not exist"):
        load_extrinsics(tmp_path / "missing.yaml")
    (tmp_path / "bad.yaml").write_text("X_WC: {xyz_m: [0, 0, 0], quaternion_xyzw: [0, 0, 0, 2]}\n")
    with pytest.raises(CalibrationError, match="unit norm"):
        load_extrinsics(tmp_path / "bad.yaml")
    with pytest.raises(CalibrationError, match="rigid transform"):
        save_extrinsics(tmp_path / "x.yaml", Extrinsics(np.diag([2.0, 1, 1, 1])))


@settings(max_examples=60, deadline=None)
@given(
    sx=st.integers(3, 12), sy=st.integers(3, 12), square_mm=st.integers(10, 120), ratio=st.floats(0.3, 0.9),
    dictionary=st.sampled_from(["DICT_4X4_250", "DICT_5X5_100", "DICT_6X6_250", "DICT_APRILTAG_36H11"]),
    legacy=st.booleans(),
)
def test_board_spec_string_round_trips(sx, sy, square_mm, ratio, dictionary, legacy):
    spec = BoardSpec(sx, sy, square_mm / 1000.0, round(square_mm * ratio) / 1000.0, dictionary, legacy)
    assert parse_board(spec.to_string()) == spec
    assert len(spec.corners_M()) == spec.n_corners


@pytest.mark.parametrize(
    "text, message",
    [
        ("charuco:7x5:0.04:0.03", "not of the form"),
        ("aruco:7x5:0.04:0.03:DICT_4X4_50", "not of the form"),
        ("charuco:7x5:0.04:0.05:DICT_4X4_50", "marker size must be in"),
        ("charuco:7x5:40:30:DICT_4X4_50", "millimetres"),
        ("charuco:7x5:0.04:0.03:DICT_9X9_50", "unknown ArUco dictionary"),
        ("charuco:12x12:0.04:0.03:DICT_4X4_50", "needs 72 markers but DICT_4X4_50 has only 50"),
        ("charuco:7x5:0.04:0.03:DICT_4X4_50:old", "must be 'legacy'"),
    ],
)
def test_bad_board_spec_says_what_is_valid(text, message):
    with pytest.raises(CalibrationError, match=message):
        parse_board(text)


def test_board_spec_parses_legacy_and_lowercase_dictionary():
    spec = parse_board("charuco:8x6:0.03:0.022:dict_4x4_100:legacy")
    assert spec == BoardSpec(8, 6, 0.03, 0.022, "DICT_4X4_100", legacy=True)
    assert spec.cv_board().getLegacyPattern() and "DICT_4X4_100" in DICTIONARIES


_HEADER_DEF = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec"""
CAMERA_INFO_DEF = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\n"
    "float64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n"
    + _HEADER_DEF
    + "\n================================================================================\n"
    "MSG: sensor_msgs/RegionOfInterest\n"
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify"
)


def test_camera_info_survives_a_ros2_mcap_file(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from mcap_ros2.writer import Writer

    cam = _camera([-0.12, 0.08, 1e-3, -5e-4, 0.01])
    with open(tmp_path / "info.mcap", "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO_DEF)
        w.write_message("/cam0/camera_info", schema, camera_to_info_msg(cam, 5_000_000_007), log_time=5_000_000_007)
        w.finish()
    with open(tmp_path / "info.mcap", "rb") as f:
        decoded = [m for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert len(decoded) == 1 and decoded[0].header.stamp.nanosec == 7
    assert camera_from_info_msg(decoded[0]).is_close(cam)
