"""Hostile or careless cell files: every bad key gives a one-line reason naming it, fast, without a traceback."""

from __future__ import annotations

import time

import pytest
import yaml

from cell import control as c
from cell.cli import main
from cell.demo import write_demo_cell
from cell.errors import CellError


@pytest.fixture(scope="module")
def demo_doc(tmp_path_factory) -> dict:
    return yaml.safe_load(write_demo_cell(tmp_path_factory.mktemp("demo"), 7447).read_text())


def _set(doc: dict, dotted: str, value) -> dict:
    out = yaml.safe_load(yaml.safe_dump(doc))
    node = out
    *head, last = dotted.split(".")
    for k in head:
        node = node.setdefault(k, {})
    node[last] = value
    return out


CASES = [
    ("planning.seed", 2**70, "planning.seed"), ("planning.seed", -1, "planning.seed"),
    ("planning.grasp.seed", 2**40, "planning.grasp.seed"),
    ("assembly.retract_distance_m", 1e9, "assembly.retract_distance_m"),
    ("planning.grasp.hand_rotations", 10**9, "planning.grasp.hand_rotations"),
    ("regrasp.yaw_count", 10**9, "regrasp.yaw_count"),
    ("timing.control_rate_hz", 1e9, "timing.control_rate_hz"),
    ("timing.control_rate_hz", 5, "timing.control_rate_hz"),
    ("table.x_range_m", [0.85, 0.15], "table.x_range_m"), ("table.y_range_m", [0.2, 0.2], "table.y_range_m"),
    ("table.height_m", float("nan"), "table.height_m"), ("table.thickness_m", float("inf"), "table.thickness_m"),
    ("gripper.max_opening_m", float("nan"), "gripper.max_opening_m"),
    ("robot.planning_velocity_rad_s", float("inf"), "robot.planning_velocity_rad_s"),
    ("parts.peg.mesh", "x" * 5000, "mesh"),
    ("driver.zenoh.config_file", "z.json5", "bridge_config_file"),
]


@pytest.mark.parametrize("key,value,named", CASES, ids=[f"{k}={str(v)[:12]}" for k, v, _ in CASES])
def test_a_bad_key_is_refused_in_one_line_naming_it(demo_doc, tmp_path, capsys, key, value, named):
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(_set(demo_doc, key, value)))
    t0 = time.monotonic()
    assert main(["info", str(path)]) == 2
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err
    first = err.splitlines()[0]
    assert first.startswith("error: ") and named in first, err
    assert "Traceback" not in err and len(first) < 400


def test_unusable_cache_dir_is_refused(demo_doc, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(_set(demo_doc, "planning.cache_dir", str(blocker))))
    assert main(["info", str(path)]) == 2
    assert "planning.cache_dir" in capsys.readouterr().err.splitlines()[0]


def test_a_binary_cell_file_is_refused_in_one_line(tmp_path, capsys):
    path = tmp_path / "cell.yaml"
    path.write_bytes(bytes(range(256)) * 4)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(path) in err.splitlines()[0] and "Traceback" not in err


@pytest.mark.parametrize("body", [{"dry_run": "yes"}, {"version": "1"}, {"dry_run": 1}, {"time_limit_s": "5"}])
def test_control_requests_do_not_coerce(body):
    import json
    with pytest.raises(CellError, match="invalid RunRequest"):
        c.decode(c.RunRequest, json.dumps({"version": 1, **body}).encode())


@pytest.mark.parametrize("arm_edit,phrase", [
    ({"tip_link": "LARM_JOINT5_Link"}, "not one serial chain"),
    ({"joints": ["RARM_JOINT0", "LARM_JOINT1", "RARM_JOINT2", "RARM_JOINT3", "RARM_JOINT4", "RARM_JOINT5"]},
     "not one serial chain"),
    ({"tip_link": "no_such_link"}, "no_such_link"),
])
def test_an_arm_that_is_not_one_serial_chain_to_its_tip_is_refused(demo_doc, tmp_path, arm_edit, phrase):
    from cell.build import Cell
    doc = yaml.safe_load(yaml.safe_dump(demo_doc))
    doc["robot"]["arms"]["right"].update(arm_edit)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CellError, match=phrase) as exc:
        Cell.load(path).robot
    assert "right" in str(exc.value)


