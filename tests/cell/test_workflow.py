"""End to end: recorded MCAP → perception → planner → timing → mock bridge over zenoh, and its faults.

The mock bridge runs as a separate process on a free loopback port; the parts' final poses are computed from
the joint states the mock reported at each gripper event (a part moves with the hand between close and open).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import yaml

from cell.build import Cell
from cell.demo import RECORDINGS, write_demo_cell
from cell.robot_link import bridge_process, connect_driver
from cell.runlog import RunLog, read_runlog
from cell.vision import open_source, teach
from cell.workflow import run_cell
from perception.parts import pose_error
from tests.cell.run_replay import replay_part_poses

TIME_FACTOR = 10.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    cell = Cell.load(write_demo_cell(out))
    taught = teach(cell, open_source(cell, RECORDINGS / "teach.mcap"))
    return cell, taught, out


@pytest.fixture(scope="module")
def demo_run(demo):
    cell, taught, out = demo
    log_path = out / "run.mcap"
    with RunLog(log_path) as log, bridge_process(cell, "mock", time_factor=TIME_FACTOR) as proc:
        with connect_driver(cell, proc=proc) as driver:
            outcome = run_cell(cell, driver, runlog=log, scene=open_source(cell, RECORDINGS / "scene_regrasp.mcap"),
                               X_AB=taught.X_AB, time_factor=TIME_FACTOR)
    return outcome, log_path


@pytest.mark.slow
def test_demo_run_assembles_the_parts(demo, demo_run):
    cell, taught, _ = demo
    outcome, _ = demo_run
    assert outcome.status == "done", outcome.message
    assert outcome.plan.base == "block"
    assert any(p.regrasps >= 1 for p in outcome.plan.parts.values())
    final = replay_part_poses(cell, outcome)
    X_WA_goal = outcome.plan.final_poses["block"]
    expected = {"block": X_WA_goal, "peg": X_WA_goal @ taught.X_AB}
    for name, X in expected.items():
        dt, dr = pose_error(final[name], X)
        assert dt < 1e-3 and dr < 0.5, (name, dt, dr)
    # the block really stands at the assembly position on the table
    assert np.allclose(X_WA_goal[:2, 3], cell.config.assembly.position_xy_m, atol=1e-6)
    assert abs(X_WA_goal[2, 3] - cell.config.table.height_m) < 1e-6


@pytest.mark.slow
def test_run_log_reads_back_with_every_stage(demo_run):
    _, log_path = demo_run
    log = read_runlog(log_path)
    for stage in ("perceive", "plan", "execute", "gripper", "done"):
        assert stage in log.stages, (stage, log.stages)
    assert log.complete
    assert log.last_plan["status"] == "solved"
    assert log.topics["/robot/trajectory"] == log.topics["/robot/trajectory_reply"] >= 10
    assert log.topics["/robot/gripper"] == 6
    assert log.topics["/robot/joint_states"] > 50
    assert log.last("/perception/poses")["peg"]["found"]


@pytest.mark.slow
def test_missing_part_gives_part_not_found_and_no_motion(demo):
    cell, taught, out = demo
    with bridge_process(cell, "mock", time_factor=TIME_FACTOR) as proc:
        with connect_driver(cell, proc=proc) as driver:
            before = driver.state().positions.copy()
            outcome = run_cell(cell, driver, scene=open_source(cell, RECORDINGS / "scene_no_peg.mcap"),
                               X_AB=taught.X_AB, time_factor=TIME_FACTOR)
            time.sleep(0.1)
            after = driver.state().positions
    assert outcome.status == "failed" and outcome.stage == "perceive"
    assert "peg" in outcome.message and "not found" in outcome.message
    assert np.array_equal(before, after)


@pytest.mark.slow
def test_killing_the_bridge_mid_run_is_reported_and_the_log_is_complete_up_to_it(demo):
    cell, taught, out = demo
    log_path = out / "killed.mcap"
    with RunLog(log_path) as log, bridge_process(cell, "mock", time_factor=2.0) as proc:
        with connect_driver(cell, proc=proc) as driver:
            def kill_when_executing():
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    state = driver.last_state
                    if state is not None and state.executing:
                        time.sleep(0.3)
                        proc.kill()
                        return
                    time.sleep(0.01)
            killer = threading.Thread(target=kill_when_executing, daemon=True)
            killer.start()
            outcome = run_cell(cell, driver, runlog=log, X_AB=taught.X_AB, time_factor=2.0)
            killer.join(timeout=5)
    assert outcome.status in ("fault", "stopped"), outcome.message
    assert outcome.stage == "execute"
    assert outcome.report.failed_step is not None
    story = read_runlog(log_path)
    assert "abort" in story.stages and "plan" in story.stages


@pytest.mark.slow
def test_replay_counts_the_planned_steps_of_a_real_run(demo_run):
    outcome, log_path = demo_run
    from cell.replay import format_story, replay_story

    story = replay_story(log_path)
    timed = outcome.plan.timed
    assert story[-1]["data"]["planned_steps"] == len(timed["motions"]) + len(timed["gripper_events"])
    assert "planned steps ?" not in format_story(story)


@pytest.mark.slow
def test_saved_plan_without_a_source_is_checked_against_the_cell_files_initial_poses(demo, demo_run, tmp_path):
    cell, taught, out = demo
    outcome, _ = demo_run
    plan_file = tmp_path / "plan.json"
    outcome.plan.save(plan_file)
    # the parts stand where the cell file says (the plan was made from a scene showing them there): accepted
    same = run_cell(cell, None, plan_file=plan_file, dry_run=True)
    assert same.status == "planned", same.message
    # the cell file now puts the peg 3 cm further: nothing perceived, so the cell file's pose is what is compared
    doc = yaml.safe_load(cell.path.read_text())
    doc["parts"]["peg"]["initial_pose"]["xyz_m"][0] += 0.03
    moved_path = tmp_path / "moved_cell.yaml"
    moved_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    moved = run_cell(Cell.load(moved_path), None, plan_file=plan_file, dry_run=True)
    assert moved.status == "refused" and moved.stage == "plan"
    assert "peg" in moved.message and "nothing perceived" in moved.message and "mm" in moved.message
