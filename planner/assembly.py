"""Assembly level (paper eqs. 1–14, Figs. 3–4): candidate assembly sequences and their accessible grasps.

Phase 1 (`phase_one`): for a base part and each of its stable placements, put the base at (x_a, y_a) on the table
(eq. 5), attach the other part by the relative pose (eq. 6) and check
  C  the attached part misses the table (contact within the tolerance allowed) and the obstacles (eq. 8),
  S  the structure is stable: the attached part's COM lies over its support (horizontal contacts with the base
     or the table) and the combined COM over the base's support polygon (eq. 7),
  V  the attached part retracts along +n_t by k without collision (eq. 9), by a sampled sweep at a step below
     the part's clearance against the exact base mesh, the table and the obstacles.
C is tested first because a part inside the table has no meaningful stability; all three verdicts are kept.
Phase 2 (`plan_assembly_level`): a phase-1 survivor is kept when the base has accessible grasps at its goal and
the second part has grasps usable at the retracted and assembled poses and along the insertion line between.
Frames: W robot base, table plane z = h_t, n_t = +z_W; A the base part, B the attached part.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import coal
import numpy as np
import shapely
from scipy.spatial import ConvexHull, QhullError

from planner.accessible import AccessibleGrasps, AccessSettings, GraspAccessibility, InsertionGrasps
from planner.assembly_report import build_report
from planner.collision import CollisionWorld, Group, eroded, mesh_to_bvh
from planner.checks import check_pose
from planner.errors import PlannerError
from planner.grasps import GraspSet
from planner.parts import PartModel
from planner.placements import Placement, PlacementError, stable_placements
from planner.robot import RobotModel


class AssemblyError(PlannerError):
    """Bad assembly-level input: a non-finite or interpenetrating relative pose, unknown parts, bad settings."""


class Reason(str, enum.Enum):
    """Why a candidate was kept or rejected, in the order the tests run."""

    ACCEPTED = "accepted"
    TABLE_COLLISION = "collides_with_table"
    UNSTABLE = "unstable"
    INSERTION_BLOCKED = "insertion_blocked"
    NO_GRASP_BASE_GOAL = "no_grasp_at_base_goal"
    NO_GRASP_ASSEMBLED = "no_grasp_at_assembled_pose"
    NO_GRASP_RETRACTED = "no_grasp_at_retracted_pose"
    NO_GRASP_INSERTION = "no_grasp_along_insertion"


@dataclass(frozen=True)
class AssemblySettings:
    """Assembly-level knobs (m, rad); `q_rest` holds the arms not being solved (None: all joints zero)."""

    assembly_xy_m: tuple[float, float] = (0.45, 0.0)
    retract_distance_m: float = 0.05          # k of eq. 4
    sweep_step_m: float = 0.001               # sampled sweep step; below the demo's 2 mm peg clearance
    contact_tolerance_m: float | None = None  # None: the collision world's tolerance
    stability_ratio: float = 0.1              # d/h of the base's stable placements
    support_angle_rad: float = math.radians(5.0)  # contact faces this close to horizontal can carry weight
    com_margin_m: float = 0.001               # COM at least this far inside its support polygon
    access: AccessSettings = field(default_factory=AccessSettings)
    q_rest: np.ndarray | None = None

    def __post_init__(self) -> None:
        xy = np.asarray(self.assembly_xy_m, float)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise AssemblyError(f"assembly_xy_m = {self.assembly_xy_m!r} must be two finite numbers (m, in W)")
        for name in ("retract_distance_m", "sweep_step_m", "stability_ratio", "support_angle_rad", "com_margin_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise AssemblyError(f"assembly setting {name} = {value!r} must be finite and >= 0")
        if self.sweep_step_m <= 0:
            raise AssemblyError(f"sweep_step_m = {self.sweep_step_m} must be > 0 (e.g. 0.001 m)")


@dataclass
class Candidate:
    """One base placement: the triple C_i of eqs. 3–4, the verdicts and (phase 2) the grasp sets."""

    index: int
    base: str
    other: str
    placement_id: int
    X_WA: np.ndarray             # base at its goal
    X_WB: np.ndarray             # other part assembled
    X_WB_retracted: np.ndarray   # other part retracted by k along n_t
    checks: dict[str, bool]      # collision_free, stable, retractable
    reason: Reason = Reason.ACCEPTED
    detail: str = ""
    base_goal: AccessibleGrasps | None = None
    assembled: AccessibleGrasps | None = None
    retracted: AccessibleGrasps | None = None
    insertion: InsertionGrasps | None = None

    @property
    def accepted(self) -> bool:
        return self.reason is Reason.ACCEPTED


@dataclass
class AssemblyLevelResult:
    """All candidates in order (base A's placements, then base B's) and the JSON-ready report."""

    candidates: list[Candidate]
    report: dict

    @property
    def accepted(self) -> list[Candidate]:
        return [c for c in self.candidates if c.accepted]


# -- geometry helpers ---------------------------------------------------------------------------------------
def _T(X: np.ndarray) -> coal.Transform3s:
    return coal.Transform3s(X[:3, :3], X[:3, 3])


def _collide(g1, X1: np.ndarray, g2, X2: np.ndarray) -> bool:
    return coal.collide(g1, _T(X1), g2, _T(X2), coal.CollisionRequest(), coal.CollisionResult())


def check_relative_pose(part_a: PartModel, part_b: PartModel, X_AB: np.ndarray, tolerance_m: float) -> None:
    """Raise `AssemblyError` naming the depth when B at X_AB sinks into A by more than the contact tolerance."""
    X_AB = check_pose(X_AB, f"relative pose X_AB of {part_b.name!r} in {part_a.name!r}")
    bvh_a, eye = mesh_to_bvh(part_a.mesh), np.eye(4)
    if not _collide(bvh_a, eye, mesh_to_bvh(eroded(part_b.mesh, tolerance_m)), X_AB):
        return
    # depth ~ how far B must shrink before it clears A: bisection on the erosion depth
    lo, hi = tolerance_m, 0.5 * float(np.min(part_b.mesh.extents))
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if _collide(bvh_a, eye, mesh_to_bvh(eroded(part_b.mesh, mid)), X_AB):
            lo = mid
        else:
            hi = mid
    raise AssemblyError(
        f"parts {part_a.name!r} and {part_b.name!r} interpenetrate by about {hi * 1e3:.1f} mm at the relative pose "
        f"(translation {np.round(X_AB[:3, 3], 4).tolist()} m); at most the contact tolerance "
        f"{tolerance_m * 1e3:.1f} mm is allowed — check X_AB and the mesh units")


def _horizontal_triangles(part: PartModel, X_WP: np.ndarray, up: bool, cos_tol: float):
    """2-D triangles (K,3,2) and heights (K,) of the part's faces whose normal is within tolerance of ±z_W."""
    nz = part.mesh.face_normals @ X_WP[2, :3]
    sel = nz >= cos_tol if up else nz <= -cos_tol
    tri = part.mesh.vertices[part.mesh.faces[sel]] @ X_WP[:3, :3].T + X_WP[:3, 3]
    return tri[:, :, :2], tri[:, :, 2].mean(axis=1)


