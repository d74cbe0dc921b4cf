"""Map a validated cell file onto the libraries' plain inputs: robot model, parts, collision world, poses."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from cell.config import CellConfig, load_cell
from cell.errors import CellError
from planner.collision import CollisionWorld, TableSpec
from planner.errors import PlannerError
from planner.gripper import GripperSpec
from planner.parts import PartModel
from planner.robot import Arm, ArmSpec, RobotModel

log = logging.getLogger(__name__)


def gripper_spec(cfg: CellConfig) -> GripperSpec:
    """The planner's gripper from the cell file's gripper section."""
    g = cfg.gripper
    return GripperSpec(
        max_opening_m=g.max_opening_m, finger_length_m=g.finger_length_m, finger_width_m=g.finger_width_m,
        finger_thickness_m=g.finger_thickness_m, pad_length_m=g.pad_length_m, palm_depth_m=g.palm_depth_m,
        palm_width_m=g.palm_width_m, palm_height_m=g.palm_height_m, mount_offset_m=g.mount_offset_m,
        open_margin_m=g.open_margin_m, opening=g.opening,
    )


MAX_MESH_FACES = 200_000        # a part mesh larger than this is refused (grasp planning would take minutes)


def load_part_model(name: str, mesh_path: Path, scale: float, density: float | None, mass: float | None,
                    com: tuple | None) -> PartModel:
    """Load, check and (only where trimesh can do it safely) repair a part mesh; lengths converted to m."""
    try:
        mesh = trimesh.load(mesh_path, force="mesh", process=False)   # as written: NaNs are not dropped silently
    except Exception as exc:
        raise CellError(f"parts.{name}.mesh = {mesh_path}: cannot be read as a mesh ({exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise CellError(f"parts.{name}.mesh = {mesh_path}: contains no triangles")
    if len(mesh.faces) > MAX_MESH_FACES:
        raise CellError(f"parts.{name}.mesh = {mesh_path}: {len(mesh.faces)} triangles is over the limit of "
                        f"{MAX_MESH_FACES}; decimate it (e.g. trimesh's simplify_quadric_decimation) and export again")
    bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
    if bad:
        raise CellError(f"parts.{name}.mesh = {mesh_path}: {bad} vertices are NaN or infinite; fix the export "
                        "(the mesh is refused, not repaired)")
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    mesh.apply_scale(scale)
    if not mesh.is_volume:
        repaired = mesh.copy()
        repaired.merge_vertices()
        trimesh.repair.fix_normals(repaired)
        trimesh.repair.fill_holes(repaired)
        if repaired.is_volume:
            log.warning("parts.%s.mesh = %s was not watertight; repaired by merging vertices, fixing normals and "
                        "filling holes (volume %.1f cm^3)", name, mesh_path, repaired.volume * 1e6)
            mesh = repaired
        else:
            raise CellError(f"parts.{name}.mesh = {mesh_path}: not a closed, consistently oriented volume "
                            f"(watertight={mesh.is_watertight}) and trimesh cannot repair it; export a watertight mesh")
    if mesh.volume < 1e-9:
        raise CellError(f"parts.{name}.mesh = {mesh_path}: degenerate (volume {mesh.volume:.3g} m^3)")
    try:
        return PartModel.from_mesh(name, mesh, com=None if com is None else np.asarray(com), mass_kg=mass,
                                   density_kg_m3=density if density is not None else 1000.0)
    except PlannerError as exc:
        raise CellError(f"parts.{name}: {exc}") from exc


def check_arm_chains(urdf: Path, arms: dict[str, tuple[tuple[str, ...], str]]) -> None:
    """Refuse an arm whose joints are not the last moving joints of one serial chain from the root to its tip_link."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError) as exc:
        raise CellError(f"robot.urdf = {urdf}: cannot be read ({exc})") from exc
    parent_of = {j.find("child").get("link"): (j.get("name"), j.get("type"), j.find("parent").get("link"))
                 for j in root.iter("joint") if j.find("child") is not None and j.find("parent") is not None}
    links = {link.get("name") for link in root.iter("link")}
    for arm, (joints, tip) in arms.items():
        if tip not in links:
            raise CellError(f"robot.arms.{arm}.tip_link = {tip!r} is not a link of {urdf.name}")
        chain, link = [], tip
        while link in parent_of and len(chain) < 1000:
            name, kind, link = parent_of[link]
            if kind in ("revolute", "prismatic", "continuous"):
                chain.append(name)
        chain.reverse()
        if tuple(chain[-len(joints):]) != tuple(joints):
            raise CellError(f"robot.arms.{arm}: joints {list(joints)} are not one serial chain ending at tip_link "
                            f"{tip!r}; the moving joints from the root to that link are {chain}")


