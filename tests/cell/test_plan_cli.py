"""`cell plan` / `cell candidates` / `cell info` on the demo cell, as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cell.cli import main
from planner.plan import PlanResult
from planner.trajectory import TimedPlan

DEMO = str(Path(__file__).resolve().parents[2] / "cell" / "assets" / "demo_cell.yaml")


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan")
    return out


def test_plan_check_json_includes_timed_trajectories_that_pass_the_validator(planned, capsys):
    plan_path = planned / "plan.json"
    png = planned / "story.png"
    assert main(["plan", DEMO, "--check", "--json", "--out", str(plan_path), "--png", str(png)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["summary"]["status"] == "solved"
    assert doc["summary"]["check"] == "passed"
    timed = TimedPlan.from_dict(doc["plan"]["timed"])
    assert timed.cycle_time_s == pytest.approx(doc["summary"]["cycle_time_s"], abs=0.01)
    # every motion segment of the plan is timed, every gripper action has an event
    assert len(timed.motions) == len(doc["plan"]["segments"])
    assert len(timed.gripper_events) == sum(s["gripper_after"] is not None for s in doc["plan"]["segments"])
    assert PlanResult.load(plan_path).solved
    assert png.stat().st_size > 10_000


def test_plan_summary_reports_base_arms_regrasps_and_cycle_time(capsys):
    assert main(["plan", DEMO]) == 0
    out = capsys.readouterr().out
    assert "plan solved" in out and "base block" in out
    assert "regrasp" in out and "robot cycle time" in out and "planning time" in out


def test_candidates_table_and_json(capsys, tmp_path):
    assert main(["candidates", DEMO, "--png", str(tmp_path / "c.png")]) == 0
    out = capsys.readouterr().out
    assert "accepted" in out and "unstable" in out and "collides with the table" in out
    assert (tmp_path / "c.png").stat().st_size > 5_000
    assert main(["candidates", DEMO, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    verdicts = {c["reason"] for c in report["candidates"]}
    assert {"accepted", "unstable", "collides_with_table"} <= verdicts


def test_info_and_bad_file_exit_codes(capsys, tmp_path):
    assert main(["info", DEMO]) == 0
    assert "stable placements" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("cell_id: x\n")
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "robot: missing" in err