def _contact_points(tri_down, h_down, tri_up, h_up, tol: float) -> list[np.ndarray]:
    """Vertices of the overlaps of down-facing and up-facing triangles at the same height (within tol)."""
    points = []
    for i, j in zip(*np.nonzero(np.abs(h_down[:, None] - h_up[None, :]) <= tol)):
        a, b = tri_down[i], tri_up[j]
        if np.any(a.min(0) > b.max(0)) or np.any(b.min(0) > a.max(0)):
            continue
        inter = shapely.Polygon(a).intersection(shapely.Polygon(b))
        if inter.area > 1e-10:
            points.append(np.asarray(inter.convex_hull.exterior.coords)[:-1])
    return points


def _margin(points: list[np.ndarray], p_xy: np.ndarray) -> float:
    """Signed distance (m) of p inside the convex hull of the points; -inf when there is no area of support."""
    if not points:
        return -math.inf
    pts = np.vstack(points)
    try:
        hull = ConvexHull(pts)
    except QhullError:
        return -math.inf   # collinear support: a line, not an area
    return float(-np.max(hull.equations[:, :2] @ p_xy + hull.equations[:, 2]))


def _obstacles(world: CollisionWorld) -> list[tuple[str, object, np.ndarray]]:
    """(name, coal geometry, X_WO) of the table and every static obstacle of the collision world."""
    out = []
    for g in world.geoms:
        if g.group in (Group.TABLE, Group.OBSTACLE):
            obj = world.gmodel.geometryObjects[g.gid]
            out.append((g.name, obj.geometry, obj.placement.homogeneous))
    return out


