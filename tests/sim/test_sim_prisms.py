"""Exact convex prisms for parts that are stacks of extrusions (plates with round holes, bores, collars): the pieces
hold the solid's volume, are disjoint, leave the holes open, need no CoACD, and a pin falls into the hole in physics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh

from cell.build import Cell
from cell.robot_link import rest_in_controller_order
from cell.sim_cell import sim_world
from drivers.backends.sim.decompose import convex_partition, convex_pieces, prism_pieces
from drivers.backends.sim.model import build_model
from drivers.backends.sim.world import SimPart
from drivers.limits import CONTROLLER_ORDER
from tests.conftest import ASSETS

SIDES = 64


def _ngon_area(r: float, n: int = SIDES) -> float:
    """Area of the regular n-gon with circumradius r (trimesh's cylinder cross-section)."""
    return 0.5 * n * r * r * np.sin(2 * np.pi / n)


def _cyl(r, z0, z1, xy=(0.0, 0.0)) -> trimesh.Trimesh:
    c = trimesh.creation.cylinder(radius=r, height=z1 - z0, sections=SIDES)
    c.apply_translation((xy[0], xy[1], (z0 + z1) / 2))
    return c


def _box(x, y, z) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=(x, y, z))
    b.apply_translation((0, 0, z / 2))
    return b


def _plate_two_holes() -> trimesh.Trimesh:
    """90 x 50 x 16 mm plate with two 6.5 mm holes through it at x = +-25 mm (m)."""
    return trimesh.boolean.difference([_box(0.09, 0.05, 0.016), _cyl(0.0065, -0.001, 0.017, (-0.025, 0)),
                                       _cyl(0.0065, -0.001, 0.017, (0.025, 0))], engine="manifold")


def _blind_hole_block() -> trimesh.Trimesh:
    """60 x 60 x 40 mm block with a 6.5 mm hole from z 20 mm to the top (m)."""
    return trimesh.boolean.difference([_box(0.06, 0.06, 0.04), _cyl(0.0065, 0.02, 0.041)], engine="manifold")


def _covering(pieces, points) -> np.ndarray:
    """How many pieces contain each point."""
    return sum(trimesh.Trimesh(v, f).contains(points).astype(int) for v, f in pieces)


@pytest.mark.parametrize("turn", ["holes along z", "holes along x"])
def test_plate_with_round_holes_becomes_exact_disjoint_prisms(tmp_path, turn):
    """The plate is cut into convex prisms holding exactly its volume (hand-computed), no point of the solid in
    two of them, nothing in the holes; the axis of the stack is found whichever way the holes point."""
    mesh = _plate_two_holes()
    R = np.eye(4) if turn == "holes along z" else trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    mesh.apply_transform(R)
    pieces = convex_pieces(mesh, cache=tmp_path)
    assert not list(tmp_path.glob("coacd-*.npz"))             # exact pieces, no CoACD
    hulls = [trimesh.Trimesh(v, f) for v, f in pieces]
    assert all(h.is_convex for h in hulls)
    expected = (0.09 * 0.05 - 2 * _ngon_area(0.0065)) * 0.016
    assert sum(h.volume for h in hulls) == pytest.approx(mesh.volume, rel=1e-9)
    assert sum(h.volume for h in hulls) == pytest.approx(expected, rel=1e-6)    # the boolean's rounding
    solid = trimesh.sample.volume_mesh(mesh, 3000)
    inside = _covering(pieces, solid)
    assert inside.max() == 1 and inside.mean() > 0.99          # disjoint, and together they hold the solid
    r, a = np.meshgrid(np.linspace(0, 0.006, 4), np.linspace(0, 2 * np.pi, 10, endpoint=False))
    holes = np.array([[x0 + ri * np.cos(ai), ri * np.sin(ai), z] for x0 in (-0.025, 0.025)
                      for ri, ai in zip(r.ravel(), a.ravel()) for z in (0.001, 0.008, 0.015)])
    holes = holes @ R[:3, :3].T
    assert not _covering(pieces, holes).any()


def test_blind_hole_and_collar_stack_slabs():
    """A blind hole is a solid slab under a holed one; a shaft with a collar is three round slabs, and the T-handle
    (a bored hub under a bar) four; volumes as the manifold booleans give them."""
    block = _blind_hole_block()
    pieces = prism_pieces(block)
    heights = sorted({round(float(np.ptp(v[:, 2])), 6) for v, _ in pieces})
    assert heights == [0.02]                                   # two 20 mm slabs: solid, then holed
    assert sum(1 for v, _ in pieces if v[:, 2].min() < 1e-9) == 1    # the floor is one box
    shaft = trimesh.boolean.union([_cyl(0.009, 0, 0.076), _cyl(0.017, 0.038, 0.046)], engine="manifold")
    assert len(prism_pieces(shaft)) == 3
    hub = trimesh.boolean.difference([_cyl(0.015, 0, 0.0255), _cyl(0.009, -0.001, 0.022)], engine="manifold")
    bar = trimesh.creation.box(extents=(0.08, 0.016, 0.016))
    bar.apply_translation((0, 0, 0.033))
    handle = trimesh.boolean.union([hub, bar], engine="manifold")
    pieces = prism_pieces(handle)
    assert sum(trimesh.Trimesh(v, f).volume for v, f in pieces) == pytest.approx(handle.volume, rel=1e-6)


