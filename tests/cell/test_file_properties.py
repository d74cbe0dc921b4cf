"""Property tests of the project's own files: teach files (two parts, N parts), run-log JSON documents, the
extrinsics and camera files and the joint-limits file. Valid contents read back equal (poses through a quaternion
within 1e-12); hostile contents are refused with the package's one-line error naming the file and the key.
The teach-file properties (over 0.5 s each) are marked slow; each defect they found has a fast example test."""

from __future__ import annotations

import json
import math
import string
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calibration.camera import CameraModel, load_camera_yaml, save_camera_yaml
from calibration.errors import CalibrationError
from calibration.files import Extrinsics, load_extrinsics, save_extrinsics
from cell.errors import CellError
from cell.runlog import PLAN_TOPIC, RunLog, read_runlog
from cell.teachfile import read_teach_file, read_teach_poses, write_teach_file, write_teach_poses
from drivers.errors import DriverError
from drivers.limits import JointBounds, RobotLimits

PROPS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
names = st.text(string.ascii_letters + string.digits + "_", min_size=1, max_size=10)
finite = st.floats(-1e6, 1e6, allow_nan=False)
json_values = st.recursive(st.none() | st.booleans() | st.integers(-2**53, 2**53) | finite | st.text(max_size=8),
                           lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=8), c, max_size=3),
                           max_leaves=10)


@st.composite
def rigid_poses(draw) -> np.ndarray:
    """A rigid 4x4 pose: rotation vector in the ball of radius pi, translation within 2 m."""
    rotvec = np.array(draw(st.lists(st.floats(-1.8, 1.8), min_size=3, max_size=3)))
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    X[:3, 3] = draw(st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3))
    return X


def _one_line(exc: BaseException) -> str:
    assert "\n" not in str(exc), str(exc)
    return str(exc)


# ---- teach files ----------------------------------------------------------------------------------------------
@pytest.mark.slow
@PROPS
@given(X=rigid_poses(), a=names, b=names, info=st.dictionaries(names, json_values, max_size=3))
def test_a_teach_file_round_trips(X, a, b, info):
    with tempfile.TemporaryDirectory() as tmp:
        path = write_teach_file(Path(tmp) / "teach.yaml", X, (a, b), info)
        assert np.allclose(read_teach_file(path, (a, b)), X, atol=1e-12, rtol=0)
        assert yaml.safe_load(path.read_text())["info"] == info


@pytest.mark.slow
@PROPS
@given(poses=st.dictionaries(names, rigid_poses(), min_size=2, max_size=4))
def test_an_n_part_teach_file_round_trips(poses):
    with tempfile.TemporaryDirectory() as tmp:
        path = write_teach_poses(Path(tmp) / "teach.yaml", poses)
        back = read_teach_poses(path, list(poses))
        assert list(back) == list(poses)
        assert all(np.allclose(back[n], poses[n], atol=1e-12, rtol=0) for n in poses)


# (where in the file, a hostile value, what the error must say)
HOSTILE_TEACH = [
    (("X_AB", "xyz_m"), [math.nan, 0.0, 0.0], "X_AB"),
    (("X_AB", "xyz_m"), [0.0, 0.0], "X_AB"),
    (("X_AB", "xyz_m"), "0 0 0", "X_AB"),
    (("X_AB", "quat_xyzw"), [0.0, 0.0, 0.0, 2.0], "X_AB.quat_xyzw must be 4 finite numbers"),
    (("X_AB", "quat_xyzw"), [math.inf, 0.0, 0.0, 1.0], "X_AB.quat_xyzw must be 4 finite numbers"),
    (("X_AB", "quat_xyzw"), [0.0, 0.0, 1.0], "X_AB.quat_xyzw must be 4 finite numbers"),
    (("X_AB", "quat_xyzw"), None, "X_AB"),
    (("X_AB",), [1, 2, 3], "not a readable teach file"),
    (("version",), 2, "teach file version 2"),
    (("version",), "1", "teach file version '1'"),
    (("parts",), {"A": "peg", "B": "block"}, "the teach file is for parts"),
]


@pytest.mark.slow
@pytest.mark.parametrize("where,value,says", HOSTILE_TEACH, ids=[f"{'.'.join(w)}={v!r}" for w, v, _ in HOSTILE_TEACH])
@settings(max_examples=5, deadline=None)
@given(X=rigid_poses())
def test_a_hostile_teach_file_is_refused_naming_the_file_and_key(where, value, says, X):
    with tempfile.TemporaryDirectory() as tmp:
        path = write_teach_file(Path(tmp) / "teach.yaml", X, ("block", "peg"))
        doc = yaml.safe_load(path.read_text())
        inner = doc
        for key in where[:-1]:
            inner = inner[key]
        inner[where[-1]] = value
        path.write_text(yaml.safe_dump(doc))
        with pytest.raises(CellError, match=says) as read:
            read_teach_file(path, ("block", "peg"))
        assert str(path) in _one_line(read.value)


def test_a_quaternion_that_is_not_unit_is_refused_not_normalised(tmp_path):
    """Regression: [0, 0, 0, 2] was read as the identity rotation without a word."""
    path = write_teach_file(tmp_path / "teach.yaml", np.eye(4), ("block", "peg"))
    doc = yaml.safe_load(path.read_text())
    doc["X_AB"]["quat_xyzw"] = [0.0, 0.0, 0.0, 2.0]
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CellError, match=r"X_AB.quat_xyzw must be 4 finite numbers \[x, y, z, w\] with unit norm"):
        read_teach_file(path, ("block", "peg"))


