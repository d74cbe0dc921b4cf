"""Stable placements and intermediate table poses: known counts for a cube, an L-block and the demo parts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.parts import PartModel, load_part
from planner.placements import PlacementError, intermediate_placements, stable_placements

PARTS = Path(__file__).resolve().parents[2] / "cell" / "assets" / "parts"


def l_block() -> PartModel:
    """An L-block: an 80x30 bar plus a 30x60 bar, 40 mm thick, manifold union (7 hull facets)."""
    a = trimesh.creation.box((0.08, 0.03, 0.04))
    a.apply_translation((0, -0.015, 0))
    b = trimesh.creation.box((0.03, 0.06, 0.04))
    b.apply_translation((-0.025, 0.0, 0))
    return PartModel.from_mesh("L", trimesh.boolean.union([a, b], engine="manifold"))


def placed_vertices(part: PartModel, X: np.ndarray) -> np.ndarray:
    return part.mesh.vertices @ X[:3, :3].T + X[:3, 3]


def normals(placements) -> set[tuple[float, ...]]:
    return {tuple(np.round(p.normal_P, 3) + 0.0) for p in placements}


def test_cube_has_six_placements_each_resting_on_a_face_with_com_above_origin():
    cube = PartModel.from_mesh("cube", trimesh.creation.box((0.05, 0.05, 0.05)))
    placements = stable_placements(cube, with_probability=True)
    assert len(placements) == 6
    assert [p.id for p in placements] == list(range(6))
    for p in placements:
        v = placed_vertices(cube, p.X_TP)
        assert v[:, 2].min() == pytest.approx(0.0, abs=1e-12)
        com_T = p.X_TP[:3, :3] @ cube.com + p.X_TP[:3, 3]
        np.testing.assert_allclose(com_T, [0, 0, 0.025], atol=1e-12)
        assert p.margin == pytest.approx(1.0)  # d = h = a/2
        assert p.support_polygon_T.shape == (4, 2)
        np.testing.assert_allclose(p.X_TP[:3, :3] @ p.normal_P, [0, 0, -1], atol=1e-12)
    assert sum(p.probability for p in placements) == pytest.approx(1.0, abs=1e-6)


def test_l_block_placements_match_hand_count():
    """L-block hull: top, bottom and 5 sides (a pentagon in xy with a diagonal edge).

    Area-weighted COM in xy: (24·(0,−.015) + 18·(−.025,0) − 9·(−.025,−.015)) / 33 = (−6.82, −6.82) mm, z = 0.
    - top / bottom: d = 23.2 mm (to y = −30), h = 20 → 1.16, stable;
    - y = −30 side: d = 20 (to z = ±20), h = 23.2 → 0.86; x = −40 side: d = 20, h = 33.2 → 0.60;
    - diagonal side (0.04, 0)–(−0.01, 0.03): COM projects 36.6 mm along its 58.3 mm length, d = 20, h = 30 → 0.67;
    - x = +40 side (y from −30 to 0): d = 6.82 (to y = 0), h = 46.8 → 0.146: stable at 0.10, not at 0.15;
    - y = +30 side spans x from −40 to −10 and the COM's x = −6.8 falls outside it: never stable.
    So 6 placements at ratio 0.10 (trimesh also finds 6) and 5 at ratio 0.15.
    """
    part = l_block()
    at_010 = stable_placements(part, ratio=0.10)
    at_015 = stable_placements(part, ratio=0.15)
    assert len(at_010) == 6 and len(at_015) == 5
    assert normals(at_010) - normals(at_015) == {(1.0, 0.0, 0.0)}
    assert (0.0, 1.0, 0.0) not in normals(at_010)
    assert at_010[-1].margin == pytest.approx(0.00682 / 0.04682, abs=1e-3)
    margins = [p.margin for p in at_010]
    assert margins == sorted(margins, reverse=True)


def test_demo_block_has_six_placements():
    """Block 90x70x50 mm with a 28x28x30 pocket: hull = the box, 6 facets, COM (0, 0, 24.19 mm).

    Bottom d/h = 35/24.2 = 1.45, top 35/25.8 = 1.36, ±y sides 24.2/35 = 0.69, ±x sides 24.2/45 = 0.54: all 6.
    """
    block = load_part(PARTS / "block.stl")
    placements = stable_placements(block)
    assert len(placements) == 6
    np.testing.assert_allclose([p.margin for p in placements],
                               [1.447, 1.356, 0.691, 0.691, 0.538, 0.538], atol=2e-3)
    np.testing.assert_allclose(placements[0].normal_P, [0, 0, -1], atol=1e-9)  # upright is the most stable


def test_demo_peg_has_eight_placements():
    """Peg = 60x40x32 cap (z 25..57 mm) on a 24x24x25 stem; COM z = (76800·41 + 14400·12.5)/91200 = 36.5 mm.

    Hull: top, bottom (24x24), 4 vertical cap sides, 4 sloped trapezoids from the cap's underside edge to the stem
    foot = 10 facets.
    - top d = 20, h = 20.5 → 0.976; ±y cap sides d = 11.5 (to z = 25), h = 20 → 0.575; ±x cap sides d = 11.5,
      h = 30 → 0.383; bottom d = 12, h = 36.5 → 0.329: all stable;
    - ±x slopes (x from 30 at z = 25 to 12 at z = 0): COM projects 8.2 mm into the 30.8 mm slope, h = 31.1 → 0.264;
    - ±y slopes (y 20 → 12): the COM projects above the cap's underside (z 29.6 > 25), off the facet: unstable.
    So 8.
    """
    peg = load_part(PARTS / "peg.stl")
    placements = stable_placements(peg)
    assert len(placements) == 8
    np.testing.assert_allclose([p.margin for p in placements],
                               [0.976, 0.575, 0.575, 0.383, 0.383, 0.329, 0.264, 0.264], atol=2e-3)
    sloped_y = [p for p in placements if abs(p.normal_P[1]) > 0.1 and abs(p.normal_P[2]) > 0.1]
    assert sloped_y == []


def test_com_outside_every_facet_is_a_typed_error_naming_the_reason():
    cube = PartModel.from_mesh("cube", trimesh.creation.box((0.05, 0.05, 0.05)))
    with pytest.raises(PlacementError, match="outside every hull facet"):
        stable_placements(cube.with_com(np.array([0.1, 0.1, 0.1])))


def test_ratio_above_every_margin_names_the_best_margin():
    with pytest.raises(PlacementError, match=r"best stability margin d/h is 1\.000, below the ratio 2"):
        stable_placements(PartModel.from_mesh("cube", trimesh.creation.box((0.05, 0.05, 0.05))), ratio=2.0)
    with pytest.raises(PlacementError, match="ratio"):
        stable_placements(PartModel.from_mesh("cube", trimesh.creation.box((0.05, 0.05, 0.05))), ratio=float("nan"))


def test_intermediate_placements_put_every_placement_on_the_table_at_each_yaw():
    block = load_part(PARTS / "block.stl")
    placements = stable_placements(block)
    h_t = -0.15
    positions = np.array([[0.42, 0.0], [0.42, 0.1]])
    poses = intermediate_placements(placements, positions, yaw_count=8, h_t=h_t)
    assert len(poses) == 6 * 2 * 8
    assert [p.id for p in poses] == list(range(len(poses)))
    for pose in poses:
        v = placed_vertices(block, pose.X_WP)
        assert v[:, 2].min() == pytest.approx(h_t, abs=1e-9)
        com_W = pose.X_WP[:3, :3] @ block.com + pose.X_WP[:3, 3]
        np.testing.assert_allclose(com_W[:2], pose.position_xy, atol=1e-9)
    yaws = sorted({round(p.yaw_rad, 9) for p in poses})
    np.testing.assert_allclose(yaws, np.arange(8) * np.pi / 4)
    with pytest.raises(PlacementError, match="yaw_count"):
        intermediate_placements(placements, positions, yaw_count=0, h_t=h_t)
    with pytest.raises(PlacementError, match="positions_xy"):
        intermediate_placements(placements, np.array([[np.nan, 0.0]]), yaw_count=2, h_t=h_t)


@settings(max_examples=20, deadline=None)
@given(st.tuples(*[st.floats(0.01, 0.2)] * 3))
def test_any_box_has_six_placements_with_margin_matching_its_sides(size):
    part = PartModel.from_mesh("box", trimesh.creation.box(size))
    placements = stable_placements(part, ratio=0.0)
    assert len(placements) == 6
    for p in placements:
        axis = int(np.argmax(np.abs(p.normal_P)))
        others = [size[i] for i in range(3) if i != axis]
        assert p.margin == pytest.approx(min(others) / size[axis], rel=1e-6)
