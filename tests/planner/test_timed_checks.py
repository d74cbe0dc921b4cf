"""Timed-sample checks in the search (a covering subset of the samples); answers and motions kept per scene."""

from __future__ import annotations

import numpy as np
import pytest

from planner.plan import MotionSegment, SegmentKind
from planner.plan_timing import covering_samples, first_collision
from planner.problem import PlannerOptions
from planner.realize import MotionFailed, PathRealizer
from planner.robot import Arm
from planner.trajectory import PathKind, TimedTrajectory
from tests.conftest import TABLE_HEIGHT_M
from tests.planner.test_collision import hand_down, solve

GAP = 1.0 / 200.0     # the demo's velocity cap (rad/s) over its control rate (Hz)


def _random_walk(rng: np.random.Generator, n: int) -> np.ndarray:
    """A 6-joint sample polyline whose steps range from standing still to a bit over the gap."""
    speed = rng.choice([0.0, 0.05, 0.3, 1.0, 1.2], size=n - 1) * GAP
    steps = rng.normal(size=(n - 1, 6))
    steps *= (speed / np.abs(steps).max(axis=1))[:, None]
    return np.concatenate([np.zeros((1, 6)), np.cumsum(steps, axis=0)])


def test_covering_samples_leave_no_configuration_farther_than_half_the_gap():
    """Brute force: points every 1/20 of every step of the polyline are within gap/2 (L-inf) of a checked sample,
    except inside a step longer than the gap, whose two ends are both checked (as with every sample checked)."""
    rng = np.random.default_rng(3)
    for _ in range(40):
        q = _random_walk(rng, int(rng.integers(2, 300)))
        picked = covering_samples(q, GAP)
        assert picked[0] == 0 and picked[-1] == len(q) - 1 and np.all(np.diff(picked) > 0)
        checked = q[picked]
        for a, b, i in zip(q[:-1], q[1:], range(len(q) - 1)):
            if np.abs(b - a).max() > GAP * (1 + 1e-9):
                assert i in picked and i + 1 in picked
                continue
            pts = a + np.linspace(0.0, 1.0, 21)[:, None] * (b - a)
            far = np.abs(pts[:, None, :] - checked[None]).max(axis=2).min(axis=1)
            assert far.max() <= GAP / 2 + 1e-12


def test_slow_samples_are_mostly_skipped():
    q = np.linspace(0.0, 0.1, 2001)[:, None] * np.ones(6)     # 0.05 mrad per sample
    assert len(covering_samples(q, GAP)) <= 22


def _trajectory(q_arm: np.ndarray, rate_hz: float = 200.0) -> TimedTrajectory:
    t = np.arange(len(q_arm)) / rate_hz
    zeros = np.zeros_like(q_arm)
    return TimedTrajectory("test", PathKind.JOINT, tuple(f"j{i}" for i in range(q_arm.shape[1])), t, q_arm, zeros,
                           zeros)


def _dip(robot, q_init, speed_rad_s: float):
    """Timed samples that leave the free, standing path of a segment and dip the right hand into the table."""
    idx = robot.arm_indices[Arm.RIGHT]
    q_down = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, TABLE_HEIGHT_M - 0.02), q_init)
    a, b = q_init[idx], q_down[idx]
    n = int(np.ceil(np.abs(b - a).max() / (speed_rad_s / 200.0))) + 1
    ramp = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    seg = MotionSegment(Arm.RIGHT, SegmentKind.TRANSIT, np.stack([q_init, q_init]), None, False, opening_m=0.085)
    return seg, _trajectory(np.concatenate([ramp, ramp[::-1]]))


@pytest.mark.parametrize("speed_rad_s", [0.1, 0.9])
def test_a_trajectory_that_leaves_its_path_is_caught_at_its_first_colliding_sample(robot, world, q_init,
                                                                                     speed_rad_s):
    ws = world.workspace()
    seg, traj = _dip(robot, q_init, speed_rad_s)
    every = first_collision(ws, seg, traj, robot)
    assert every is not None and "table" in every[1], "test setup: the dip must hit the table"
    assert first_collision(ws, seg, traj, robot, max_gap_rad=GAP) == every


