"""End to end in physics: `cell demo --backend sim` teaches, perceives, plans, executes in MuJoCo, re-perceives
and checks the assembled pair; a part nudged 2 cm before its pick is re-planned around; a slipping grasp is
reported, never "assembled". The physics' own relative pose (sim-only key) is the independent judge."""

from __future__ import annotations

import json
import subprocess
import sys

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from cell.demo_sim import sim_demo
from tests.conftest import REPO

pytestmark = pytest.mark.slow


def _physics_ok(s: dict) -> bool:
    return s["physics_relative_pose_error_mm"] <= 2.0 and s["physics_relative_pose_error_deg"] <= 2.0


def _closed_loop_records(log) -> list[dict]:
    """The /cell/closed_loop messages of a run log, each checked against the JSON schema stored in the file."""
    out = []
    with open(log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=["/cell/closed_loop"]):
            value = json.loads(message.data)
            jsonschema.Draft202012Validator(json.loads(schema.data)).validate(value)
            out.append(value)
    return out


def test_cell_demo_backend_sim_assembles(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "cell.cli", "demo", "--backend", "sim", "--json",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert s["status"] == "assembled", s["message"]
    assert _physics_ok(s), s
    assert s["closed_loop"]["assembled_error_mm"] <= 2.0
    assert s["closed_loop"]["looks"] >= 6                      # 3 picks and 3 lifts were looked at
    assert {"left_hand-peg", "block-right_hand"} <= set(s["sim_contacts_begun"])
    with open(tmp_path / "run.mcap", "rb") as f:     # taught on images of the sim, not the recording
        teach = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/cell/teach"])]
    assert teach and teach[0]["info"]["source"].startswith("sim:"), teach
    records = _closed_loop_records(tmp_path / "run.mcap")
    assert [r["checkpoint"] for r in records if "checkpoint" in r].count("pick") >= 3
    assert records[-1]["checkpoint"] == "assembled" and records[-1]["status"] == "assembled"


def test_nudged_part_is_replanned_and_still_assembles(tmp_path):
    s = sim_demo(tmp_path, quiet=True, faults=("nudge=block@0,-0.02@0",))
    replans = s["closed_loop"]["replans"]
    assert replans and replans[0]["status"] == "solved"
    assert replans[0]["reason"].startswith("block is 20.")     # 20 mm from where the plan expects it
    seen = np.asarray(replans[0]["initial_poses"]["block"])
    assert abs(seen[1, 3] - (-0.27)) < 0.002                   # seen where the nudge put it (-0.25 - 0.02)
    assert _physics_ok(s), s                                   # physically assembled
    # the camera's measurement of the pair was once 3.5 mm off (physics 0.3 mm) in ~10 runs: either verdict
    assert s["status"] in ("assembled", "assembled_out_of_tolerance"), s["message"]


def test_slipping_grasp_is_reported_not_assembled(tmp_path):
    s = sim_demo(tmp_path, quiet=True, faults=("friction=0.03",))
    assert s["status"] == "slipped", s["message"]
    assert "grasp slipped: after the lift" in s["message"]
    assert s["physics_relative_pose_error_mm"] > 10.0          # and indeed the physics did not assemble it
