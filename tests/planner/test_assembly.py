"""Assembly level: candidates C_i (eqs. 1–10) with known verdicts, phase 2 on the demo cell, the report, bad input."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import trimesh

from planner.assembly import AssemblyError, AssemblySettings, Reason, phase_one, plan_assembly_level
from planner.collision import BoxObstacle, CollisionWorld, TableSpec
from planner.errors import InvalidPose
from planner.grasps import plan_grasps
from planner.parts import PartModel
from tests.conftest import TABLE_HEIGHT_M

X_AB_DEMO = np.eye(4)
X_AB_DEMO[2, 3] = 0.025


def _translation(x: float, y: float, z: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = (x, y, z)
    return X


def _box_part(name: str, size: tuple[float, float, float]) -> PartModel:
    """A box with its frame at the centre of its bottom face."""
    mesh = trimesh.creation.box(extents=size)
    mesh.apply_translation((0, 0, size[2] / 2))
    return PartModel.from_mesh(name, mesh)


def _bottom_down(candidates):
    """The candidate whose base rests on its own bottom face (z_A up in W)."""
    return next(c for c in candidates if c.X_WA[2, 2] > 0.999)


@pytest.fixture(scope="module")
def demo_grasps(robot, demo_parts):
    return {name: plan_grasps(part, robot.gripper) for name, part in demo_parts.items()}


@pytest.fixture(scope="module")
def demo_result(robot, world, demo_parts, demo_grasps, q_init):
    return plan_assembly_level(demo_parts, X_AB_DEMO, robot, world, demo_grasps, AssemblySettings(q_rest=q_init))


@pytest.mark.slow
def test_demo_cell_has_accepted_candidates_and_two_rejection_reasons(demo_result, demo_parts):
    cands = demo_result.candidates
    # block has 6 stable placements, peg 8: one candidate each, base A first
    assert [c.base for c in cands] == ["block"] * 6 + ["peg"] * 8
    by_reason = {r: [c for c in cands if c.reason is r] for r in Reason}
    # block upright (pocket up) and the peg standing on its cap (block put over the stem) are the two feasible ones
    assert {(c.base, round(c.X_WA[2, 2])) for c in demo_result.accepted} == {("block", 1), ("peg", -1)}
    # block upside down puts the peg into the table; block on a side leaves the peg hanging in a horizontal pocket
    assert len(by_reason[Reason.TABLE_COLLISION]) >= 1 and len(by_reason[Reason.UNSTABLE]) >= 1
    upside_down = next(c for c in cands if c.base == "block" and c.X_WA[2, 2] < -0.999)
    assert upside_down.reason is Reason.TABLE_COLLISION and "table" in upside_down.detail
    sideways = [c for c in cands if c.base == "block" and abs(c.X_WA[2, 2]) < 1e-6]
    assert len(sideways) == 4 and all(c.reason is Reason.UNSTABLE for c in sideways)
    # the peg standing on its stem would push the block 25 mm into the table
    on_stem = next(c for c in cands if c.base == "peg" and c.X_WA[2, 2] > 0.999)
    assert on_stem.reason is Reason.TABLE_COLLISION


def test_candidate_triple_follows_eqs_5_and_6(demo_result, demo_parts):
    for c in demo_result.candidates:
        base = demo_parts[c.base]
        z_W = base.mesh.vertices @ c.X_WA[2, :3] + c.X_WA[2, 3]
        assert z_W.min() == pytest.approx(TABLE_HEIGHT_M, abs=1e-9)          # resting on the table
        com_W = c.X_WA[:3, :3] @ base.com + c.X_WA[:3, 3]
        assert com_W[:2] == pytest.approx([0.45, 0.0], abs=1e-9)              # at (x_a, y_a)
        X_AB = X_AB_DEMO if c.base == "block" else np.linalg.inv(X_AB_DEMO)
        assert np.allclose(c.X_WB, c.X_WA @ X_AB)
        assert np.allclose(c.X_WB_retracted, _translation(0, 0, 0.05) @ c.X_WB)


def test_accepted_candidates_have_every_grasp_set_non_empty(demo_result, demo_grasps):
    for c in demo_result.accepted:
        assert len(c.base_goal) and len(c.assembled) and len(c.retracted) and len(c.insertion)
        # second-part grasps usable along the insertion are accessible at both ends with the same arm
        asm = set(zip(c.assembled.grasp_ids.tolist(), c.assembled.arms))
        ret = set(zip(c.retracted.grasp_ids.tolist(), c.retracted.arms))
        assert set(zip(c.insertion.grasp_ids.tolist(), c.insertion.arms)) <= asm & ret
        assert c.base_goal.n_input == len(demo_grasps[c.base])


def test_report_is_json_and_names_every_reason(demo_result):
    report = json.loads(json.dumps(demo_result.report))
    rows = report["candidates"]
    assert len(rows) == 14 and report["summary"]["accepted"] == 2
    assert {r["reason"] for r in rows} == {"accepted", "collides_with_table", "unstable"}
    accepted = [r for r in rows if r["verdict"] == "accepted"]
    for r in accepted:
        g = r["grasps"]["base_goal"]
        removed = sum(v for k, v in g["removed"].items() if k.startswith("gripper"))
        assert removed > 0 and g["accessible"]["any"] > 0   # the table removes grasps from below


def test_unstable_when_the_upper_part_com_overhangs(robot, q_init):
    base, top = _box_part("slab", (0.10, 0.10, 0.02)), _box_part("bar", (0.06, 0.02, 0.02))
    world = CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {"slab": base.mesh, "bar": top.mesh}, q_rest=q_init)
    # bar on the slab's top face: centre at x = 0.03 (COM over the slab) vs 0.06 (COM 1 cm past the edge)
    inside = _bottom_down(phase_one(base, top, _translation(0.03, 0, 0.02), world))
    overhang = _bottom_down(phase_one(base, top, _translation(0.06, 0, 0.02), world))
    assert inside.reason is Reason.ACCEPTED
    assert overhang.reason is Reason.UNSTABLE and "10.0 mm outside" in overhang.detail


def test_table_collision_when_the_attached_part_reaches_below_the_base(robot, q_init):
    base, side = _box_part("slab", (0.10, 0.10, 0.02)), _box_part("cube", (0.03, 0.03, 0.03))
    world = CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {"slab": base.mesh, "cube": side.mesh}, q_rest=q_init)
    # the cube beside the slab, its bottom 5 mm below the slab's bottom (more than the 1 mm contact tolerance)
    c = _bottom_down(phase_one(base, side, _translation(0.065, 0, -0.005), world))
    assert c.reason is Reason.TABLE_COLLISION and not c.checks["collision_free"]
    # resting on the table next to the slab is a task contact, not a collision
    flush = _bottom_down(phase_one(base, side, _translation(0.065, 0, 0.0), world))
    assert flush.checks["collision_free"]


def test_insertion_blocked_by_an_overhead_obstacle(robot, demo_parts, q_init):
    shelf = BoxObstacle("shelf", (0.2, 0.2, 0.01), _translation(0.45, 0.0, TABLE_HEIGHT_M + 0.107))
    world = CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {n: p.mesh for n, p in demo_parts.items()},
                           obstacles=(shelf,), q_rest=q_init)
    c = _bottom_down(phase_one(demo_parts["block"], demo_parts["peg"], X_AB_DEMO, world))
    # peg top at h_t + 82 mm, shelf underside at h_t + 102 mm: the retraction hits it after about 20 mm
    assert c.reason is Reason.INSERTION_BLOCKED and "shelf" in c.detail
    assert 19 <= int(re.search(r"after (\d+) mm", c.detail).group(1)) <= 21


def test_insertion_blocked_by_the_base_itself(robot, q_init):
    body = trimesh.creation.box(extents=(0.08, 0.08, 0.04))
    body.apply_translation((0, 0, 0.02))
    slot = trimesh.creation.box(extents=(0.06, 0.1, 0.01))   # a through slot 10 mm high, floor at z = 10 mm
    slot.apply_translation((0, 0, 0.015))
    base = PartModel.from_mesh("slotted", trimesh.boolean.difference([body, slot], engine="manifold"))
    plate = _box_part("plate", (0.05, 0.06, 0.008))
    world = CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {"slotted": base.mesh, "plate": plate.mesh},
                           q_rest=q_init)
    c = _bottom_down(phase_one(base, plate, _translation(0, 0, 0.010), world))
    # the plate rests on the slot floor (stable, off the table) but the slot ceiling is 2 mm above it
    assert c.checks["stable"] and c.checks["collision_free"]
    assert c.reason is Reason.INSERTION_BLOCKED and "base" in c.detail


def test_no_grasp_at_base_goal_out_of_reach(robot, world, demo_parts, demo_grasps, q_init):
    settings = AssemblySettings(assembly_xy_m=(1.3, 0.0), q_rest=q_init)
    result = plan_assembly_level(demo_parts, X_AB_DEMO, robot, world, demo_grasps, settings)
    survivors = [c for c in result.candidates if c.checks["collision_free"] and c.checks["stable"]
                 and c.checks["retractable"]]
    assert survivors and all(c.reason is Reason.NO_GRASP_BASE_GOAL for c in survivors)
    for c in survivors:
        removed = c.base_goal.removed
        assert removed["right_ik"] == removed["left_ik"] > 0 and len(c.base_goal) == 0


def test_interpenetrating_relative_pose_names_the_depth(world, demo_parts):
    X = _translation(0, 0, 0.022)   # cap 3 mm into the block's top face
    with pytest.raises(AssemblyError, match="interpenetrate by about") as err:
        phase_one(demo_parts["block"], demo_parts["peg"], X, world)
    depth = float(re.search(r"about ([\d.]+) mm", str(err.value)).group(1))
    assert 2.5 <= depth <= 3.5


def test_nan_relative_pose_is_a_typed_error(robot, world, demo_parts, demo_grasps):
    X = X_AB_DEMO.copy()
    X[0, 3] = np.nan
    with pytest.raises(InvalidPose, match="finite 4x4"):
        plan_assembly_level(demo_parts, X, robot, world, demo_grasps)
    with pytest.raises(AssemblyError, match="no free grasps given"):
        plan_assembly_level(demo_parts, X_AB_DEMO, robot, world, {"block": demo_grasps["block"]})