@dataclass
class Cell:
    """A loaded cell: the validated file plus the library objects built from it (lazily, once)."""

    config: CellConfig
    path: Path

    @classmethod
    def load(cls, path: str | Path) -> "Cell":
        return cls(load_cell(path), Path(path).resolve())

    @property
    def part_names(self) -> list[str]:
        return self.config.part_names

    @cached_property
    def gripper(self) -> GripperSpec:
        return gripper_spec(self.config)

    @cached_property
    def robot(self) -> RobotModel:
        r = self.config.robot
        arms = {Arm(name): ArmSpec(tuple(a.joints), a.tip_link, r.torso_joint) for name, a in r.arms.items()}
        try:
            robot = RobotModel(r.urdf, self.gripper, arms)
        except PlannerError as exc:
            raise CellError(f"robot: {exc}") from exc
        check_arm_chains(Path(r.urdf), {name: (tuple(a.joints), a.tip_link) for name, a in r.arms.items()})
        return robot

    @cached_property
    def q_rest(self) -> np.ndarray:
        """The robot's rest (start) configuration from `robot.rest_pose_deg`."""
        try:
            return self.robot.q_from_named({k: np.deg2rad(v) for k, v in self.config.robot.rest_pose_deg.items()})
        except PlannerError as exc:
            raise CellError(f"robot.rest_pose_deg: {exc}") from exc

    @cached_property
    def parts(self) -> dict[str, PartModel]:
        return {name: load_part_model(name, p.mesh, p.scale, p.density_kg_m3, p.mass_kg, p.com_m)
                for name, p in self.config.parts.items()}

    @cached_property
    def table(self) -> TableSpec:
        t = self.config.table
        return TableSpec(t.height_m, tuple(t.x_range_m), tuple(t.y_range_m), t.thickness_m)

    @cached_property
    def world(self) -> CollisionWorld:
        return CollisionWorld(self.robot, self.table, {n: p.mesh for n, p in self.parts.items()}, q_rest=self.q_rest)

    def initial_poses(self) -> dict[str, np.ndarray]:
        """X_WP of each part from the cell file (perception overrides these at run time)."""
        missing = [n for n, p in self.config.parts.items() if p.initial_pose is None]
        if missing:
            raise CellError(f"parts {missing} have no initial_pose in {self.path}; give one or perceive the scene")
        return {n: p.initial_pose.matrix() for n, p in self.config.parts.items()}

    def relative_pose(self) -> np.ndarray:
        """X_AB, the second part in the first part's frame when assembled: from CAD or the teach file."""
        X_AB, source = self.relative_pose_source()
        log.info("assembled relative pose X_AB %s", source)
        return X_AB

    def relative_pose_source(self) -> tuple[np.ndarray, str]:
        """X_AB and where it came from, in words ("from the teach file …" or "from CAD …")."""
        a = self.config.assembly
        if a.teach_file is not None and Path(a.teach_file).is_file():
            from cell.teachfile import read_teach_file
            return read_teach_file(a.teach_file, tuple(self.config.part_names)), f"from the teach file {a.teach_file}"
        if a.relative_pose is not None:
            if a.teach_file is not None:
                log.warning("teach file %s does not exist: using the CAD relative pose from %s", a.teach_file,
                            self.path)
                return a.relative_pose.matrix(), f"from CAD (assembly.relative_pose; teach file {a.teach_file} missing)"
            return a.relative_pose.matrix(), "from CAD (assembly.relative_pose)"
        raise CellError(f"{self.path}: no assembly.relative_pose and no teach file "
                        f"({a.teach_file}); run `cell teach` first or give the pose from CAD")

    def assembled_poses(self) -> dict[str, np.ndarray]:
        """X_1P of every part in the first part's frame when assembled: the N-part teach file, else assembly.poses
        (with two parts, the relative pose as X_AB)."""
        names = self.config.part_names
        a = self.config.assembly
        if len(names) == 2 and a.poses is None:
            return {names[0]: np.eye(4), names[1]: self.relative_pose()}
        if a.teach_file is not None and Path(a.teach_file).is_file():
            from cell.teachfile import read_teach_poses
            return read_teach_poses(a.teach_file, tuple(names))
        given = a.poses or {}
        if a.teach_file is not None:
            log.warning("teach file %s does not exist: using the CAD assembled poses from %s", a.teach_file, self.path)
        missing = [n for n in names[1:] if n not in given]
        if missing:
            raise CellError(f"{self.path}: assembly.poses gives no pose for part(s) {missing} and there is no teach "
                            f"file ({a.teach_file}); give each part's pose relative to {names[0]!r} "
                            "or run `cell teach`")
        return {n: (np.eye(4) if n == names[0] else given[n].matrix()) for n in names}
