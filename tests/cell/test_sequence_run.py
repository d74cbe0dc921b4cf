"""The three-part demo end to end (issue 20): plan the order, time, check and execute on the mock bridge (a
separate process over zenoh on loopback); the parts' final poses come from the joint states the mock reported at
the gripper events, and the run log holds the sequence report."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cell.build import Cell
from cell.robot_link import bridge_process, connect_driver
from cell.runlog import PLAN_TOPIC, RunLog, read_runlog
from cell.workflow import run_cell
from perception.parts import pose_error
from planner.robot import Arm
from tests.conftest import ASSETS

TIME_FACTOR = 20.0


def grasped_part(cell: Cell, poses: dict[str, np.ndarray], X_WG: np.ndarray, free: set[str]) -> str:
    """The free part whose surface is nearest the TCP (the fingers close on it)."""
    def distance(name: str) -> float:
        X = poses[name]
        p = np.linalg.inv(X) @ np.append(X_WG[:3, 3], 1.0)
        _, d, _ = cell.parts[name].mesh.nearest.on_surface(p[None, :3])
        return float(d[0])
    return min(sorted(free), key=distance)


def replay_part_poses(cell: Cell, outcome) -> dict[str, np.ndarray]:
    """Part poses after the run, from the reported joint states at the gripper events only."""
    robot = cell.robot
    poses = {k: np.asarray(v) for k, v in outcome.plan.initial_poses.items()}
    held: dict[str, tuple[str, np.ndarray]] = {}
    for event in outcome.report.states_at_gripper:
        q = robot.q_from_named(dict(zip(event["names"], event["positions"])), base=cell.q_rest)
        arm = Arm(event["arm"])
        X_WG = robot.fk_tcp(arm, q)
        if event["command"] == "close":
            part = grasped_part(cell, poses, X_WG, set(poses) - {p for p, _ in held.values()})
            held[arm.value] = (part, np.linalg.inv(X_WG) @ poses[part])
        elif arm.value in held:
            part, X_GP = held.pop(arm.value)
            poses[part] = X_WG @ X_GP
    return poses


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
