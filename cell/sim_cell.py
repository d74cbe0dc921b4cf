"""The cell's side of the physics simulation: the world file the sim backend is generated from, and a camera
that renders the simulated parts with the project's synthetic renderer (no GPU or GL).

The camera is the only way the workflow learns where the simulated parts are: true poses go into the renderer,
images come out, perception estimates poses from them like from a real camera.
"""

from __future__ import annotations

from typing import Iterator

import numpy as np

from cell.build import Cell
from cell.vision import synthetic_camera, synthetic_scene
from drivers.backends.sim.observer import SimObserver
from drivers.backends.sim.world import SimGripper, SimPart, SimTable, SimWorld
from perception.sources import Frame, FrameSource, SyntheticSource

SIM_FRICTION = 0.5          # the sim's default Coulomb mu (the planner keeps its own, more cautious 0.3)


def sim_world(cell: Cell, friction: float = SIM_FRICTION, seed: int = 0) -> SimWorld:
    """The sim's plain inputs from the cell: URDF, table, parts at their initial poses with mass and inertia."""
    c = cell.config
    parts = []
    poses = cell.initial_poses()
    for name, model in cell.parts.items():
        mesh = model.mesh
        inertia = np.asarray(mesh.moment_inertia) * (model.mass_kg / mesh.volume)  # trimesh: density 1, about COM
        pc = c.parts[name]
        parts.append(SimPart(name=name, mesh=pc.mesh, scale=pc.scale, mass_kg=model.mass_kg,
                             com_m=tuple(float(v) for v in model.com),
                             inertia_kg_m2=tuple(tuple(float(v) for v in row) for row in inertia),
                             X_WP=poses[name].tolist()))
    g = cell.gripper
    t = c.table
    return SimWorld(
        urdf=c.robot.urdf, hands={arm: a.tip_link for arm, a in c.robot.arms.items()},
        table=SimTable(height_m=t.height_m, x_range_m=t.x_range_m, y_range_m=t.y_range_m, thickness_m=t.thickness_m),
        parts=tuple(parts),
        gripper=SimGripper(X_LG=g.X_J5G.tolist(), max_opening_m=g.max_opening_m, finger_length_m=g.finger_length_m,
                           finger_width_m=g.finger_width_m, finger_thickness_m=g.finger_thickness_m,
                           pad_length_m=g.pad_length_m, palm_depth_m=g.palm_depth_m, palm_width_m=g.palm_width_m,
                           palm_height_m=g.palm_height_m, close_time_s=max(c.gripper.close_time_s, 1e-3)),
        friction=friction, seed=seed)


def observer(cell: Cell) -> SimObserver:
    """A (not yet opened) observer of the cell's sim-only keys."""
    z = cell.config.driver.zenoh
    return SimObserver(cell.config.cell_id, connect=[z.bridge_endpoint],
                       zenoh_config_file=str(z.client_config_file) if z.client_config_file else None,
                       lease_ms=z.lease_ms)


class SimCamera:
    """The cell's synthetic camera looking at the simulated cell: `source(n)` renders n frames of it now."""

    def __init__(self, cell: Cell, obs: SimObserver, seed: int = 0) -> None:
        self.cell, self.obs, self.seed = cell, obs, seed
        self._shots = 0

    def source(self, n_frames: int = 3) -> SyntheticSource:
        """A frame source of the parts where the physics has them at this moment (new noise per call)."""
        poses, _ = self.obs.part_poses()
        self._shots += 1
        cam = synthetic_camera(self.cell, seed=self.seed + self._shots)
        scene = synthetic_scene(self.cell, poses)
        return SyntheticSource(cam, lambda i: scene, n_frames)


class SimCameraSource(FrameSource):
    """`--source sim`: n frames of the parts where the bridge's sim-only key has them when the frames are first
    read (a short zenoh session of its own); the sim backend, or the mock started with parts."""

    _shots = 0          # each source of the process renders with new noise, repeatably

    def __init__(self, cell: Cell, n_frames: int = 4) -> None:
        self.cell, self.n_frames = cell, n_frames
        self._source: SyntheticSource | None = None

    def frames(self) -> Iterator[Frame]:
        if self._source is None:
            with observer(self.cell) as obs:
                SimCameraSource._shots += 1
                self._source = SimCamera(self.cell, obs, seed=1000 + SimCameraSource._shots).source(self.n_frames)
        yield from self._source.frames()


def settled_X_AB(cell: Cell, world: SimWorld, X_AB: np.ndarray, drop_m: float = 0.005,
                 settle_s: float = 1.0) -> np.ndarray:
    """The pair's relative pose as the physics assembles it: the first part at its initial pose on the table, the
    second let go `drop_m` above X_AB on it, stepped `settle_s` (the robot holding its rest pose)."""
    import mujoco

    from cell.robot_link import rest_in_controller_order
    from drivers.backends.sim.model import build_model
    from drivers.limits import CONTROLLER_ORDER

    a, b = cell.part_names
    by_name = {p.name: p for p in world.parts}
    X_WA = np.asarray(by_name[a].X_WP)
    X_WB = X_WA @ X_AB
    X_WB[:3, 3] += [0.0, 0.0, drop_m]
    parts = (by_name[a], by_name[b].model_copy(update={"X_WP": X_WB.tolist()}))
    sm = build_model(world.model_copy(update={"parts": parts}), CONTROLLER_ORDER)
    m, d = sm.model, mujoco.MjData(sm.model)
    d.qpos[sm.qpos_adr] = d.ctrl[sm.act_pos] = rest_in_controller_order(cell)
    mujoco.mj_forward(m, d)
    for _ in range(int(round(settle_s / m.opt.timestep))):
        mujoco.mj_step(m, d)

    def pose(name: str) -> np.ndarray:
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = d.xmat[sm.part_bodies[name]].reshape(3, 3), d.xpos[sm.part_bodies[name]]
        return X

    return np.linalg.inv(pose(a)) @ pose(b)


def sim_teach_source(cell: Cell, X_AB: np.ndarray, n_frames: int = 12, seed: int = 0) -> SyntheticSource:
    """Teach frames of the pair assembled at X_AB (as the physics settled it), swept in the air in front of the
    camera as a person teaching would hold it, rendered with the synthetic renderer."""
    from cell.vision import synthetic_teach_pose

    a, b = cell.part_names
    X_1P = {a: np.eye(4), b: np.asarray(X_AB)}
    cam = synthetic_camera(cell, seed=seed)
    return SyntheticSource(cam, lambda i: synthetic_scene(cell, {p: synthetic_teach_pose(i, n_frames) @ X
                                                                 for p, X in X_1P.items()}), n_frames)
