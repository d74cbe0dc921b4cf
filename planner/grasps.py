"""Free-space antipodal grasps of a parallel gripper on a part, as a batch in the part frame P.

Pipeline (cheap to expensive): seeded surface samples → thinning to an even spacing → edge-margin filter →
inward ray cast (embree) → friction cone and stroke → hand rotations about the closing axis → palm and the
volume each finger sweeps from the open width to its contact vs the part's exact BVH mesh (coal) → near-duplicate
pruning → sort by score (grasp-axis distance from the COM).
TCP frame G as in `planner.gripper`: y_G along p1 − p0, z_G the approach, origin at (p0 + p1) / 2.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import coal
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from planner.collision import mesh_to_bvh
from planner.errors import PlannerError
from planner.gripper import GripperSpec
from planner.parts import PartModel

log = logging.getLogger(__name__)

_RAY_OFFSET_M = 1e-5  # embree is float32: start rays just inside the surface
_CONTACT_GAP_M = 2.5e-4  # a closing finger's swept box stops this short of its contact point


class GraspError(PlannerError):
    """No grasp for a part, or bad grasp settings."""


@dataclass(frozen=True)
class GraspSettings:
    """Knobs of the antipodal grasp planner (lengths in m, angles in rad)."""

    mu: float = 0.3                       # Coulomb friction coefficient: cone half-angle atan(mu)
    n_rotations: int = 8                  # hand rotations about the closing axis
    n_samples: int = 4000                 # raw surface samples before thinning
    sample_spacing_m: float = 0.005       # minimum distance between kept contact samples
    edge_margin_m: float = 0.003          # contact distance to the nearest sharp edge (finger pad must fit)
    sharp_edge_angle_rad: float = math.radians(20.0)  # dihedral angle that makes a mesh edge an "edge"
    dedup_position_m: float = 0.004       # grasps closer than this ...
    dedup_angle_rad: float = math.radians(15.0)  # ... and turned less than this are duplicates
    seed: int = 0

    def __post_init__(self) -> None:
        checks = {  # name -> (holds, what would be valid)
            "mu": (self.mu > 0, "> 0"),
            "n_rotations": (self.n_rotations >= 1, "an integer >= 1"),
            "n_samples": (self.n_samples >= 1, "an integer >= 1"),
            "sample_spacing_m": (self.sample_spacing_m >= 0, ">= 0 m"),
            "edge_margin_m": (self.edge_margin_m >= 0, ">= 0 m"),
            "sharp_edge_angle_rad": (0 < self.sharp_edge_angle_rad < math.pi, "in (0, pi) rad"),
            "dedup_position_m": (self.dedup_position_m >= 0, ">= 0 m"),
            "dedup_angle_rad": (self.dedup_angle_rad >= 0, ">= 0 rad"),
        }
        for name, (ok, valid) in checks.items():
            value = getattr(self, name)
            if not (np.isfinite(value) and ok):
                raise GraspError(f"grasp setting {name} = {value!r} is invalid; it must be finite and {valid}")


@dataclass(frozen=True)
class Grasp:
    """One grasp `{p0, p1, R}` in the part frame: contacts (m), TCP pose X_PG, jaw width (m), score (m)."""

    id: int
    p0: np.ndarray
    p1: np.ndarray
    X_PG: np.ndarray
    width: float
    score: float


@dataclass(frozen=True)
class GraspSet:
    """All grasps of one part as arrays, sorted by score (best first); `ids` are stable for a given input."""

    ids: np.ndarray      # (N,) int64
    X_PG: np.ndarray     # (N, 4, 4)
    p0: np.ndarray       # (N, 3) part frame, m
    p1: np.ndarray       # (N, 3)
    widths: np.ndarray   # (N,) m
    scores: np.ndarray   # (N,) m, distance of the grasp axis from the COM

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int) -> Grasp:
        return Grasp(id=int(self.ids[i]), p0=self.p0[i], p1=self.p1[i], X_PG=self.X_PG[i],
                     width=float(self.widths[i]), score=float(self.scores[i]))

    def grasps(self) -> list[Grasp]:
        """The grasps as a list of `Grasp` records."""
        return [self[i] for i in range(len(self))]

    def arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays, e.g. for `np.savez`."""
        return {"ids": self.ids, "X_PG": self.X_PG, "p0": self.p0, "p1": self.p1,
                "widths": self.widths, "scores": self.scores}


