"""`cell info`: what a cell file describes, as a dict and as a short human summary."""

from __future__ import annotations

from pathlib import Path

from cell.build import Cell
from cell.errors import CellError
from planner.cache import cached_grasps, GraspCache
from planner.grasps import GraspSettings
from planner.grasps import GraspError
from planner.placements import PlacementError, stable_placements


def grasp_settings(cell: Cell) -> GraspSettings:
    """The planner's grasp settings from the cell file."""
    g = cell.config.planning.grasp
    return GraspSettings(mu=g.friction_coefficient, n_rotations=g.hand_rotations, seed=g.seed)


def grasp_cache(cell: Cell) -> GraspCache | None:
    d = cell.config.planning.cache_dir
    return GraspCache(d) if d is not None else GraspCache()


def cell_info(cell: Cell) -> dict:
    """Robot, arms, parts (volume, mass, placements, grasps), table and positions of a cell."""
    cfg = cell.config
    robot = cell.robot
    parts = {}
    for name, part in cell.parts.items():
        try:
            placements = stable_placements(part, ratio=cfg.planning.stability_ratio)
        except PlacementError:     # stable on no face: a part that is never a base
            placements = []
        try:
            grasps = cached_grasps(part, cell.gripper, grasp_settings(cell), cache=grasp_cache(cell))
        except GraspError:         # e.g. wider than the stroke
            grasps = ()
        parts[name] = {
            "mesh": str(cfg.parts[name].mesh),
            "extent_m": [round(float(v), 4) for v in part.mesh.extents],
            "volume_cm3": round(float(part.mesh.volume) * 1e6, 2),
            "mass_kg": round(part.mass_kg, 4),
            "com_m": [round(float(v), 4) for v in part.com],
            "stable_placements": len(placements),
            "grasps": len(grasps),
        }
    return {
        "cell_id": cfg.cell_id,
        "robot": {"urdf": str(cfg.robot.urdf), "joints": robot.joint_names,
                  "arms": {a.value: list(s.joint_names) for a, s in robot.arms.items()},
                  "planning_velocity_rad_s": cfg.robot.planning_velocity_rad_s,
                  "planning_acceleration_rad_s2": cfg.robot.planning_acceleration_rad_s2},
        "gripper": {"max_opening_m": cell.gripper.max_opening_m, "tcp_in_J5_m": cell.gripper.X_J5G[:3, 3].tolist()},
        "table": {"height_m": cfg.table.height_m, "x_range_m": list(cfg.table.x_range_m),
                  "y_range_m": list(cfg.table.y_range_m)},
        "assembly_position_xy_m": list(cfg.assembly.position_xy_m),
        "regrasp_positions_xy_m": [list(p) for p in cfg.regrasp.positions_xy_m],
        "regrasp_yaws": cfg.regrasp.yaw_count,
        "relative_pose": relative_pose_info(cell),
        "parts": parts,
        "markers": _marker_size_report(cell),
    }


def _marker_size_report(cell: Cell) -> dict:
    from cell.vision import marker_size_report   # perception and OpenCV: only `cell info` needs them here

    return marker_size_report(cell)


def relative_pose_info(cell: Cell) -> dict:
    """X_AB and its source, or why there is none; with three or more parts, every part's assembled pose."""
    if len(cell.part_names) > 2:
        a = cell.config.assembly
        taught = a.teach_file is not None and Path(a.teach_file).is_file()
        try:
            poses = cell.assembled_poses()
        except CellError as exc:
            return {"source": f"none: {exc}", "xyz_m": None}
        where = f"from the teach file {a.teach_file}" if taught else "from CAD (assembly.poses)"
        return {"source": f"every part relative to {cell.part_names[0]} {where}", "xyz_m": None,
                "poses_xyz_m": {n: [round(float(v), 5) for v in X[:3, 3]] for n, X in poses.items()}}
    try:
        X_AB, source = cell.relative_pose_source()
    except CellError as exc:
        return {"source": f"none: {exc}", "xyz_m": None}
    return {"source": source, "xyz_m": [round(float(v), 5) for v in X_AB[:3, 3]]}


def format_info(info: dict) -> str:
    """A few lines a person reads."""
    lines = [f"cell {info['cell_id']}",
             f"  robot   {len(info['robot']['joints'])} joints, arms: {', '.join(info['robot']['arms'])} "
             f"(planning caps {info['robot']['planning_velocity_rad_s']} rad/s, "
             f"{info['robot']['planning_acceleration_rad_s2']} rad/s^2)",
             f"  gripper stroke 0-{info['gripper']['max_opening_m'] * 1000:.0f} mm",
             f"  table   top at z = {info['table']['height_m']} m, x {info['table']['x_range_m']}, "
             f"y {info['table']['y_range_m']}",
             f"  assembly at {info['assembly_position_xy_m']}, regrasp at {info['regrasp_positions_xy_m']} "
             f"x {info['regrasp_yaws']} yaws",
             f"  X_AB    {info['relative_pose']['source']}"
             + (f", offset {info['relative_pose']['xyz_m']} m" if info["relative_pose"]["xyz_m"] else "")]
    for name, p in info["parts"].items():
        lines.append(f"  part {name:<6} {p['extent_m']} m, {p['volume_cm3']} cm^3, {p['mass_kg']} kg, "
                     f"{p['stable_placements']} stable placements, {p['grasps']} grasps")
    lines += [f"  WARNING {w}" for w in info.get("markers", {}).get("warnings", [])]
    return "\n".join(lines)