# -- phase 1 ------------------------------------------------------------------------------------------------
def phase_one(base: PartModel, other: PartModel, X_AB: np.ndarray, world: CollisionWorld,
              settings: AssemblySettings = AssemblySettings(), start_index: int = 0) -> list[Candidate]:
    """Candidates C_i for every stable placement of `base` with `other` attached at X_AB (eqs. 3–10)."""
    tol = world.contact_tolerance_m if settings.contact_tolerance_m is None else settings.contact_tolerance_m
    X_AB = check_pose(X_AB, f"relative pose X_AB of {other.name!r} in {base.name!r}")
    check_relative_pose(base, other, X_AB, tol)
    h_t = world.table.height_m
    try:
        placements = stable_placements(base, ratio=settings.stability_ratio)
    except PlacementError:
        return []          # a part with no stable placement is just not a base
    bvh_base = mesh_to_bvh(base.mesh)
    bvh_other, bvh_other_contact = mesh_to_bvh(other.mesh), mesh_to_bvh(eroded(other.mesh, tol))
    env = _obstacles(world)
    cos_tol = math.cos(settings.support_angle_rad)
    out = []
    for k, placement in enumerate(placements):
        X_WT = np.eye(4)
        X_WT[:3, 3] = (*settings.assembly_xy_m, h_t)
        X_WA = X_WT @ placement.X_TP                     # eq. 5
        X_WB = X_WA @ X_AB                               # eq. 6
        X_WBr = X_WB.copy()
        X_WBr[2, 3] += settings.retract_distance_m       # eq. 4, n_t = +z_W
        hit = _first_hit(bvh_other, bvh_other_contact, X_WB, env)
        stable, why_unstable = _stable(base, other, placement, X_WA, X_WB, h_t, tol, cos_tol, settings.com_margin_m)
        blocked = _retraction_blocked(bvh_other_contact, bvh_other, X_WB, bvh_base, X_WA, env, settings)
        c = Candidate(index=start_index + k, base=base.name, other=other.name, placement_id=placement.id,
                      X_WA=X_WA, X_WB=X_WB, X_WB_retracted=X_WBr,
                      checks={"collision_free": hit is None, "stable": stable, "retractable": blocked is None})
        if hit is not None:
            c.reason, c.detail = Reason.TABLE_COLLISION, f"{other.name} intersects {hit}"
        elif not stable:
            c.reason, c.detail = Reason.UNSTABLE, why_unstable
        elif blocked is not None:
            c.reason, c.detail = Reason.INSERTION_BLOCKED, blocked
        out.append(c)
    return out


def _first_hit(bvh, bvh_contact, X_WB: np.ndarray, env) -> str | None:
    """Name of the table/obstacle the attached part intersects (the table with the contact tolerance)."""
    for name, geom, X_WO in env:
        if _collide(bvh_contact if name == "table" else bvh, X_WB, geom, X_WO):
            return name
    return None


def _stable(base: PartModel, other: PartModel, placement: Placement, X_WA, X_WB, h_t: float, tol: float,
            cos_tol: float, com_margin: float) -> tuple[bool, str]:
    """Quasi-static stability: horizontal contacts carry the weight, COMs must lie over their supports."""
    down, h_down = _horizontal_triangles(other, X_WB, up=False, cos_tol=cos_tol)
    up, h_up = _horizontal_triangles(base, X_WA, up=True, cos_tol=cos_tol)
    on_base = _contact_points(down, h_down, up, h_up, tol)
    on_table = [t for t, h in zip(down, h_down) if abs(h - h_t) <= tol]
    com_b = X_WB[:3, :3] @ other.com + X_WB[:3, 3]
    m = _margin(on_base + on_table, com_b[:2])
    if m == -math.inf:
        return False, f"{other.name} has no horizontal support on {base.name} or the table"
    if m < com_margin:
        return False, f"{other.name}'s COM is {-m * 1e3:.1f} mm outside its support polygon"
    com_a = X_WA[:3, :3] @ base.com + X_WA[:3, 3]
    com = (base.mass_kg * com_a + other.mass_kg * com_b) / (base.mass_kg + other.mass_kg)
    # the placement's support polygon is centred on the base COM's projection
    m = _margin([placement.support_polygon_T + com_a[:2]] + on_table, com[:2])
    if m < com_margin:
        return False, f"combined COM is {-m * 1e3:.1f} mm outside the support polygon of {base.name}"
    return True, ""


