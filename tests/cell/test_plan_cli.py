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


@pytest.mark.slow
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


@pytest.mark.slow
def test_plan_summary_reports_base_arms_regrasps_and_cycle_time(capsys):
    assert main(["plan", DEMO]) == 0
    out = capsys.readouterr().out
    assert "plan solved" in out and "base block" in out
    assert "regrasp" in out and "robot cycle time" in out and "planning time" in out


@pytest.mark.slow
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


def test_driver_errors_of_every_subclass_are_one_line_reasons(capsys, monkeypatch):
    import cell.cli as cli
    from drivers.errors import ConnectionLost

    def lost(args):
        raise ConnectionLost("robot bridge of cell 'demo' lost (its liveliness token disappeared)")

    monkeypatch.setattr(cli, "cmd_info", lost)
    assert main(["info", DEMO]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == ["error: robot bridge of cell 'demo' lost (its liveliness token disappeared)"]


def test_a_failed_plan_prints_its_reason_first_on_stderr(capsys, tmp_path):
    import yaml

    from cell.demo import write_demo_cell

    path = write_demo_cell(tmp_path)
    doc = yaml.safe_load(path.read_text())
    doc["assembly"]["position_xy_m"] = [0.84, 0.58]     # the table's far corner: beyond both arms' reach
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    rc = main(["plan", str(path), "--check", "--time-limit", "5"])
    out, err = capsys.readouterr()
    assert rc == 1
    first = err.splitlines()[0]
    assert first.startswith("error: ") and len(first) > len("error: ") + 10, err


@pytest.mark.slow
def test_run_log_goes_beside_the_cell_file_wherever_the_command_runs(capsys, tmp_path, monkeypatch):
    from cell.demo import write_demo_cell

    cell_dir = tmp_path / "cell"
    cell_dir.mkdir()
    path = write_demo_cell(cell_dir)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["run", str(path), "--dry-run", "--json"]) == 0, capsys.readouterr().err
    log = Path(json.loads(capsys.readouterr().out)["run_log"])
    assert log.parent == cell_dir / "runs" and log.is_file()
    assert not (elsewhere / "runs").exists()