def test_a_single_sample_jump_into_the_table_is_checked(robot, world, q_init):
    idx = robot.arm_indices[Arm.RIGHT]
    q_down = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, TABLE_HEIGHT_M - 0.02), q_init)
    q = np.tile(q_init[idx], (50, 1))
    q[25] = q_down[idx]
    seg = MotionSegment(Arm.RIGHT, SegmentKind.TRANSIT, np.stack([q_init, q_init]), None, False, opening_m=0.085)
    hit = first_collision(world.workspace(), seg, _trajectory(q), robot, max_gap_rad=GAP)
    assert hit is not None and hit[0] == pytest.approx(25 / 200.0)


def test_a_kept_check_answer_is_reused_only_in_the_same_scene(robot, world, q_init):
    """The same timed segment is checked once per scene; with the block moved into its way it is checked again
    and fails."""
    ws = world.workspace()
    answers: dict = {}
    realizer = PathRealizer(robot, ws, PlannerOptions(), lambda: None, lambda r: r, scene_answers=answers)
    q_low = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, TABLE_HEIGHT_M + 0.06), q_init)
    seg = MotionSegment(Arm.RIGHT, SegmentKind.TRANSIT, np.stack([q_init, q_low]), None, False, opening_m=0.085)
    away = np.eye(4)
    away[:3, 3] = [0.40, 0.30, TABLE_HEIGHT_M + 0.02]
    calls = []
    real = ws.in_collision
    ws.in_collision = lambda q: calls.append(1) or real(q)
    realizer.scene({"block": away}, "peg", Arm.RIGHT, {Arm.LEFT: 0.085}, 0.085)
    realizer.add([], seg, ("a", "b"), "transit")
    first = len(calls)
    assert first > 0 and len(answers) == 1
    realizer.scene({"block": away}, "peg", Arm.RIGHT, {Arm.LEFT: 0.085}, 0.085)
    realizer.add([], seg, ("a", "b"), "transit")
    assert len(calls) == first, "the same trajectory in the same scene was checked again"
    in_the_way = robot.fk_tcp(Arm.RIGHT, q_low) @ np.diag([1.0, 1.0, 1.0, 1.0])
    in_the_way[:3, :3] = np.eye(3)
    in_the_way[2, 3] = TABLE_HEIGHT_M + 0.02
    realizer.scene({"block": in_the_way}, "peg", Arm.RIGHT, {Arm.LEFT: 0.085}, 0.085)
    with pytest.raises(MotionFailed, match="collides"):
        realizer.add([], seg, ("a", "b"), "transit")
    assert len(calls) > first and len(answers) == 2


def test_a_motion_found_is_reused_only_in_the_same_scene(robot, world, q_init, monkeypatch):
    import planner.realize as realize
    from planner.motion import MotionOptions

    ws = world.workspace()
    realizer = PathRealizer(robot, ws, PlannerOptions(), lambda: MotionOptions(time_limit_s=2.0), lambda r: r,
                            scene_answers={})
    planned = []
    real = realize.plan_joint_motion
    monkeypatch.setattr(realize, "plan_joint_motion", lambda *a, **k: planned.append(1) or real(*a, **k))
    q_low = solve(robot, Arm.RIGHT, hand_down(0.40, -0.2, TABLE_HEIGHT_M + 0.06), q_init)
    away = np.eye(4)
    away[:3, 3] = [0.40, 0.30, TABLE_HEIGHT_M + 0.02]
    realizer.scene({"block": away}, "peg", Arm.RIGHT, {Arm.LEFT: 0.085}, 0.085)
    first = realizer.joint(Arm.RIGHT, q_init, q_low, ("a", "b"), "transit")
    again = realizer.joint(Arm.RIGHT, q_init, q_low, ("a", "b"), "transit")
    assert len(planned) == 1
    np.testing.assert_array_equal(first, again)
    blocking = np.eye(4)
    blocking[:3, 3] = robot.fk_tcp(Arm.RIGHT, q_low)[:3, 3] + [0.0, 0.0, -0.02]
    realizer.scene({"block": blocking}, "peg", Arm.RIGHT, {Arm.LEFT: 0.085}, 0.085)
    with pytest.raises(MotionFailed):
        realizer.joint(Arm.RIGHT, q_init, q_low, ("a", "b"), "transit")
    assert len(planned) == 2
