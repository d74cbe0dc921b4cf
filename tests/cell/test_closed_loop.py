"""Closed-loop execution without physics: the mock bridge with kinematic parts, the synthetic camera rendering
them, a nudged part re-planned around, a part shifted in the hand reported as a slipped grasp; and the
checkpoints cut from a demo plan."""

from __future__ import annotations

import numpy as np
import pytest

from cell.build import Cell
from cell.closed_loop import chunks, expected_rest_poses, open_widths
from perception.parts import pose_error
from cell.demo import write_demo_cell
from cell.execute import plan_steps
from cell.planning import plan_cell, time_and_check
from cell.robot_link import bridge_process, connect_driver
from cell.sim_cell import SimCamera, observer
from cell.workflow import run_cell
from planner.plan import SegmentKind

MOCK_TIME_FACTOR = 8.0


@pytest.fixture(scope="module")
def cell(tmp_path_factory) -> Cell:
    return Cell.load(write_demo_cell(tmp_path_factory.mktemp("loop")))


@pytest.fixture(scope="module")
def planned(cell):
    plan = plan_cell(cell)
    assert plan.solved, plan.reason
    timed, _ = time_and_check(cell, plan)
    return plan, timed


@pytest.mark.slow
def test_checkpoints_before_each_pick_and_after_each_lift(planned):
    plan, timed = planned
    cut = chunks(plan, timed)
    picks = [c for c in cut if c.before == "pick"]
    lifts = [c for c in cut if c.before == "lift"]
    approaches = [i for i, s in enumerate(plan.segments) if s.kind is SegmentKind.APPROACH]
    assert [c.segment for c in picks] == approaches                 # one look per pick, the first of each part too
    assert len(lifts) == len(picks)
    steps = plan_steps(timed)
    assert cut[0].start == 0 and cut[-1].end == len(steps)
    assert all(a.end == b.start for a, b in zip(cut, cut[1:]))      # nothing skipped, nothing run twice
    widths = open_widths(plan, steps, 0, len(steps))
    opens = [i for i, (k, o) in enumerate(steps) if k == "gripper" and o.command.value == "open"]
    assert sorted(widths) == opens and all(0 < w <= 0.085 for w in widths.values())


@pytest.mark.slow
def test_expected_poses_follow_the_placements(cell, planned):
    plan, _ = planned
    last = len(plan.segments)
    poses = expected_rest_poses(cell, plan, last)
    for name, X in plan.final_poses.items():
        dt, dr = pose_error(poses[name], X)
        assert dt < 1e-6 and dr < 1e-4, name
    assert all(np.array_equal(expected_rest_poses(cell, plan, 0)[n], plan.initial_poses[n]) for n in cell.part_names)


def _run(cell, tmp_path, fault: str):
    with bridge_process(cell, "mock", time_factor=MOCK_TIME_FACTOR, log_path=tmp_path / "bridge.log",
                        faults=(fault,), parts=True) as proc:
        driver = connect_driver(cell, timeout_s=60.0, proc=proc)      # a loaded CI machine starts slowly
        with driver, observer(cell) as obs:
            camera = SimCamera(cell, obs)
            out = run_cell(cell, driver, scene=camera.source(3), time_factor=MOCK_TIME_FACTOR, look=camera.source)
            truth, _ = obs.part_poses()
    return out, truth


@pytest.mark.slow
def test_nudged_part_is_replanned_on_the_mock(cell, tmp_path):
    out, truth = _run(cell, tmp_path, "nudge=block@0,-0.02@0")   # as the first trajectory starts
    loop = out.summary["closed_loop"]
    assert len(loop["replans"]) == 1 and loop["replans"][0]["reason"].startswith("block is 20.")
    a, b = cell.part_names
    dt, dr = pose_error(cell.relative_pose(), np.linalg.inv(truth[a]) @ truth[b])
    # a kinematic world assembles to within the error of the perception the re-plan started from
    assert dt < 1e-3 and dr < 0.5
    assert out.status == "assembled", out.message
    assert loop["assembled_error_mm"] < 1.5 and loop["assembled_error_deg"] < 1.0    # the camera agrees


@pytest.mark.slow
def test_part_shifted_in_the_hand_is_a_slipped_grasp(cell, tmp_path):
    out, _ = _run(cell, tmp_path, "nudge=block@0,0.02@2")       # as the lift (3rd trajectory) starts
    assert out.status == "slipped" and out.stage == "lift", out.message
    assert "block is 20." in out.message and "right hand" in out.message


class _StandingRobot:
    """A robot that stands at one joint state (all `_check_hand` asks of the driver)."""

    def __init__(self, cell, q):
        from drivers.base import RobotState

        names = tuple(cell.robot.joint_names)
        self._state = RobotState(names, np.array([q[cell.robot.q_index(n)] for n in names]), np.zeros(len(names)))

    def state(self):
        return self._state


@pytest.mark.slow
def test_part_hidden_in_the_hand_is_looked_for_on_the_table(cell, planned):
    """After a lift the hand may hide every marker of the part: seen on the table it slipped, seen nowhere it is
    taken as held (both decided on rendered images through the real perception)."""
    from cell.closed_loop import ClosedLoop
    from cell.vision import synthetic_camera, synthetic_scene
    from perception.sources import SyntheticSource

    plan, _ = planned
    lift = next(i for i, s in enumerate(plan.segments) if s.kind is SegmentKind.LIFT)
    seg = plan.segments[lift]
    others = {n: X for n, X in cell.initial_poses().items() if n != seg.part}
    views = {"nowhere": others, "on the table": cell.initial_poses()}
    for where, poses in views.items():
        hidden_first = iter([others, poses])       # the look in the hand sees nothing of the part

        def look(n, it=hidden_first):
            scene = synthetic_scene(cell, next(it))
            return SyntheticSource(synthetic_camera(cell, seed=3), lambda i: scene, n)

        loop = ClosedLoop(cell, _StandingRobot(cell, np.asarray(seg.path[-1])), None, look, cell.relative_pose(),
                          lambda *a, **k: None)
        why = loop._check_hand(plan, lift)
        assert loop.looks[-1]["seen_in_hand"] is False
        if where == "nowhere":
            assert why is None
        else:
            assert why is not None and why.startswith(f"grasp slipped: after the lift by the {seg.arm.value} arm "
                                                      f"{seg.part} is still on the table"), why
