"""Stable placements of a part on a horizontal surface (convex-hull facets + COM) and intermediate table poses.

Frames: `P` the part, `T` the table surface (z_T up, origin on the surface), `W` the robot base with the table
plane at z = h_t and z_W parallel to z_T. A placement `X_TP` puts one hull facet on z_T = 0 with the part above it
and the centre of mass projected onto the T origin.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from planner.errors import PlannerError
from planner.parts import PartModel

log = logging.getLogger(__name__)


class PlacementError(PlannerError):
    """No stable placement, or bad placement input."""


@dataclass(frozen=True)
class Placement:
    """One stable resting pose of a part on z_T = 0."""

    id: int
    X_TP: np.ndarray             # 4x4, part in the table frame
    margin: float                # d / h (dimensionless stability margin)
    support_distance_m: float    # d: projected COM to support-polygon boundary
    com_height_m: float          # h: COM above the table
    normal_P: np.ndarray         # outward facet normal in the part frame (points down when placed)
    support_polygon_T: np.ndarray  # (K, 2) CCW vertices of the support polygon in the table frame (m)
    probability: float | None = None  # trimesh quasi-static estimate, if asked for


@dataclass(frozen=True)
class IntermediatePlacement:
    """A stable placement at a table position and yaw, posed in the world frame."""

    id: int
    placement_id: int
    yaw_rad: float
    position_xy: np.ndarray      # (2,) in W (m)
    X_WP: np.ndarray             # 4x4


def hull_facets(hull: trimesh.Trimesh) -> list[tuple[np.ndarray, np.ndarray]]:
    """Planar facets of a convex hull as `(face_indices, outward_normal)`: merged coplanar faces + lone triangles."""
    facets = [(np.asarray(f), np.asarray(n)) for f, n in zip(hull.facets, hull.facets_normal)]
    in_facet = np.zeros(len(hull.faces), dtype=bool)
    for faces, _ in facets:
        in_facet[faces] = True
    for face in np.flatnonzero(~in_facet):
        facets.append((np.array([face]), np.asarray(hull.face_normals[face])))
    return facets


def _table_rotation(normal_P: np.ndarray) -> np.ndarray:
    """R_TP turning the outward facet normal to −z_T; yaw fixed by keeping the part's x (or y) axis in x_T z_T."""
    z_T_in_P = -normal_P
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal_P[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x_T_in_P = ref - ref.dot(z_T_in_P) * z_T_in_P
    x_T_in_P /= np.linalg.norm(x_T_in_P)
    R_PT = np.column_stack([x_T_in_P, np.cross(z_T_in_P, x_T_in_P), z_T_in_P])
    return R_PT.T


def _polygon_margin(poly: np.ndarray) -> float:
    """Signed distance from the origin to the boundary of a CCW convex polygon (negative when outside)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    edge = b - a
    # inward normal of a CCW edge is (-ey, ex); signed distance of the origin to each edge line
    inward = np.column_stack([-edge[:, 1], edge[:, 0]]) / np.linalg.norm(edge, axis=1)[:, None]
    return float(np.min(np.einsum("ij,ij->i", -a, inward)))


def stable_placements(
    part: PartModel, *, ratio: float = 0.1, with_probability: bool = False
) -> list[Placement]:
    """Stable placements of `part` with d/h >= `ratio`, sorted by margin (highest first); ids 0..n-1 in that order."""
    if not (np.isfinite(ratio) and ratio >= 0):
        raise PlacementError(f"stability ratio {ratio!r} must be finite and >= 0 (default 0.1)")
    hull = part.hull
    facets = hull_facets(hull)
    found = []
    n_projected_inside = 0
    best = -np.inf
    for faces, normal in facets:
        R_TP = _table_rotation(normal)
        plane_point = hull.vertices[hull.faces[faces[0], 0]]
        h = float(normal.dot(plane_point - part.com))  # COM height over the facet plane
        if h <= 1e-9:
            continue  # COM on or beyond the facet plane: the part would sit with its COM at/below the table
        com_proj = part.com + h * normal
        verts = np.unique(hull.faces[faces].ravel())
        pts_T = (hull.vertices[verts] - com_proj) @ R_TP.T
        poly = pts_T[ConvexHull(pts_T[:, :2]).vertices, :2]  # scipy returns 2-D hull vertices CCW
        d = _polygon_margin(poly)
        if d <= 0:
            continue
        n_projected_inside += 1
        best = max(best, d / h)
        if d / h < ratio:
            continue
        X_TP = np.eye(4)
        X_TP[:3, :3] = R_TP
        X_TP[:3, 3] = -R_TP @ com_proj
        found.append((d / h, d, h, normal, X_TP, poly))
    if not found:
        if n_projected_inside == 0:
            reason = "its centre of mass projects outside every hull facet"
        else:
            reason = f"the best stability margin d/h is {best:.3f}, below the ratio {ratio}"
        raise PlacementError(
            f"part {part.name!r} has no stable placement: {reason} "
            f"(COM {np.round(part.com, 4).tolist()} m, {len(facets)} hull facets); "
            "check the centre of mass or lower the stability ratio"
        )
    # deterministic order: margin descending, ties broken by the facet normal
    found.sort(key=lambda f: (-round(f[0], 9), *np.round(f[3], 9)))
    probs = _trimesh_probabilities(part, [f[3] for f in found]) if with_probability else [None] * len(found)
    placements = [
        Placement(id=i, X_TP=X, margin=float(m), support_distance_m=float(d), com_height_m=float(h),
                  normal_P=n.copy(), support_polygon_T=poly, probability=p)
        for i, ((m, d, h, n, X, poly), p) in enumerate(zip(found, probs))
    ]
    log.debug("part %s: %d stable placements (ratio %.3f)", part.name, len(placements), ratio)
    return placements


def _trimesh_probabilities(part: PartModel, normals: list[np.ndarray]) -> list[float | None]:
    """trimesh's quasi-static probability for each facet normal (None where trimesh found no such pose)."""
    transforms, probs = trimesh.poses.compute_stable_poses(part.mesh, center_mass=part.com)
    # trimesh's pose sends the resting facet normal to −z, so the part-frame normal is R^T (0, 0, −1)
    down_P = -np.asarray(transforms)[:, 2, :3]
    out: list[float | None] = []
    for n in normals:
        cos = down_P @ n
        k = int(np.argmax(cos)) if len(cos) else -1
        out.append(float(probs[k]) if k >= 0 and cos[k] > 0.999 else None)
    return out


def intermediate_placements(
    placements: list[Placement], positions_xy: np.ndarray, yaw_count: int, h_t: float
) -> list[IntermediatePlacement]:
    """Every placement x position x evenly spaced yaw (k·2π/yaw_count) posed in W on the table plane z = h_t."""
    positions_xy = np.atleast_2d(np.asarray(positions_xy, dtype=np.float64))
    if positions_xy.ndim != 2 or positions_xy.shape[1] != 2 or not np.all(np.isfinite(positions_xy)):
        raise PlacementError(f"positions_xy must be finite (N, 2) metres in W, got shape {positions_xy.shape}")
    if not isinstance(yaw_count, (int, np.integer)) or yaw_count < 1:
        raise PlacementError(f"yaw_count = {yaw_count!r} must be an integer >= 1 (e.g. 8)")
    if not np.isfinite(h_t):
        raise PlacementError(f"table height h_t = {h_t!r} must be finite (m)")
    yaws = np.arange(yaw_count) * (2.0 * np.pi / yaw_count)
    R_yaw = Rotation.from_euler("z", yaws[:, None]).as_matrix()
    out = []
    for placement in placements:
        for xy in positions_xy:
            for yaw, R in zip(yaws, R_yaw):
                X_WT = np.eye(4)
                X_WT[:3, :3] = R
                X_WT[:3, 3] = (xy[0], xy[1], h_t)
                out.append(IntermediatePlacement(id=len(out), placement_id=placement.id, yaw_rad=float(yaw),
                                                 position_xy=xy.copy(), X_WP=X_WT @ placement.X_TP))
    return out