def test_not_a_stack_of_extrusions_is_refused():
    """A chamfered hole (a cone) is no stack of prisms along any axis: None, so the caller uses CoACD."""
    cone = trimesh.creation.cone(radius=0.01, height=0.02, sections=SIDES)
    cone.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0]))
    cone.apply_translation((0, 0, 0.041))
    countersunk = trimesh.boolean.difference([_box(0.06, 0.06, 0.04), cone], engine="manifold")
    assert prism_pieces(countersunk) is None


def test_convex_partition_of_a_square_with_a_square_hole():
    """Hand-checkable: a 4 x 4 square less a centred 2 x 2 square; convex pieces, area 12, at least 4 of them."""
    import shapely

    ring = shapely.Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (1, 3), (3, 3), (3, 1)]])
    polys = convex_partition(ring)
    shapes = [shapely.Polygon(p) for p in polys]
    assert all(s.is_valid and s.area > 0 and abs(s.convex_hull.area - s.area) < 1e-12 for s in shapes)
    assert sum(s.area for s in shapes) == pytest.approx(12.0)
    assert len(shapes) >= 4 and shapely.union_all(shapes).symmetric_difference(ring).area < 1e-12


def test_pin_drops_into_the_blind_hole_and_rests_on_its_floor(tmp_path):
    """In physics a 5 mm pin let go 5 mm above the block, 0.5 mm off the hole's axis, falls into the 6.5 mm hole
    and stands on its floor 20 mm down (a filled hull would hold it on the top face, 20 mm higher)."""
    world = sim_world(Cell.load(ASSETS / "demo_cell.yaml"))
    block_mesh, pin_mesh = _blind_hole_block(), _cyl(0.005, 0.0, 0.04)
    X_WA = np.asarray(next(p for p in world.parts if p.name == "block").X_WP)
    X_WA[:3, :3] = np.eye(3)
    X_WA[2, 3] = world.table.height_m
    X_WB = X_WA.copy()
    X_WB[:3, 3] += [0.0005, 0.0, 0.045]

    def part(name, mesh, X):
        path = tmp_path / f"{name}.stl"
        mesh.export(path)
        mass = 1200 * mesh.volume
        return SimPart(name=name, mesh=path, mass_kg=mass, com_m=tuple(mesh.center_mass),
                       inertia_kg_m2=tuple(map(tuple, mesh.moment_inertia * 1200)), X_WP=X.tolist())

    w = world.model_copy(update={"parts": (part("block", block_mesh, X_WA), part("pin", pin_mesh, X_WB))})
    sm = build_model(w, CONTROLLER_ORDER)
    m, d = sm.model, mujoco.MjData(sm.model)
    d.qpos[sm.qpos_adr] = d.ctrl[sm.act_pos] = rest_in_controller_order(Cell.load(ASSETS / "demo_cell.yaml"))
    mujoco.mj_forward(m, d)
    for _ in range(int(1.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    pin_z = d.xpos[sm.part_bodies["pin"]][2] - d.xpos[sm.part_bodies["block"]][2]
    assert pin_z == pytest.approx(0.020, abs=5e-4)             # on the hole's floor
    tilt = np.degrees(np.arccos(np.clip(d.xmat[sm.part_bodies["pin"]][8], -1, 1)))
    assert tilt < 2.0
    dof = sm.part_dof["pin"]
    assert np.linalg.norm(d.qvel[dof:dof + 3]) < 1e-3          # at rest


def test_bored_block_meets_the_table_through_its_hull(tmp_path):
    """A block with a through bore resting on the table makes 4 table contacts (its hull's face), not 4 per prism
    around the bore (200 before); a part's pieces never touch the table."""
    world = sim_world(Cell.load(ASSETS / "demo_cell.yaml"))
    bored = trimesh.boolean.difference([_box(0.06, 0.06, 0.04), _cyl(0.011, -0.001, 0.041)], engine="manifold")
    path = tmp_path / "bored.stl"
    bored.export(path)
    X = np.eye(4)
    X[:3, 3] = [0.42, -0.27, world.table.height_m + 0.0005]
    part = SimPart(name="bored", mesh=path, mass_kg=1200 * bored.volume, com_m=tuple(bored.center_mass),
                   inertia_kg_m2=tuple(map(tuple, bored.moment_inertia * 1200)), X_WP=X.tolist())
    sm = build_model(world.model_copy(update={"parts": (part,)}), CONTROLLER_ORDER)
    m, d = sm.model, mujoco.MjData(sm.model)
    d.qpos[sm.qpos_adr] = d.ctrl[sm.act_pos] = rest_in_controller_order(Cell.load(ASSETS / "demo_cell.yaml"))
    mujoco.mj_forward(m, d)
    for _ in range(int(0.3 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    table = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "table")
    on_table = [c for c in d.contact[:d.ncon] if table in (c.geom1, c.geom2)]
    assert 1 <= len(on_table) <= 4
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, c.geom1 + c.geom2 - table) for c in on_table}
    assert names == {"bored_table_hull"}
    assert abs(d.xpos[sm.part_bodies["bored"]][2] - world.table.height_m) < 2e-4      # resting on the table
    assert sum(1 for g in range(m.ngeom) if m.geom_bodyid[g] == sm.part_bodies["bored"]) == 64 + 1
