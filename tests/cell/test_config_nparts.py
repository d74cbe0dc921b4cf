"""Cell files with three or more parts (issue 20): assembly.poses, the N-part teach file, clear errors; the
two-part files read as before."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from cell.build import Cell
from cell.errors import CellError
from cell.teachfile import read_teach_poses, write_teach_poses

ASSETS = Path(__file__).resolve().parents[2] / "cell" / "assets"
DEMO3 = ASSETS / "demo_cell_3parts.yaml"


def write_variant(tmp_path, edit) -> Path:
    shutil.copy(ASSETS / "nextage_open.urdf", tmp_path / "nextage_open.urdf")
    shutil.copytree(ASSETS / "parts3", tmp_path / "parts3")
    doc = yaml.safe_load(DEMO3.read_text())
    edit(doc)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))   # the first part stays first
    return path


def test_three_part_cell_loads_with_every_assembled_pose():
    cell = Cell.load(DEMO3)
    assert cell.part_names == ["plate", "spacer", "pin"]
    poses = cell.assembled_poses()
    assert list(poses) == ["plate", "spacer", "pin"]
    np.testing.assert_allclose(poses["plate"], np.eye(4))
    np.testing.assert_allclose(poses["spacer"][:3, 3], [0, 0, 0.035])
    np.testing.assert_allclose(poses["pin"][:3, 3], [0, 0, 0.010])


def test_two_part_cell_gives_its_relative_pose_as_the_assembled_poses():
    cell = Cell.load(ASSETS / "demo_cell.yaml")
    poses = cell.assembled_poses()
    np.testing.assert_allclose(poses["block"], np.eye(4))
    np.testing.assert_allclose(poses["peg"], cell.relative_pose())


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["assembly"]["poses"].update(bolt={"xyz_m": [0, 0, 0]}), r"names unknown part\(s\) \['bolt'\]"),
    (lambda d: d["assembly"]["poses"].update(plate={"xyz_m": [0, 0, 0.01]}), r"poses.plate: the first part"),
    (lambda d: d["assembly"].update(relative_pose={"xyz_m": [0, 0, 0.01]}), r"relative_pose is for two parts"),
])
def test_bad_three_part_files_are_rejected_with_the_key(tmp_path, edit, message):
    with pytest.raises(CellError, match=message):
        Cell.load(write_variant(tmp_path, edit))


def test_a_part_without_an_assembled_pose_is_named(tmp_path):
    cell = Cell.load(write_variant(tmp_path, lambda d: d["assembly"]["poses"].pop("pin")))
    with pytest.raises(CellError, match=r"no pose for part\(s\) \['pin'\]"):
        cell.assembled_poses()


def test_n_part_teach_file_round_trip_and_wins_over_cad(tmp_path):
    path = write_variant(tmp_path, lambda d: d["assembly"].update(teach_file="teach3.yaml"))
    cell = Cell.load(path)
    taught = cell.assembled_poses()
    taught["pin"] = taught["pin"].copy()
    taught["pin"][2, 3] += 0.0005
    write_teach_poses(tmp_path / "teach3.yaml", taught, {"frames_used": 9})
    again = cell.assembled_poses()
    np.testing.assert_allclose(again["pin"], taught["pin"], atol=1e-12)
    with pytest.raises(CellError, match=r"teach file is for parts \['plate', 'spacer', 'pin'\]"):
        read_teach_poses(tmp_path / "teach3.yaml", ("plate", "pin", "spacer"))
    (tmp_path / "teach3.yaml").write_text("version: 1\nX_AB: {}\n")
    with pytest.raises(CellError, match="reads version 2"):
        cell.assembled_poses()
