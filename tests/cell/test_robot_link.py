"""The bridge the cell starts is configured from the cell file: both gripper times reach the backend."""

from __future__ import annotations

import yaml

from cell.build import Cell
from cell.demo import write_demo_cell
from cell.robot_link import bridge_argv
from drivers.bridge import backend_from_args, build_parser


def test_the_gripper_open_and_close_times_of_the_cell_reach_the_mock(tmp_path):
    path = write_demo_cell(tmp_path)
    doc = yaml.safe_load(path.read_text())
    doc["gripper"].update(open_time_s=0.15, close_time_s=0.35)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    cell = Cell.load(path)
    _, backend = backend_from_args(build_parser().parse_args(bridge_argv(cell, "mock")))
    assert (backend.gripper_open_s, backend.gripper_close_s) == (0.15, 0.35)