def test_a_mesh_with_nan_vertices_is_refused_not_repaired(tmp_path):
    import numpy as np
    import trimesh

    from cell.build import load_part_model
    box = trimesh.creation.box((0.02, 0.02, 0.02))
    v = box.vertices.copy()
    v[0] = np.nan
    trimesh.Trimesh(v, box.faces, process=False).export(tmp_path / "nan.stl")
    with pytest.raises(CellError, match="parts.peg.mesh.*NaN"):
        load_part_model("peg", tmp_path / "nan.stl", 1.0, None, None, None)


def test_a_huge_mesh_is_refused_at_once_with_what_to_do(tmp_path):
    import trimesh

    from cell.build import MAX_MESH_FACES, load_part_model
    sphere = trimesh.creation.icosphere(subdivisions=7, radius=0.02)          # 327,680 triangles
    assert len(sphere.faces) > MAX_MESH_FACES
    sphere.export(tmp_path / "big.stl")
    t0 = time.monotonic()
    with pytest.raises(CellError, match="decimate"):
        load_part_model("peg", tmp_path / "big.stl", 1.0, None, None, None)
    assert time.monotonic() - t0 < 10


def test_a_teach_file_that_is_a_folder_is_refused(tmp_path):
    import numpy as np

    from cell.teachfile import write_teach_file
    with pytest.raises(CellError, match="is a folder"):
        write_teach_file(tmp_path, np.eye(4), ("block", "peg"))


@pytest.mark.parametrize("flag", ["--png", "--out"])
def test_plan_outputs_that_are_folders_are_refused_before_planning(tmp_path, capsys, flag):
    from cell.demo import DEMO_CELL
    t0 = time.monotonic()
    assert main(["plan", str(DEMO_CELL), flag, str(tmp_path)]) == 2
    assert time.monotonic() - t0 < 5
    assert "is a folder" in capsys.readouterr().err.splitlines()[0]


@pytest.mark.parametrize("reader", ["camera", "extrinsics"])
def test_binary_camera_and_extrinsics_files_are_refused_in_one_line(tmp_path, reader):
    from calibration.errors import CalibrationError
    from calibration.files import read_yaml_mapping
    path = tmp_path / "file.yaml"
    path.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(CalibrationError, match=f"{reader} file .* cannot be read as YAML text"):
        read_yaml_mapping(path, reader)
    with pytest.raises(CalibrationError, match="cannot be read"):
        read_yaml_mapping(tmp_path, reader)                               # a folder


def test_control_commands_act_only_on_their_exact_key_with_a_payload():
    from types import SimpleNamespace

    from cell.service import _command_payload
    import zenoh
    key = "cell/demo/control/run"
    # what the handler reads of a query: its key expression and its payload (zenoh bytes)
    q = lambda k, p: SimpleNamespace(key_expr=k, payload=None if p is None else zenoh.ZBytes(p))  # noqa: E731
    assert _command_payload(q(key, b'{"version": 1}'), key) == (b'{"version": 1}', "")
    for query in (q("cell/demo/**", None), q("cell/demo/**", b'{"version": 1}'), q(key, None), q(key, b""),
                  q(key, b"x" * (1 << 20))):
        payload, why = _command_payload(query, key)
        assert payload is None and why


def test_a_megabyte_source_path_is_refused_by_the_schema():
    import json
    with pytest.raises(CellError, match="source"):
        c.decode(c.TeachRequest, json.dumps({"version": 1, "source": "/" + "a" * (1 << 20)}).encode())
