"""Intermediate layers' accessible grasps assembled from per-grasp answers equal `accessible` asked directly."""

from __future__ import annotations

import dataclasses

import numpy as np

from cell.build import Cell
from cell.planning import build_problem, planner_options
from planner.integrated import PlannerSession, _Planner
from tests.conftest import ASSETS


def _same(a, b) -> None:
    assert list(a.arms) == list(b.arms)
    np.testing.assert_array_equal(a.grasp_ids, b.grasp_ids)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.q_approach, b.q_approach)
    np.testing.assert_array_equal(a.flipped, b.flipped)


def test_subsets_answered_from_earlier_subsets_equal_direct_answers():
    """Overlapping grasp subsets at a regrasp spot with the block beside it, then all grasps: each answer equals
    `accessible` asked for that subset directly on its own reach table; only new grasps are tested."""
    cell = Cell.load(ASSETS / "demo_cell.yaml")
    problem = dataclasses.replace(build_problem(cell), reach_cache=None, level_cache=None)
    options = planner_options(cell)
    merged, direct = _Planner(problem, options, PlannerSession()), _Planner(problem, options, PlannerSession())
    grasps = problem.grasps["peg"]
    X_WP = np.eye(4)
    X_WP[:3, 3] = [0.40, -0.15, cell.config.table.height_m + 0.05]
    others = {"block": problem.initial_poses["block"]}
    rng = np.random.default_rng(1)
    ids = grasps.ids
    subsets = [rng.choice(ids, 12, replace=False), rng.choice(ids, 20, replace=False), None]
    asked = []
    real = merged.access.accessible
    merged.access.accessible = lambda *a, **k: asked.append(len(k["only_ids"])) or real(*a, **k)
    for only in subsets:
        got = merged._accessible_subset("peg", X_WP, grasps, others, merged._grasp_keys["peg"], only_ids=only)
        want = direct._accessible("peg", X_WP, grasps, others, direct._grasp_keys["peg"], only_ids=only)
        _same(got, want)
    assert len(want) > 0, "test setup: some grasps must be accessible there"
    assert sum(asked) == len(ids), "each grasp is tested once"
    again = merged._accessible_subset("peg", X_WP, grasps, others, merged._grasp_keys["peg"], only_ids=subsets[0])
    assert len(asked) == 3
    _same(again, direct._accessible("peg", X_WP, grasps, others, direct._grasp_keys["peg"], only_ids=subsets[0]))
