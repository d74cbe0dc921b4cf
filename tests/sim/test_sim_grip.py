"""The pads' contact with a light part: a 40 N squeeze of a 4 g pin stays on its surface and holds it."""

from __future__ import annotations

import mujoco
import numpy as np
import trimesh

from cell.build import Cell
from cell.robot_link import rest_in_controller_order
from cell.sim_cell import sim_world
from drivers.backends.sim.model import build_model
from drivers.backends.sim.world import SimPart
from drivers.limits import CONTROLLER_ORDER
from planner.robot import Arm
from tests.conftest import ASSETS

RADIUS_M, LENGTH_M, DENSITY = 0.0035, 0.08, 1200.0      # the catalogue's tall pin: 3.7 g


def _pin_in_the_right_hand(tmp_path):
    """The demo world with one part, a thin pin lying across the right hand's open jaws at its TCP."""
    cell = Cell.load(ASSETS / "demo_cell.yaml")
    world = sim_world(cell)
    pin = trimesh.creation.cylinder(radius=RADIUS_M, height=LENGTH_M, sections=64)
    pin.apply_translation((0, 0, LENGTH_M / 2))
    path = tmp_path / "pin.stl"
    pin.export(path)
    q = rest_in_controller_order(cell)
    X_WG = cell.robot.fk_tcp(Arm.RIGHT, cell.q_rest)
    X_GP = np.eye(4)
    X_GP[:3, :3] = np.column_stack([[0, 0, -1], [0, 1, 0], [1, 0, 0]])      # the pin's axis z_P along x_G
    X_GP[:3, 3] = [-LENGTH_M / 2, 0, 0]
    part = SimPart(name="pin", mesh=path, mass_kg=DENSITY * pin.volume, com_m=tuple(pin.center_mass),
                   inertia_kg_m2=tuple(map(tuple, pin.moment_inertia * DENSITY)), X_WP=(X_WG @ X_GP).tolist())
    sm = build_model(world.model_copy(update={"parts": (part,)}), CONTROLLER_ORDER)
    d = mujoco.MjData(sm.model)
    d.qpos[sm.qpos_adr] = d.ctrl[sm.act_pos] = q
    d.qpos[sm.finger_joints["right"]] = world.gripper.max_opening_m / 2
    d.ctrl[sm.finger_acts["right"]] = -0.01          # closing: the servo pushes at its force limit
    mujoco.mj_forward(sm.model, d)
    return sm, d, X_WG


def test_squeezed_light_pin_keeps_the_pads_on_its_surface_and_is_held(tmp_path):
    """With gravity off the jaws close on the 7 mm pin: each pad ends within 0.4 mm of its surface (MuJoCo's
    default impedance let them sink 5 mm, to the jaws' stop); then with gravity on the pin hangs in the grasp."""
    sm, d, X_WG = _pin_in_the_right_hand(tmp_path)
    m = sm.model
    gravity = m.opt.gravity.copy()
    m.opt.gravity[:] = 0
    for _ in range(int(0.5 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    half = d.qpos[sm.finger_joints["right"]]
    assert np.all(half > RADIUS_M - 4e-4), half            # the pad faces sit at +-half along y_G
    grip = sum(abs(d.actuator_force[a]) for a in sm.finger_acts["right"]) / 2
    assert grip > 0.99 * 40.0                                # the full squeeze is on the pin
    m.opt.gravity[:] = gravity
    z0 = d.xpos[sm.part_bodies["pin"]].copy()
    for _ in range(int(0.5 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert np.linalg.norm(d.xpos[sm.part_bodies["pin"]] - z0) < 5e-4      # held: no slip out of the jaws