def empty_grasp_set() -> GraspSet:
    """A grasp set with no grasps (a part the gripper cannot hold)."""
    return GraspSet(np.zeros(0, np.int64), np.zeros((0, 4, 4)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                    np.zeros(0))


def smallest_width(part: PartModel) -> float:
    """Smallest hull width over its face normals (m): an upper bound of the minimum (3-D: maybe edge–edge)."""
    projections = part.hull.vertices @ part.hull.face_normals.T
    return float(np.min(projections.max(axis=0) - projections.min(axis=0)))


def plan_grasps(part: PartModel, gripper: GripperSpec, settings: GraspSettings | None = None) -> GraspSet:
    """Antipodal, collision-free, pruned grasps of `part` for `gripper`, in the part frame."""
    s = settings or GraspSettings()
    mesh = part.mesh
    p0, n0 = _contact_samples(mesh, s)
    p0, p1 = _antipodal_pairs(mesh, p0, n0, s)
    widths = np.linalg.norm(p1 - p0, axis=1)
    in_stroke = (widths >= gripper.min_opening_m) & (widths <= gripper.max_opening_m)
    if not np.any(in_stroke):
        raise GraspError(
            f"part {part.name!r} has no grasp: its smallest width is {smallest_width(part):.4f} m"
            + (f" and its narrowest antipodal pair {widths.min():.4f} m" if len(widths) else "")
            + f", but the gripper stroke is [{gripper.min_opening_m}, {gripper.max_opening_m}] m"
        )
    p0, p1, widths = p0[in_stroke], p1[in_stroke], widths[in_stroke]
    X_PG = _hand_poses(p0, p1, s.n_rotations)
    widths = np.repeat(widths, s.n_rotations)
    p0, p1 = np.repeat(p0, s.n_rotations, axis=0), np.repeat(p1, s.n_rotations, axis=0)
    free = _collision_free(mesh, gripper, X_PG, widths)
    X_PG, p0, p1, widths = X_PG[free], p0[free], p1[free], widths[free]
    scores = _axis_distance(part.com, p0, p1)
    order = np.lexsort((np.arange(len(scores)), np.round(scores, 9)))
    keep = order[_prune(X_PG[order], s.dedup_position_m, s.dedup_angle_rad)]
    if len(keep) == 0:
        raise GraspError(
            f"part {part.name!r}: {int(in_stroke.sum())} antipodal pairs fit the stroke but every hand pose "
            "collides with the part; check gripper sizes or allow more hand rotations"
        )
    log.info("part %s: %d grasps (%d pairs in stroke, %d collision-free poses)",
             part.name, len(keep), int(in_stroke.sum()), int(free.sum()))
    return GraspSet(ids=np.arange(len(keep), dtype=np.int64), X_PG=X_PG[keep], p0=p0[keep], p1=p1[keep],
                    widths=widths[keep], scores=scores[keep])


def _contact_samples(mesh: trimesh.Trimesh, s: GraspSettings) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced surface points at least `edge_margin_m` from sharp edges, with their outward normals."""
    pts, face = trimesh.sample.sample_surface(mesh, s.n_samples, seed=s.seed)
    pts = np.asarray(pts)
    keep = _thin(pts, s.sample_spacing_m)
    pts, face = pts[keep], face[keep]
    far = _edge_distance(mesh, pts, s.sharp_edge_angle_rad) >= s.edge_margin_m
    return pts[far], mesh.face_normals[face[far]]


def _thin(pts: np.ndarray, radius: float) -> np.ndarray:
    """Greedy Poisson-disk thinning in sample order: indices of points with no earlier kept point within radius."""
    if radius <= 0:
        return np.arange(len(pts))
    neighbours = cKDTree(pts).query_ball_point(pts, r=radius)
    alive = np.ones(len(pts), dtype=bool)
    kept = []
    for i, near in enumerate(neighbours):
        if alive[i]:
            kept.append(i)
            alive[near] = False
    return np.asarray(kept, dtype=np.int64)


def _edge_distance(mesh: trimesh.Trimesh, pts: np.ndarray, angle: float) -> np.ndarray:
    """Distance (m) from each point to the nearest sharp or open mesh edge; conservative for the pad-fit test."""
    sharp = mesh.face_adjacency_edges[mesh.face_adjacency_angles > angle]
    open_edges = mesh.edges_sorted[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)]
    edges = np.vstack([sharp, open_edges]) if len(open_edges) else sharp
    if len(edges) == 0:
        return np.full(len(pts), np.inf)
    a, b = mesh.vertices[edges[:, 0]], mesh.vertices[edges[:, 1]]
    ab = b - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    best = np.full(len(pts), np.inf)
    for start in range(0, len(pts), 512):  # chunks bound the (points x edges) temporaries
        q = pts[start:start + 512, None, :]
        t = np.clip(np.einsum("pej,ej->pe", q - a, ab) / ab2, 0.0, 1.0)
        closest = a + t[..., None] * ab
        best[start:start + 512] = np.sqrt(np.min(np.sum((q - closest) ** 2, axis=2), axis=1))
    return best


def _antipodal_pairs(
    mesh: trimesh.Trimesh, p0: np.ndarray, n0: np.ndarray, s: GraspSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Cast from each contact along −n0; keep pairs whose far normal lies in the friction cone of the closing axis."""
    if len(p0) == 0:
        return np.empty((0, 3)), np.empty((0, 3))
    locs, ray, tri = mesh.ray.intersects_location(p0 - n0 * _RAY_OFFSET_M, -n0, multiple_hits=False)
    p0, n0 = p0[ray], n0[ray]
    n1 = mesh.face_normals[tri]
    axis = locs - p0
    width = np.linalg.norm(axis, axis=1)
    ok = width > 2 * _RAY_OFFSET_M
    axis[ok] /= width[ok, None]
    cos_cone = math.cos(math.atan(s.mu))
    # finger 1 pushes along −axis into the face at p1, so the outward normal n1 must lie within the cone of +axis
    ok &= (np.einsum("ij,ij->i", n1, axis) >= cos_cone) & (np.einsum("ij,ij->i", -n0, axis) >= cos_cone)
    # the far contact needs the same pad clearance from edges as the near one
    ok[ok] &= _edge_distance(mesh, locs[ok], s.sharp_edge_angle_rad) >= s.edge_margin_m
    return p0[ok], locs[ok]


def _hand_poses(p0: np.ndarray, p1: np.ndarray, n_rotations: int) -> np.ndarray:
    """(N·n_rotations, 4, 4) TCP poses: y_G = (p1−p0)/|p1−p0|, z_G swept about y_G in equal steps."""
    y = p1 - p0
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    # deterministic reference approach: the part axis least aligned with y, made orthogonal to it
    ref = np.eye(3)[np.argmin(np.abs(y), axis=1)]
    z0 = ref - np.einsum("ij,ij->i", ref, y)[:, None] * y
    z0 /= np.linalg.norm(z0, axis=1, keepdims=True)
    x0 = np.cross(y, z0)
    angles = np.arange(n_rotations) * (2.0 * np.pi / n_rotations)
    c, sn = np.cos(angles)[None, :, None], np.sin(angles)[None, :, None]
    z = c * z0[:, None, :] + sn * x0[:, None, :]   # rotation about y keeps the frame right-handed
    x = np.cross(y[:, None, :], z)
    X = np.zeros((len(p0), n_rotations, 4, 4))
    X[..., :3, 0], X[..., :3, 1], X[..., :3, 2] = x, np.broadcast_to(y[:, None, :], x.shape), z
    X[..., :3, 3] = ((p0 + p1) / 2.0)[:, None, :]
    X[..., 3, 3] = 1.0
    return X.reshape(-1, 4, 4)


def _collision_free(mesh: trimesh.Trimesh, gripper: GripperSpec, X_PG: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Mask of poses whose palm and fingers miss the part mesh: the palm at the grasp, and each finger over the
    whole volume it sweeps from the hand's approach opening down to its contact (a flat finger in a round hole
    meets the wall before its pad reaches the contact)."""
    bvh, identity = mesh_to_bvh(mesh), coal.Transform3s()
    openings = gripper.approach_opening_m(widths)
    (_, X_G_palm, palm_size), (_, X_G_finger, finger_size), _ = gripper.boxes(0.0)
    # the functors keep raw pointers: hold the shapes in locals for the whole loop (a temporary segfaults)
    palm_box = coal.Box(*palm_size)
    palm = coal.ComputeCollision(palm_box, bvh)
    req, res = coal.CollisionRequest(), coal.CollisionResult()
    X_P_palm = X_PG @ X_G_palm
    finger_z = X_G_finger[2, 3]
    # swept finger: from _CONTACT_GAP_M short of the contact (|y_G| = width/2) out to its back at the opening
    inner = widths / 2.0 + _CONTACT_GAP_M
    outer = openings / 2.0 + gripper.finger_thickness_m
    centres = X_PG[:, :3, 3] + finger_z * X_PG[:, :3, 2]
    free = np.ones(len(X_PG), dtype=bool)
    for i in range(len(X_PG)):
        R = X_PG[i, :3, :3]
        res.clear()
        if palm(coal.Transform3s(R, X_P_palm[i, :3, 3]), identity, req, res):
            free[i] = False
            continue
        sweep = coal.Box(finger_size[0], max(outer[i] - inner[i], 1e-6), finger_size[2])
        mid = (inner[i] + outer[i]) / 2.0
        for sign in (-1.0, 1.0):
            res.clear()
            if coal.collide(sweep, coal.Transform3s(R, centres[i] + sign * mid * R[:, 1]), bvh, identity, req, res):
                free[i] = False
                break
    return free


def _axis_distance(com: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Distance (m) of the COM from the line through p0 and p1."""
    u = p1 - p0
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    d = com - p0
    return np.linalg.norm(d - np.einsum("ij,ij->i", d, u)[:, None] * u, axis=1)


def _prune(X: np.ndarray, pos_tol: float, ang_tol: float) -> np.ndarray:
    """Greedy near-duplicate removal in the given order; the gripper's 180° symmetry about z_G counts as equal."""
    n = len(X)
    alive = np.ones(n, dtype=bool)
    kept = []
    pos, R = X[:, :3, 3], X[:, :3, :3]
    cos_tol = math.cos(ang_tol)
    for i in range(n):
        if not alive[i]:
            continue
        kept.append(i)
        near = np.flatnonzero(alive & (np.linalg.norm(pos - pos[i], axis=1) < pos_tol))
        if len(near) == 0:
            continue
        cols = np.einsum("kab,ab->kb", R[near], R[i])  # per-axis dot products with grasp i
        trace = cols.sum(axis=1)
        trace_flip = -cols[:, 0] - cols[:, 1] + cols[:, 2]  # compare with grasp i turned 180° about z_G
        # rotation angle θ has trace 1 + 2 cos θ
        alive[near[np.maximum(trace, trace_flip) >= 1.0 + 2.0 * cos_tol]] = False
    return np.asarray(kept, dtype=np.int64)
