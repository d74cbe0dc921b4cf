"""The three-part demo end to end (issue 20): plan the order, time, check and execute on the mock bridge (a
separate process over zenoh on loopback); the parts' final poses come from the joint states the mock reported at
the gripper events, and the run log holds the sequence report."""

from __future__ import annotations

from pathlib import Path

import pytest

from cell.build import Cell
from cell.robot_link import bridge_process, connect_driver
from cell.runlog import PLAN_TOPIC, RunLog, read_runlog
from cell.workflow import run_cell
from perception.parts import pose_error
from tests.cell.run_replay import replay_part_poses
from tests.conftest import ASSETS

TIME_FACTOR = 20.0


@pytest.mark.slow
def test_three_part_demo_executes_on_the_mock(tmp_path):
    cell = Cell.load(ASSETS / "demo_cell_3parts.yaml")
    log_path = tmp_path / "run.mcap"
    with RunLog(log_path) as log, bridge_process(cell, "mock", time_factor=TIME_FACTOR) as proc:
        with connect_driver(cell, proc=proc) as driver:
            outcome = run_cell(cell, driver, runlog=log, time_factor=TIME_FACTOR)
    assert outcome.status == "done", outcome.message
    assert outcome.plan.sequence["order"] == ["plate", "spacer", "pin"]
    assert outcome.summary["sequence"]["order"] == ["plate", "spacer", "pin"]
    final = replay_part_poses(cell, outcome)
    X_W1 = outcome.plan.final_poses["plate"]
    for name, X_1P in cell.assembled_poses().items():
        dt, dr = pose_error(final[name], X_W1 @ X_1P)
        assert dt < 1e-3 and dr < 0.5, (name, dt, dr)
    # the run log's plan carries the sequence report: the order, and the order the pin's head rules out
    log = read_runlog(log_path)
    assert log.complete and "done" in log.stages
    assert log.topics["/robot/gripper"] == 2 * sum(1 + p.regrasps for p in outcome.plan.parts.values())
    logged = log.last(PLAN_TOPIC)
    assert logged["sequence"]["order"] == ["plate", "spacer", "pin"]
    # the storyboard renders the N-part plan
    from cell.pictures import plan_storyboard
    png = plan_storyboard(cell, outcome.plan, tmp_path / "story.png")
    assert Path(png).stat().st_size > 50_000
    assert any(r["order"] == ["plate", "pin", "spacer"] for r in logged["sequence"]["rejected"])
