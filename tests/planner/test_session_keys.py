"""PlannerSession's content keys: equal content built again gives an equal key, any changed input another key."""

from __future__ import annotations

import numpy as np

from planner.accessible import AccessSettings
from planner.session import PlannerSession


def _pose(x: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = (x, 0.2, 0.8)
    return X


def test_accessible_and_reach_keys_follow_content():
    q = np.linspace(-0.5, 0.5, 15)
    others = {"block": _pose(0.3), "peg": _pose(0.1)}
    base = ("w", "peg", _pose(0.4), q, "g", np.array([3, 1]), 0.05, others)
    key = PlannerSession.accessible_key(*base)
    again = ("w", "peg", _pose(0.4).copy(), q.copy(), "g", np.array([3.0, 1.0]), 0.05,
             {"peg": _pose(0.1), "block": _pose(0.3)})               # same content, new objects, other dict order
    assert PlannerSession.accessible_key(*again) == key
    changed = [("w2", 0), ("block", 1), (_pose(0.41), 2), (q + 1e-9, 3), ("g2", 4), (np.array([3]), 5), (None, 5),
               (0.06, 6), ({"block": _pose(0.31), "peg": _pose(0.1)}, 7), ({"block": _pose(0.3)}, 7)]
    for value, i in changed:
        args = list(base)
        args[i] = value
        assert PlannerSession.accessible_key(*args) != key, (i, value)
    reach = PlannerSession.reach_key("w", "peg", _pose(0.4), q, "g", 0.05)
    assert PlannerSession.reach_key("w", "peg", _pose(0.4).copy(), q.copy(), "g", 0.05) == reach
    assert PlannerSession.reach_key("w", "peg", _pose(0.5), q, "g", 0.05) != reach
    assert PlannerSession.reach_key("w", "peg", _pose(0.4), q, "g", 0.04) != reach


def test_level_key_follows_parts_grasps_and_settings():
    from cell.build import Cell
    from tests.conftest import ASSETS

    parts = Cell.load(ASSETS / "demo_cell.yaml").parts
    q, X_AB, acc = np.zeros(15), _pose(0.0), AccessSettings()
    grasps = {n: f"g-{n}" for n in parts}
    key = PlannerSession.level_key("w", parts, grasps, X_AB, q, (0.4, 0.0), 0.05, 0.3, acc)
    assert PlannerSession.level_key("w", dict(parts), dict(grasps), X_AB.copy(), q.copy(), (0.4, 0.0), 0.05, 0.3,
                                    AccessSettings()) == key
    other_grasps = dict(grasps, **{next(iter(parts)): "changed"})
    for args in [("w2", parts, grasps, X_AB, q), ("w", parts, other_grasps, X_AB, q),
                 ("w", parts, grasps, _pose(0.01), q), ("w", parts, grasps, X_AB, q + 0.1)]:
        assert PlannerSession.level_key(*args, (0.4, 0.0), 0.05, 0.3, acc) != key
    assert PlannerSession.level_key("w", parts, grasps, X_AB, q, (0.4, 0.1), 0.05, 0.3, acc) != key
    assert PlannerSession.level_key("w", parts, grasps, X_AB, q, (0.4, 0.0), 0.06, 0.3, acc) != key
    assert PlannerSession.level_key("w", parts, grasps, X_AB, q, (0.4, 0.0), 0.05, 0.2, acc) != key
