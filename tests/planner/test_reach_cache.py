"""Reach tables: a part's IK answers at a pose without the other parts, reused in memory and on disk.

The answer for other parts' poses computed from a reused table must equal the one computed from scratch; the
disk cache is plain npz (no pickle), keyed by every input, and a broken entry is recomputed.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from planner.accessible import REACHED, UNTRIED, GraspAccessibility
from planner.cache import cached_grasps
from planner.errors import PlannerError
from planner.reach_cache import ReachCache, reach_context_key, reach_key
from tests.conftest import TABLE_HEIGHT_M


def _pose(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    X = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    X[:2, :2] = [[c, -s], [s, c]]
    X[:3, 3] = (x, y, TABLE_HEIGHT_M)
    return X


@pytest.fixture(scope="module")
def setup(robot, world, demo_parts, q_init):
    grasps = {n: cached_grasps(p, robot.gripper) for n, p in demo_parts.items()}
    return GraspAccessibility(robot, world, q_init), grasps


def _same(a, b) -> None:
    np.testing.assert_array_equal(a.grasp_ids, b.grasp_ids)
    assert a.arms == b.arms and a.n_input == b.n_input and a.removed == b.removed
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.q_approach, b.q_approach)
    np.testing.assert_array_equal(a.flipped, b.flipped)


@pytest.mark.slow
def test_a_reused_table_answers_like_a_fresh_computation_for_moved_neighbours(setup):
    access, grasps = setup
    X_WA = _pose(0.40, -0.05)
    table = access.reach_table("block", X_WA, grasps["block"])
    alone = access.accessible("block", X_WA, grasps["block"], {}, reach=table)
    assert len(alone) > 10 and table.dirty
    # the peg close by (it blocks some grasps) and far away: the same table, no new IK rows needed
    for X_peg in (_pose(0.36, 0.02, 0.3), _pose(0.30, 0.30)):
        table.dirty = False
        reused = access.accessible("block", X_WA, grasps["block"], {"peg": X_peg}, reach=table)
        assert not table.dirty
        _same(reused, access.accessible("block", X_WA, grasps["block"], {"peg": X_peg}))
    near = access.accessible("block", X_WA, grasps["block"], {"peg": _pose(0.36, 0.02, 0.3)}, reach=table)
    assert len(near) < len(alone)       # the neighbour really blocks grasps: the extra checks are not idle


def test_a_subset_of_grasp_ids_answers_like_the_subset_grasp_set(setup):
    access, grasps = setup
    g = grasps["peg"]
    X = _pose(0.42, 0.10, 0.5)
    ids = g.ids[::3]
    keep = np.isin(g.ids, ids)
    sub = type(g)(g.ids[keep], g.X_PG[keep], g.p0[keep], g.p1[keep], g.widths[keep], g.scores[keep])
    table = access.reach_table("peg", X, g)
    part = access.accessible("peg", X, g, {"block": _pose(0.40, -0.2)}, reach=table, only_ids=ids)
    _same(part, access.accessible("peg", X, sub, {"block": _pose(0.40, -0.2)}))
    st = table.status[access.settings.arms[0]]
    assert np.all(st[~keep] == UNTRIED) and np.any(st[keep] == REACHED)   # only the rows asked for were solved


def test_a_table_for_another_pose_is_refused(setup):
    access, grasps = setup
    table = access.reach_table("block", _pose(0.40, -0.05), grasps["block"])
    with pytest.raises(PlannerError, match="another pose"):
        access.accessible("block", _pose(0.41, -0.05), grasps["block"], {}, reach=table)


def test_disk_round_trip_keys_and_broken_entries(tmp_path, setup, caplog):
    access, grasps = setup
    X = _pose(0.40, -0.05)
    table = access.reach_table("block", X, grasps["block"])
    first = access.accessible("block", X, grasps["block"], {"peg": _pose(0.40, 0.05)}, reach=table)
    cache, ctx = ReachCache(tmp_path), reach_context_key(access)
    key = reach_key(ctx, "block", "hash", X, grasps["block"], True)
    cache.store(key, table)
    assert not table.dirty and cache.path(key).read_bytes()[:2] == b"PK"     # a zip of npy arrays
    loaded = cache.load(key, "block", access.settings.arms, len(grasps["block"]), access.robot.nq)
    again = access.accessible("block", X, grasps["block"], {"peg": _pose(0.40, 0.05)}, reach=loaded)
    assert not loaded.dirty
    _same(first, again)
    moved = X.copy()
    moved[0, 3] += 1e-6
    assert reach_key(ctx, "block", "hash", moved, grasps["block"], True) != key
    assert reach_key(ctx, "block", "other-mesh", X, grasps["block"], True) != key
    assert reach_key(ctx, "peg", "hash", X, grasps["block"], True) != key
    cache.path(key).write_bytes(b"not an npz")
    with caplog.at_level(logging.WARNING, logger="planner.reach_cache"):
        assert cache.load(key, "block", access.settings.arms, len(grasps["block"]), access.robot.nq) is None
    assert any("unreadable" in r.message for r in caplog.records)
    np.savez(cache.path(key), X_WP=np.eye(4))   # readable, but not a table
    assert cache.load(key, "block", access.settings.arms, len(grasps["block"]), access.robot.nq) is None


@pytest.mark.slow
def test_a_new_process_plan_from_the_disk_cache_is_identical_and_solves_no_ik(tmp_path, monkeypatch):
    """A plan from a fresh session with the disk cache full makes the choices of the plan made without any cache, and no
    reach-table row is computed again (the start and intermediate layers come from disk, the assembly level from
    its own cache)."""
    import dataclasses

    from cell.build import Cell
    from cell.planning import build_problem, planner_options
    from planner import accessible
    from planner.integrated import PlannerSession, plan_assembly
    from tests.conftest import ASSETS

    cell = Cell.load(ASSETS / "demo_cell.yaml")
    problem = dataclasses.replace(build_problem(cell), level_cache=None, reach_cache=None)
    options = planner_options(cell)
    plain = plan_assembly(problem, options, PlannerSession())
    from planner.level_cache import AssemblyLevelCache

    cached = dataclasses.replace(problem, reach_cache=ReachCache(tmp_path), level_cache=AssemblyLevelCache(tmp_path))
    first = plan_assembly(cached, options, PlannerSession())
    assert len(list(tmp_path.glob("reach-*.npz"))) >= 4
    solved_rows = []
    original = accessible.GraspAccessibility._reach_rows
    monkeypatch.setattr(accessible.GraspAccessibility, "_reach_rows",
                        lambda self, arm, reach, part, *a, **k: solved_rows.append(part) or original(
                            self, arm, reach, part, *a, **k))
    second = plan_assembly(cached, options, PlannerSession())
    assert solved_rows == []
    for plan in (first, second):
        assert plan.status == plain.status and plan.status.value == "solved"
        assert [s.label for s in plan.segments] == [s.label for s in plain.segments]
        assert {k: (p.arm, p.grasp_ids, p.placements) for k, p in plan.parts.items()} == \
            {k: (p.arm, p.grasp_ids, p.placements) for k, p in plain.parts.items()}
        # (joint paths from RRTConnect also depend on the OMPL queries run before in this process)
        for a, b in zip(plan.segments, plain.segments):
            np.testing.assert_array_equal(a.path[[0, -1]], b.path[[0, -1]])
