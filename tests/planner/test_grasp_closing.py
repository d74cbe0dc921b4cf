"""Issue 12: grasps that can close (finger sweep from the open width to contact) in both hand-opening modes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planner.errors import PlannerError
from planner.grasps import GraspSettings, plan_grasps
from planner.gripper import GripperSpec, HandOpening
from planner.parts import PartModel
from tests.planner.plan_checker import closing


@pytest.fixture(scope="module")
def holed_block() -> PartModel:
    """A 60 x 60 x 40 mm block with an 18 mm round through hole (a flat finger fits in, but meets the wall early)."""
    body = trimesh.creation.box(extents=(0.06, 0.06, 0.04))
    body.apply_translation((0, 0, 0.02))
    hole = trimesh.creation.cylinder(radius=0.009, height=0.1, sections=64)
    mesh = trimesh.boolean.difference([body, hole], engine="manifold")
    return PartModel.from_mesh("holed", mesh)


@pytest.mark.slow
@pytest.mark.parametrize("mode", list(HandOpening))
def test_every_grasp_of_a_holed_block_can_close(holed_block, mode):
    """Checked independently (python-fcl box swept from the opening to the contact found by ray casting): no
    planned grasp has a finger that meets the part before its contact point."""
    gripper = GripperSpec(opening=mode)
    grasps = plan_grasps(holed_block, gripper, GraspSettings(n_samples=3000))
    assert len(grasps) > 50
    blocked = []
    for g in grasps.grasps():
        width, free = closing(holed_block.mesh, g.X_PG, float(gripper.approach_opening_m(g.width)), gripper)
        assert abs(width - g.width) < 1e-3
        if not free:
            blocked.append(g.id)
    assert not blocked, f"{len(blocked)}/{len(grasps)} grasps cannot close: {blocked[:10]}"


def test_hand_opening_modes():
    grasp_width = GripperSpec(max_opening_m=0.085, open_margin_m=0.01)
    full = GripperSpec(max_opening_m=0.085, open_margin_m=0.01, opening="full_stroke")
    np.testing.assert_allclose(grasp_width.approach_opening_m(np.array([0.02, 0.08])), [0.03, 0.085])
    np.testing.assert_allclose(full.approach_opening_m(np.array([0.02, 0.08])), [0.085, 0.085])
    with pytest.raises(PlannerError, match="grasp_width"):
        GripperSpec(opening="half")
