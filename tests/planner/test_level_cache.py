"""The on-disk assembly-level cache: a second call loads the same answer; any changed input or a broken entry
recomputes."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from planner.assembly import AssemblySettings, plan_assembly_level
from planner.cache import cached_grasps
from planner.level_cache import AssemblyLevelCache, assembly_level_key


@pytest.fixture(scope="module")
def inputs(robot, world, demo_parts, q_init):
    grasps = {n: cached_grasps(p, robot.gripper) for n, p in demo_parts.items()}
    X_AB = np.eye(4)
    X_AB[2, 3] = 0.025
    return demo_parts, X_AB, grasps, AssemblySettings(q_rest=q_init)


@pytest.mark.slow
def test_second_call_loads_the_same_answer(tmp_path, robot, world, inputs, caplog):
    parts, X_AB, grasps, settings = inputs
    cache = AssemblyLevelCache(tmp_path)
    first = plan_assembly_level(parts, X_AB, robot, world, grasps, settings, cache=cache)
    with caplog.at_level(logging.INFO, logger="planner.level_cache"):
        second = plan_assembly_level(parts, X_AB, robot, world, grasps, settings, cache=cache)
    assert any("cache hit" in r.message for r in caplog.records)
    assert second.report == first.report
    for a, b in zip(first.accepted, second.accepted):
        np.testing.assert_array_equal(a.base_goal.grasp_ids, b.base_goal.grasp_ids)
        np.testing.assert_allclose(a.insertion.q_path, b.insertion.q_path)


def test_any_changed_input_changes_the_key(robot, world, inputs):
    parts, X_AB, grasps, settings = inputs
    key = assembly_level_key(parts, X_AB, world, grasps, settings)
    moved = X_AB.copy()
    moved[0, 3] += 0.0005
    assert assembly_level_key(parts, moved, world, grasps, settings) != key
    other_settings = AssemblySettings(q_rest=settings.q_rest, retract_distance_m=0.06)
    assert assembly_level_key(parts, X_AB, world, grasps, other_settings) != key
    heavier = {**parts, "peg": parts["peg"].with_com(parts["peg"].com + 0.001)}
    assert assembly_level_key(heavier, X_AB, world, grasps, settings) != key


@pytest.mark.slow
def test_a_broken_entry_is_recomputed_with_a_warning(tmp_path, robot, world, inputs, caplog):
    parts, X_AB, grasps, settings = inputs
    cache = AssemblyLevelCache(tmp_path)
    key = assembly_level_key(parts, X_AB, world, grasps, settings)
    tmp_path.mkdir(exist_ok=True)
    cache.path(key).write_bytes(b"not a pickle")
    with caplog.at_level(logging.WARNING, logger="planner.level_cache"):
        level = plan_assembly_level(parts, X_AB, robot, world, grasps, settings, cache=cache)
    assert any("unreadable" in r.message for r in caplog.records)
    assert len(level.accepted) == 2
    assert cache.load(key).report == level.report     # and the entry was rewritten


class _Payload:
    """Unpickling this would create a file: proof that a cache entry ran code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_crafted_cache_entry_never_runs_code(tmp_path, inputs, world):
    import pickle
    parts, X_AB, grasps, settings = inputs
    cache = AssemblyLevelCache(tmp_path)
    key = assembly_level_key(parts, X_AB, world, grasps, settings)
    marker = tmp_path / "pwned"
    blob = pickle.dumps(_Payload(marker))
    for path in (cache.path(key), tmp_path / f"level-{key}.pickle"):   # this format's name and the old one
        path.write_bytes(blob)
    assert cache.load(key) is None                 # unreadable: a miss
    assert not marker.exists()
    np.savez(cache.path(key), __tree__=np.array([_Payload(marker)], dtype=object))   # a pickled array inside npz
    assert cache.load(key) is None and not marker.exists()


@pytest.mark.slow
def test_entries_are_plain_arrays_and_json(tmp_path, robot, world, inputs):
    import json
    parts, X_AB, grasps, settings = inputs
    cache = AssemblyLevelCache(tmp_path)
    plan_assembly_level(parts, X_AB, robot, world, grasps, settings, cache=cache)
    (entry,) = tmp_path.glob("level-*")
    with np.load(entry, allow_pickle=False) as data:                  # raises if anything needed pickle
        assert all(data[k].dtype != object for k in data.files)
        tree = json.loads(data["__tree__"].tobytes())
    assert tree["__type__"] == "AssemblyLevelResult"