def _retraction_blocked(bvh_contact, bvh, X_WB, bvh_base, X_WA, env, settings: AssemblySettings) -> str | None:
    """Sampled sweep along +z_W: the first obstacle the retracting part meets, with the height, else None."""
    n = max(1, math.ceil(settings.retract_distance_m / settings.sweep_step_m))
    X = X_WB.copy()
    for s in np.linspace(settings.retract_distance_m / n, settings.retract_distance_m, n):
        X[2, 3] = X_WB[2, 3] + s
        if _collide(bvh_contact, X, bvh_base, X_WA):
            return f"hits the base after {s * 1e3:.0f} mm of the {settings.retract_distance_m * 1e3:.0f} mm retraction"
        hit = _first_hit(bvh, bvh_contact, X, env)
        if hit is not None:
            return f"hits {hit} after {s * 1e3:.0f} mm of the {settings.retract_distance_m * 1e3:.0f} mm retraction"
    return None


# -- phases 1 + 2: the facade -------------------------------------------------------------------------------
def plan_assembly_level(parts: dict[str, PartModel], X_AB: np.ndarray, robot: RobotModel, world: CollisionWorld,
                        grasps: dict[str, GraspSet], settings: AssemblySettings = AssemblySettings(),
                        access: GraspAccessibility | None = None, cache=None) -> AssemblyLevelResult:
    """Candidates for base A then base B with their accessible grasps; `parts` is ordered (A, B), X_AB = B in A.

    Pass `access` to reuse IK seed libraries across calls, and a `planner.level_cache.AssemblyLevelCache` to reuse
    the whole answer across processes (it does not depend on the parts' initial poses).
    """
    if len(parts) != 2:
        raise AssemblyError(f"need exactly two parts (A, B) in assembly order; got {list(parts)}")
    (name_a, part_a), (name_b, part_b) = parts.items()
    for name in parts:
        if name not in grasps:
            raise AssemblyError(f"no free grasps given for part {name!r}; grasps given for {list(grasps)}")
        if name not in world.part_names:
            raise AssemblyError(f"part {name!r} is not in the collision world; its parts: {world.part_names}")
    X_AB = check_pose(X_AB, f"relative pose X_AB of {name_b!r} in {name_a!r}")
    key = None
    if cache is not None:
        from planner.level_cache import assembly_level_key
        key = assembly_level_key(parts, X_AB, world, grasps, settings)
        cached = cache.load(key)
        if cached is not None:
            return cached
    q_rest = np.zeros(robot.nq) if settings.q_rest is None else settings.q_rest
    access = access or GraspAccessibility(robot, world, q_rest, settings.access)
    candidates = phase_one(part_a, part_b, X_AB, world, settings)
    candidates += phase_one(part_b, part_a, np.linalg.inv(X_AB), world, settings, start_index=len(candidates))
    for c in candidates:
        if c.accepted:
            _phase_two(c, grasps, access)
    level = AssemblyLevelResult(candidates, build_report(candidates))
    if cache is not None:
        cache.store(key, level)
    return level


def _phase_two(c: Candidate, grasps: dict[str, GraspSet], access: GraspAccessibility) -> None:
    """Fill the candidate's grasp sets (eqs. 11–12) and reject it at the first empty one."""
    phase_two(c, grasps, access)


def phase_two(c: Candidate, grasps: dict[str, GraspSet], access: GraspAccessibility,
              obstacles: dict[str, np.ndarray] | None = None, base_moves: bool = True) -> None:
    """Phase 2 on one candidate with `obstacles` (other parts that stay put, name -> X_WP) in the scene; with
    `base_moves` False the base is already at its goal (a sequence step) and its grasps are not needed."""
    obstacles = dict(obstacles or {})
    if base_moves:
        c.base_goal = access.accessible(c.base, c.X_WA, grasps[c.base], others=obstacles)
        if not len(c.base_goal):
            c.reason = Reason.NO_GRASP_BASE_GOAL
            return
    base = {**obstacles, c.base: c.X_WA}
    c.assembled = access.accessible(c.other, c.X_WB, grasps[c.other], others=base)
    if not len(c.assembled):
        c.reason = Reason.NO_GRASP_ASSEMBLED
        return
    c.retracted = access.accessible(c.other, c.X_WB_retracted, grasps[c.other], others=base, approach=False,
                                    within=c.assembled)
    if not len(c.retracted):
        c.reason = Reason.NO_GRASP_RETRACTED
        return
    c.insertion = access.insertion_grasps(c.other, grasps[c.other], c.assembled, c.retracted, others=base)
    if not len(c.insertion):
        c.reason = Reason.NO_GRASP_INSERTION
