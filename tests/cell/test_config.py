"""The cell file: the demo loads; bad files are rejected with a message naming the file, key and value."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from cell.build import Cell
from cell.config import load_cell
from cell.errors import CellError
from cell.teachfile import read_teach_file, write_teach_file

DEMO = Path(__file__).resolve().parents[2] / "cell" / "assets" / "demo_cell.yaml"


def test_demo_cell_loads_into_library_objects():
    cell = Cell.load(DEMO)
    assert cell.part_names == ["block", "peg"]
    assert cell.robot.nq == 15
    assert abs(cell.parts["block"].mesh.extents[0] - 0.090) < 1e-9  # mm converted to m once, at load
    assert np.allclose(cell.relative_pose()[:3, 3], [0, 0, 0.025])
    assert not cell.world.workspace().in_collision(cell.q_rest)


def write_variant(tmp_path, edit) -> Path:
    """Copy the demo cell's assets to tmp and write an edited cell file next to them."""
    assets = DEMO.parent
    for name in ("nextage_open.urdf",):
        shutil.copy(assets / name, tmp_path / name)
    shutil.copytree(assets / "parts", tmp_path / "parts")
    shutil.copytree(assets / "calibration", tmp_path / "calibration")
    doc = yaml.safe_load(DEMO.read_text())
    edit(doc)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(colour="red"), r"colour: unknown key"),
    (lambda d: d["table"].update(heigth_m=1.0), r"table.heigth_m: unknown key"),
    (lambda d: d["table"].pop("height_m"), r"table.height_m: missing"),
    (lambda d: d["parts"]["block"].update(units="inch"), r"parts.block.units"),
    (lambda d: d["parts"]["block"].update(mesh="parts/missing.stl"), r"parts.block.mesh = .*missing.stl"),
    (lambda d: d["parts"].pop("peg"), r"two or more parts; got 1"),
    (lambda d: d["robot"].update(planning_velocity_rad_s=0), r"robot.planning_velocity_rad_s"),
    (lambda d: d["parts"]["peg"]["initial_pose"].update(xyz_m=[0.4, float("nan"), 0]), r"initial_pose.xyz_m"),
    (lambda d: d.update(cell_id="my cell!"), r"cell_id"),
    (lambda d: d["robot"].update(free_torso=True), r"free_torso: true is not supported yet"),
])
def test_bad_cell_files_are_rejected_with_the_key(tmp_path, edit, message):
    path = write_variant(tmp_path, edit)
    with pytest.raises(CellError, match=message) as err:
        load_cell(path)
    assert str(path) in str(err.value)


def test_malformed_yaml(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("cell_id: demo\nrobot: [unclosed\n")
    with pytest.raises(CellError, match="not valid YAML"):
        load_cell(path)


def test_missing_file():
    with pytest.raises(CellError, match="does not exist"):
        load_cell("/nonexistent/cell.yaml")


def test_urdf_pinocchio_cannot_load(tmp_path):
    path = write_variant(tmp_path, lambda d: None)
    (tmp_path / "nextage_open.urdf").write_text("<robot name='x'><joint name='j' type='revolute'/></robot>")
    with pytest.raises(CellError, match="robot: pinocchio cannot load URDF"):
        Cell.load(path).robot


def test_open_mesh_is_repaired_or_rejected(tmp_path):
    path = write_variant(tmp_path, lambda d: None)
    box = trimesh.creation.box((50, 50, 50))
    box.update_faces(np.arange(len(box.faces)) != 0)  # one missing triangle: trimesh can fill it
    box.export(tmp_path / "parts" / "block.stl")
    assert Cell.load(path).parts["block"].mesh.is_volume
    sheet = trimesh.Trimesh(vertices=[[0, 0, 0], [50, 0, 0], [0, 50, 0]], faces=[[0, 1, 2]])
    sheet.export(tmp_path / "parts" / "block.stl")
    with pytest.raises(CellError, match="parts.block.mesh .* not a closed"):
        Cell.load(path).parts


def test_mesh_left_in_wrong_units_is_caught(tmp_path):
    path = write_variant(tmp_path, lambda d: d["parts"]["block"].update(units="m"))
    with pytest.raises(CellError, match="millimetres"):
        Cell.load(path).parts


def test_teach_file_round_trip_keeps_a_backup(tmp_path):
    X = np.eye(4)
    X[:3, 3] = [0.001, -0.002, 0.025]
    path = write_teach_file(tmp_path / "teach.yaml", X, ("block", "peg"))
    X2 = X.copy()
    X2[0, 3] = 0.0
    write_teach_file(path, X2, ("block", "peg"))
    assert np.allclose(read_teach_file(path), X2)
    assert np.allclose(read_teach_file(path.with_suffix(".yaml.bak")), X)
    path.write_text("version: 1\nX_AB: {xyz_m: [0, 0]}\n")
    with pytest.raises(CellError, match="not a readable teach file"):
        read_teach_file(path)


def test_teach_file_for_other_parts_is_refused_naming_both(tmp_path):
    path = write_teach_file(tmp_path / "teach.yaml", np.eye(4), ("block", "peg"))
    assert np.allclose(read_teach_file(path, ("block", "peg")), np.eye(4))
    with pytest.raises(CellError, match=r"'A': 'block', 'B': 'peg'.*'A': 'peg', 'B': 'block'"):
        read_teach_file(path, ("peg", "block"))


def test_teach_file_rewrite_keeps_the_old_one_readable_and_world_readable(tmp_path):
    path = write_teach_file(tmp_path / "teach.yaml", np.eye(4), ("block", "peg"))
    old = path.read_text()
    X = np.eye(4)
    X[2, 3] = 0.03
    write_teach_file(path, X, ("block", "peg"))
    assert path.with_suffix(".yaml.bak").read_text() == old        # a copy: the original stayed until replaced
    assert (path.stat().st_mode & 0o777) == 0o644
    assert np.allclose(read_teach_file(path), X)


def test_the_source_of_the_relative_pose_is_said_in_the_log_and_in_cell_info(tmp_path, caplog):
    """A missing teach file falls back to CAD with a warning naming the file; a present one is used and named."""
    from cell.info import format_info, relative_pose_info

    cell = Cell.load(write_variant(tmp_path, lambda d: None))
    with caplog.at_level("INFO", logger="cell.build"):
        X_AB = cell.relative_pose()
    assert np.allclose(X_AB[:3, 3], [0.0, 0.0, 0.025])
    assert any(r.levelname == "WARNING" and "teach.yaml does not exist" in r.getMessage() for r in caplog.records)
    assert "from CAD" in relative_pose_info(cell)["source"] and "missing" in relative_pose_info(cell)["source"]
    X = np.eye(4)
    X[:3, 3] = [0.001, -0.002, 0.026]
    write_teach_file(tmp_path / "teach.yaml", X, ("block", "peg"))
    info = relative_pose_info(cell)
    assert info["source"].startswith("from the teach file") and info["xyz_m"] == [0.001, -0.002, 0.026]
    assert "X_AB    from the teach file" in format_info({**cell_info_stub(), "relative_pose": info})


def cell_info_stub() -> dict:
    return {"cell_id": "c", "robot": {"joints": [], "arms": {}, "planning_velocity_rad_s": 1,
                                      "planning_acceleration_rad_s2": 1},
            "gripper": {"max_opening_m": 0.08}, "table": {"height_m": 0, "x_range_m": [0, 1], "y_range_m": [0, 1]},
            "assembly_position_xy_m": [0, 0], "regrasp_positions_xy_m": [], "regrasp_yaws": 1, "parts": {}}
