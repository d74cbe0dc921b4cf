"""Issue 12: `cell plan` prints a result for every outcome (exit 0 solved, 1 infeasible/timeout, 2 bad input)
and `--png` draws the blocking situation of a failure."""

from __future__ import annotations

import json
import sys

import pytest
import yaml

from cell.cli import main
from tests.conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
from make_catalogue import write_catalogue  # noqa: E402


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    out = tmp_path_factory.mktemp("outcomes")
    return {c.name: c.cell for c in write_catalogue(out, ["too_wide", "out_of_reach"])}, out


@pytest.mark.slow
def test_no_grasp_in_the_stroke_is_infeasible_with_json_and_a_failure_picture(cells, capsys):
    paths, out = cells
    png = out / "too_wide.png"
    assert main(["plan", str(paths["too_wide"]), "--json", "--png", str(png)]) == 1
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["summary"]["status"] == "infeasible"
    assert "no grasp fits the gripper" in doc["summary"]["reason"] and "stroke" in doc["summary"]["reason"]
    assert doc["plan"]["blocker"]["part"] == "b"
    assert captured.err.startswith("error: infeasible: b: no grasp fits the gripper")
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unreachable_part_names_the_part_the_pose_the_arms_and_the_counts(cells, capsys):
    paths, _ = cells
    assert main(["plan", str(paths["out_of_reach"]), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    reason = doc["summary"]["reason"]
    assert reason.startswith("peg: at its start pose no grasp is reachable by either arm")
    assert "/442 grasps" in reason and "beyond the" in reason and "arm's reach" in reason
    blocker = doc["plan"]["blocker"]
    assert blocker["pose"] == "start" and set(blocker["arms"]) == {"right", "left"}
    # decided before any motion was planned
    assert doc["plan"]["segments"] == [] and not doc["plan"]["stats"].get("motion_queries")


def test_bad_cell_file_prints_an_invalid_input_result_and_exits_2(cells, tmp_path, capsys):
    paths, _ = cells
    raw = yaml.safe_load(paths["too_wide"].read_text())
    raw["parts"]["b"]["mesh"] = str(tmp_path / "missing.stl")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(raw))
    assert main(["plan", str(bad), "--json"]) == 2
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert doc["summary"]["status"] == "invalid_input" and "missing.stl" in doc["summary"]["reason"]
    assert captured.err.startswith("error: ")