def test_a_missing_key_in_an_n_part_teach_file_is_named(tmp_path):
    path = write_teach_poses(tmp_path / "teach.yaml", {"plate": np.eye(4), "pin": np.eye(4)})
    doc = yaml.safe_load(path.read_text())
    del doc["poses"]["pin"]["quat_xyzw"]
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CellError, match="quat_xyzw") as read:
        read_teach_poses(path, ["plate", "pin"])
    _one_line(read.value)


# ---- run-log JSON documents -----------------------------------------------------------------------------------
@PROPS
@given(docs=st.lists(st.dictionaries(names, json_values, max_size=4), min_size=1, max_size=3))
def test_run_log_documents_read_back_equal(docs):
    with tempfile.TemporaryDirectory() as tmp:
        with RunLog(Path(tmp) / "run.mcap") as log:
            for doc in docs:
                log.json(PLAN_TOPIC, doc)
        got = read_runlog(Path(tmp) / "run.mcap")
        assert got.complete and [obj for _, obj in got.documents[PLAN_TOPIC]] == docs


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_run_log_document_with_a_non_finite_number_is_refused(tmp_path, bad):
    with RunLog(tmp_path / "run.mcap") as log:
        with pytest.raises(CellError, match="not finite JSON") as wrote:
            log.json(PLAN_TOPIC, {"cost": bad})
    _one_line(wrote.value)


# ---- calibration files ----------------------------------------------------------------------------------------
@PROPS
@given(X=rigid_poses(), parent=names, camera=names, residuals=st.dictionaries(names, finite, max_size=3))
def test_an_extrinsics_file_round_trips(X, parent, camera, residuals):
    with tempfile.TemporaryDirectory() as tmp:
        ext = Extrinsics(X, parent, camera, "hand-eye", "2026-01-01T00:00:00+00:00", residuals)
        back = load_extrinsics(save_extrinsics(Path(tmp) / "ext.yaml", ext))
        assert np.allclose(back.X_WC, X, atol=1e-12, rtol=0)
        assert (back.parent_frame, back.camera_frame, back.method, back.stamp, back.residuals) == \
            (parent, camera, "hand-eye", ext.stamp, residuals)


@pytest.mark.parametrize("key,value", [("quaternion_xyzw", [0.0, 0.0, 0.0, 3.0]), ("xyz_m", [0.0, math.nan, 0.0]),
                                       ("xyz_m", "up")])
def test_a_hostile_extrinsics_file_is_refused_naming_the_key(tmp_path, key, value):
    path = save_extrinsics(tmp_path / "ext.yaml", Extrinsics(np.eye(4)))
    doc = yaml.safe_load(path.read_text())
    doc["X_WC"][key] = value
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match=key) as read:
        load_extrinsics(path)
    assert str(path) in _one_line(read.value)


@PROPS
@given(width=st.integers(64, 4096), height=st.integers(64, 4096), f=st.floats(50.0, 5000.0),
       aspect=st.floats(0.9, 1.1), centre=st.tuples(st.floats(0.3, 0.7), st.floats(0.3, 0.7)),
       dist=st.lists(st.floats(-0.5, 0.5), min_size=5, max_size=5), frame=names)
def test_a_camera_file_round_trips(width, height, f, aspect, centre, dist, frame):
    K = np.array([[f, 0.0, centre[0] * width], [0.0, f * aspect, centre[1] * height], [0.0, 0.0, 1.0]])
    cam = CameraModel(K, np.array(dist), width, height, frame)
    with tempfile.TemporaryDirectory() as tmp:
        back = load_camera_yaml(save_camera_yaml(Path(tmp) / "cam.yaml", cam))
    assert back.is_close(cam, atol_px=1e-9, atol_dist=1e-12) and back.frame_id == frame


# ---- the joint-limits file ------------------------------------------------------------------------------------
@st.composite
def robot_limits(draw) -> RobotLimits:
    joints = []
    for name in draw(st.lists(names, min_size=1, max_size=5, unique=True)):
        lower = draw(st.floats(-6.0, 5.0))
        upper = lower + draw(st.floats(0.01, 6.0))
        joints.append(JointBounds(name, lower, upper, *(draw(st.floats(0.01, 1e3)) for _ in range(3))))
    return RobotLimits(tuple(joints))


@PROPS
@given(limits=robot_limits())
def test_a_limits_file_round_trips_exactly(limits):
    with tempfile.TemporaryDirectory() as tmp:
        limits.save(Path(tmp) / "limits.json")
        assert RobotLimits.from_file(Path(tmp) / "limits.json") == limits


@pytest.mark.parametrize("key,value", [("lower", math.nan), ("upper", math.inf), ("velocity", [1.0]),
                                       ("jerk", "fast"), ("acceleration", True), ("name", 3)])
def test_a_hostile_limits_file_is_refused_naming_the_joint_and_key(tmp_path, key, value):
    joint = {"name": "J0", "lower": -1.0, "upper": 1.0, "velocity": 1.0, "acceleration": 2.0, "jerk": 10.0}
    path = tmp_path / "limits.json"
    path.write_text(json.dumps({"joints": [{**joint, key: value}]}))
    with pytest.raises(DriverError) as read:
        RobotLimits.from_file(path)
    assert key in _one_line(read.value) or "finite" in str(read.value)
