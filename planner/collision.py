"""Collision world: robot (URDF boxes + gripper), table, obstacles and parts on pinocchio/coal.

`CollisionWorld` builds the geometry model once (immutable). Each caller takes a `CollisionWorkspace`
(`world.workspace()`), which owns its pinocchio Data, a copy of the geometry model and its GeometryData, and
holds the per-query state: where each part is, which part an arm holds, the jaw openings and the clearance.

Every part has three geometry "slots" — on the table/world, in the right hand, in the left hand — registered with
all their pairs up front; placing, attaching and detaching only move slots and toggle pairs, so GeometryData never
needs rebuilding (pinocchio needs a new GeometryData after any change of objects or pairs). Parts are exact BVH
meshes: they are small, and their concavity (a pocket) matters. Contacts that are part of the task (a part resting
on the table or on the other part) are allowed up to `contact_tolerance_m` of penetration between the parts and half
of it into the table (each part has a copy eroded by half the tolerance for those pairs); everything the robot
touches counts, inflated by the clearance margin. A held part meets the table and the other part with its exact mesh
and the clearance margin too, except in motions meant to touch (lift off, set down, insert:
`CollisionWorkspace.set_touching(True)`).
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin
import trimesh

from planner.checks import check_pose
from planner.errors import PlannerError
from planner.robot import Arm, RobotModel

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TableSpec:
    """The table: top plane z = height_m in W, rectangular extent in x and y, slab thickness."""

    height_m: float
    x_range_m: tuple[float, float] = (0.15, 0.85)
    y_range_m: tuple[float, float] = (-0.6, 0.6)
    thickness_m: float = 0.05


@dataclass(frozen=True)
class BoxObstacle:
    """A static box obstacle: size (m) and pose X_WO of its centre."""

    name: str
    size_m: tuple[float, float, float]
    X_WO: np.ndarray


class Group(enum.Enum):
    """Who a geometry object belongs to; decides which pairs exist and their margins."""

    TORSO = "torso"
    ARM = "arm"
    GRIPPER = "gripper"
    TABLE = "table"
    OBSTACLE = "obstacle"
    PART = "part"


class PairKind(enum.Enum):
    """How a checked pair is treated."""

    ROBOT = "robot"        # the planning clearance applies
    CONTACT = "contact"    # a task contact (part on the table, part in part): the contact tolerance applies
    HELD = "held"          # a held part's exact mesh against the table and the other part: the clearance applies,
                           # switched off in touching motions


class ContactCopy(enum.Enum):
    """Which copy of a part's mesh a geometry object is."""

    EXACT = "exact"        # the mesh itself
    MESH = "mesh"          # eroded by half the contact tolerance: meets the other part
    HULL = "hull"          # the eroded copy's convex hull: meets the table


@dataclass
class _Geom:
    gid: int
    name: str
    group: Group
    arm: Arm | None = None      # for ARM / GRIPPER, and for a part's hand slot
    part: str | None = None     # for PART slots
    chain_index: int = -1       # position of an arm link along its arm (0 = J0)
    contact: ContactCopy = ContactCopy.EXACT   # for PART slots: which copy of the part's mesh


@dataclass
class CollisionReport:
    """Result of a detailed check: the colliding pairs by geometry name."""

    pairs: list[tuple[str, str]] = field(default_factory=list)

    @property
    def colliding(self) -> bool:
        return bool(self.pairs)

    def __str__(self) -> str:
        return "collision-free" if not self.pairs else "collides: " + ", ".join(f"{a}↔{b}" for a, b in self.pairs)


MAX_COORDINATE_M = 1e4           # beyond this coal's OBB fit overflows (and prints "eigen: too many iterations")


def _check_coordinates(mesh: trimesh.Trimesh) -> None:
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if v.size and not (np.all(np.isfinite(v)) and np.abs(v).max() <= MAX_COORDINATE_M):
        raise PlannerError(f"mesh has vertices that are not finite or beyond {MAX_COORDINATE_M:g} m from its origin "
                           f"(largest |coordinate| {np.abs(v).max():.3g}); was it scaled or placed wrongly?")


def convex_hull(mesh: trimesh.Trimesh) -> coal.ConvexBase:
    """The mesh's convex hull as a coal convex shape (qhull inside coal)."""
    _check_coordinates(mesh)
    points = coal.StdVec_Vec3s()
    points.extend(list(np.asarray(mesh.convex_hull.vertices, dtype=np.float64)))
    return coal.Convex.convexHull(points, True, None)


def mesh_to_bvh(mesh: trimesh.Trimesh) -> coal.BVHModelOBBRSS:
    """A coal BVH (OBBRSS) of a triangle mesh."""
    _check_coordinates(mesh)
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(mesh.faces), len(mesh.vertices))
    bvh.addVertices(np.asarray(mesh.vertices, dtype=np.float64))
    bvh.addTriangles(np.asarray(mesh.faces, dtype=np.int64))
    bvh.endModel()
    return bvh


def overlap_test(mesh_a: trimesh.Trimesh, mesh_b: trimesh.Trimesh) -> Callable[[np.ndarray], bool]:
    """overlaps(X_AB): whether mesh_b at X_AB (4x4, in mesh_a's frame) overlaps mesh_a; the BVHs are built once."""
    a, b, identity = mesh_to_bvh(mesh_a), mesh_to_bvh(mesh_b), coal.Transform3s()

    def overlaps(X_AB: np.ndarray) -> bool:
        return coal.collide(a, identity, b, coal.Transform3s(X_AB[:3, :3], X_AB[:3, 3]), coal.CollisionRequest(),
                            coal.CollisionResult()) > 0

    return overlaps


def eroded(mesh: trimesh.Trimesh, depth_m: float) -> trimesh.Trimesh:
    """The mesh with every face moved inward by `depth_m` (vertex offsets solved per vertex by least squares).

    Used for contacts that belong to the task (a part on the table, a peg in its pocket): coal does not take a
    negative security margin for BVH meshes, so the tolerance is built into the geometry instead.
    """
    if depth_m <= 0:
        return mesh
    normals = mesh.face_normals
    vertices = np.array(mesh.vertices, dtype=np.float64)
    for v, faces in enumerate(mesh.vertex_faces):
        N = normals[faces[faces >= 0]]
        if len(N):
            vertices[v] -= depth_m * (np.linalg.pinv(N) @ np.ones(len(N)))
    return trimesh.Trimesh(vertices, mesh.faces, process=False)


def _held_pair(held: _Geom, other: _Geom) -> bool:
    """Whether this is a held part's exact mesh against the table or another part's exact mesh (not the eroded
    copies): such a pair keeps the full clearance except during motions meant to touch."""
    if held.group != Group.PART or held.arm is None or held.contact is not ContactCopy.EXACT:
        return False
    if other.group == Group.TABLE:
        return True
    return (other.group == Group.PART and other.contact is ContactCopy.EXACT and other.part != held.part
            and other.arm != held.arm)


class CollisionWorld:
    """Immutable geometry of the cell; make one `workspace()` per caller."""

    def __init__(self, robot: RobotModel, table: TableSpec, parts: dict[str, trimesh.Trimesh],
                 obstacles: tuple[BoxObstacle, ...] = (), contact_tolerance_m: float = 1e-3,
                 q_rest: np.ndarray | None = None):
        self.robot = robot
        self.table = table
        self.obstacles = tuple(obstacles)
        self.part_names = list(parts)
        self.contact_tolerance_m = contact_tolerance_m
        model = robot.model
        gm = pin.buildGeomFromUrdf(model, str(robot.urdf_path), pin.GeometryType.COLLISION)
        self.geoms: list[_Geom] = []
        arm_joint_rank = {}
        for arm, spec in robot.arms.items():
            for rank, jname in enumerate(spec.joint_names):
                arm_joint_rank[model.getJointId(jname)] = (arm, rank)
        for gid, obj in enumerate(gm.geometryObjects):
            if obj.parentJoint in arm_joint_rank:
                arm, rank = arm_joint_rank[obj.parentJoint]
                self.geoms.append(_Geom(gid, obj.name, Group.ARM, arm=arm, chain_index=rank))
            else:
                self.geoms.append(_Geom(gid, obj.name, Group.TORSO))
        # gripper boxes on each arm's tip joint; fingers are moved per opening by the workspace
        self.gripper_gid: dict[tuple[Arm, str], int] = {}
        for arm in robot.arms:
            tcp = model.frames[robot.tcp_frame[arm]]
            for name, X_GB, size in robot.gripper.boxes(robot.gripper.max_opening_m):
                gname = f"{arm.value}_{name}"
                gid = gm.addGeometryObject(pin.GeometryObject(
                    gname, tcp.parentJoint, robot.tcp_frame[arm], tcp.placement * pin.SE3(X_GB), coal.Box(*size)))
                self.geoms.append(_Geom(gid, gname, Group.GRIPPER, arm=arm, chain_index=6))
                self.gripper_gid[(arm, name)] = gid
        # table slab: top face at height_m
        (x0, x1), (y0, y1) = table.x_range_m, table.y_range_m
        X_WT = np.eye(4)
        X_WT[:3, 3] = [(x0 + x1) / 2, (y0 + y1) / 2, table.height_m - table.thickness_m / 2]
        gid = gm.addGeometryObject(pin.GeometryObject(
            "table", 0, 0, pin.SE3(X_WT), coal.Box(x1 - x0, y1 - y0, table.thickness_m)))
        self.geoms.append(_Geom(gid, "table", Group.TABLE))
        for ob in obstacles:
            gid = gm.addGeometryObject(pin.GeometryObject(ob.name, 0, 0, pin.SE3(np.asarray(ob.X_WO)),
                                                          coal.Box(*ob.size_m)))
            self.geoms.append(_Geom(gid, ob.name, Group.OBSTACLE))
        # part slots: world + one per hand, parked far away until used
        self.part_gid: dict[tuple[str, Arm | None], list[int]] = {}
        self.part_meshes = dict(parts)
        for pname, mesh in parts.items():
            # two eroded copies meet part to part: half the tolerance each adds up to the tolerance
            inner_mesh = eroded(mesh, contact_tolerance_m / 2)
            # against the table plane the convex hull is exact (and far cheaper than the mesh when resting on it)
            copies = ((ContactCopy.EXACT, mesh_to_bvh(mesh)), (ContactCopy.MESH, mesh_to_bvh(inner_mesh)),
                      (ContactCopy.HULL, convex_hull(inner_mesh)))
            for arm in (None, *robot.arms):
                tcp = model.frames[robot.tcp_frame[arm]] if arm is not None else None
                for contact, bvh in copies:
                    suffix = {ContactCopy.EXACT: "", ContactCopy.MESH: "~contact", ContactCopy.HULL: "~table"}[contact]
                    gname = f"{pname}@{'world' if arm is None else arm.value}{suffix}"
                    gid = gm.addGeometryObject(pin.GeometryObject(
                        gname, 0 if arm is None else tcp.parentJoint, 0 if arm is None else robot.tcp_frame[arm],
                        pin.SE3.Identity(), bvh))
                    self.geoms.append(_Geom(gid, gname, Group.PART, arm=arm, part=pname, contact=contact))
                    self.part_gid.setdefault((pname, arm), []).append(gid)
        self.pair_kind: list[PairKind] = []
        for a in self.geoms:
            for b in self.geoms:
                if a.gid < b.gid:
                    kind = self._pair_kind(a, b)
                    if kind is not None:
                        gm.addCollisionPair(pin.CollisionPair(a.gid, b.gid))
                        self.pair_kind.append(kind)
        self.gmodel = gm
        self._pair_geoms = [(cp.first, cp.second) for cp in gm.collisionPairs]
        self._drop_pairs_always_overlapping()
        self._drop_pairs_colliding_at_rest(np.zeros(robot.nq) if q_rest is None else np.asarray(q_rest, float))

    @staticmethod
    def _pair_kind(a: _Geom, b: _Geom) -> PairKind | None:
        """Which pairs exist: None for pairs never checked, else how the pair is treated."""
        ga = {a.group, b.group}
        robotish = {Group.TORSO, Group.ARM, Group.GRIPPER}
        if a.group in robotish and b.group in robotish:
            if a.group == Group.TORSO and b.group == Group.TORSO:
                return None
            if Group.TORSO in ga:
                # J0/J1 pairs too: the ones that overlap in every configuration are dropped afterwards
                return PairKind.ROBOT
            if a.arm != b.arm:
                return PairKind.ROBOT if min(a.chain_index, b.chain_index) >= 2 else None
            return PairKind.ROBOT if abs(a.chain_index - b.chain_index) >= 3 else None
        if Group.PART in ga:
            part = a if a.group == Group.PART else b
            other = b if part is a else a
            held_pair = _held_pair(part, other) if part.arm is not None else _held_pair(other, part)
            if held_pair:
                return PairKind.HELD
            if other.group in (Group.PART, Group.TABLE):
                # task contacts: the eroded hull meets the table, the eroded meshes meet each other
                wanted = ContactCopy.HULL if other.group == Group.TABLE else ContactCopy.MESH
                if part.contact is not wanted or (other.group == Group.PART and other.contact is not ContactCopy.MESH):
                    return None
                if other.group == Group.PART and (
                        other.part == part.part or (part.arm is not None and other.arm == part.arm)):
                    return None
                return PairKind.CONTACT
            if part.contact is not ContactCopy.EXACT:
                return None
            if other.group == Group.GRIPPER and other.arm == part.arm:
                return None  # the hand holding the part touches it by design
            if other.group == Group.ARM and part.arm is not None and other.arm == part.arm and other.chain_index >= 5:
                return None  # the held part rides on the wrist it is attached to
            return PairKind.ROBOT
        if Group.TABLE in ga or Group.OBSTACLE in ga:
            other = b if a.group in (Group.TABLE, Group.OBSTACLE) else a
            if other.group in (Group.ARM, Group.GRIPPER):
                return PairKind.ROBOT if other.chain_index >= 1 else None
            return None
        return None

    def _drop_pairs_always_overlapping(self, samples: int = 64) -> None:
        """Torso pairs of the arms' first links that overlap in every sampled configuration (a link and the body it
        is mounted in, e.g. J0 in the chest) can never tell a collision; every other such pair is checked."""
        robot, gm = self.robot, self.gmodel
        group = {g.gid: g for g in self.geoms}
        cand = [i for i, (a, b) in enumerate(self._pair_geoms)
                if {group[a].group, group[b].group} == {Group.TORSO, Group.ARM}
                and max(group[a].chain_index, group[b].chain_index) < 2]   # the torso's index is -1
        if not cand:
            return
        rng = np.random.default_rng(0)
        lo, hi = robot.lower, robot.upper
        data, gdata = robot.new_data(), pin.GeometryData(gm)
        hits = np.zeros(len(cand), dtype=int)
        req = coal.CollisionRequest()
        for q in rng.uniform(lo, hi, (samples, robot.nq)):
            pin.forwardKinematics(robot.model, data, q)
            pin.updateGeometryPlacements(robot.model, data, gm, gdata)
            for k, i in enumerate(cand):
                a, b = self._pair_geoms[i]
                Ta, Tb = gdata.oMg[a], gdata.oMg[b]
                hits[k] += coal.collide(gm.geometryObjects[a].geometry, coal.Transform3s(Ta.rotation, Ta.translation),
                                        gm.geometryObjects[b].geometry, coal.Transform3s(Tb.rotation, Tb.translation),
                                        req, coal.CollisionResult())
        drop = {cand[k] for k in np.flatnonzero(hits == samples)}
        self._keep_pairs([i for i in range(len(self._pair_geoms)) if i not in drop])

    def _keep_pairs(self, keep: list[int]) -> None:
        """Rebuild the collision pairs with only the given indices."""
        if len(keep) == len(self._pair_geoms):
            return
        gm = self.gmodel
        pairs = [gm.collisionPairs[i] for i in keep]
        gm.removeAllCollisionPairs()
        for cp in pairs:
            gm.addCollisionPair(pin.CollisionPair(cp.first, cp.second))
        self.pair_kind = [self.pair_kind[i] for i in keep]
        self._pair_geoms = [self._pair_geoms[i] for i in keep]

    def _drop_pairs_colliding_at_rest(self, q_rest: np.ndarray) -> None:
        """Robot self pairs that overlap at the rest pose are overlaps of the box model, not collisions."""
        ws = self.workspace()
        report = ws.check(q_rest)
        robotish = {Group.TORSO, Group.ARM, Group.GRIPPER}
        group = {g.name: g.group for g in self.geoms}
        drop = {(a, b) for a, b in report.pairs if group[a] in robotish and group[b] in robotish}
        if drop:
            log.warning("robot self pairs overlapping at the rest pose are not checked (box-model overlaps): %s",
                        sorted(drop))
        names = {g.gid: g.name for g in self.geoms}
        self._keep_pairs([i for i, (a, b) in enumerate(self._pair_geoms) if (names[a], names[b]) not in drop])
        self.dropped_pairs = sorted(drop)

    def workspace(self, clearance_m: float = 0.0) -> "CollisionWorkspace":
        """A fresh per-caller workspace with every part hidden, jaws open, the given clearance."""
        return CollisionWorkspace(self, clearance_m)


FAR_AWAY = pin.SE3(np.eye(3), np.array([0.0, 0.0, -100.0]))


class CollisionWorkspace:
    """Mutable per-caller collision state: part poses, attachments, jaw openings, clearance."""

    def __init__(self, world: CollisionWorld, clearance_m: float = 0.0):
        self.world = world
        self.robot = world.robot
        self.data = world.robot.new_data()
        self.gmodel = world.gmodel.copy()
        self.gdata = pin.GeometryData(self.gmodel)
        self.names = [g.name for g in world.geoms]
        self._slot_pairs: dict[int, list[int]] = {}
        for i, (a, b) in enumerate(world._pair_geoms):
            self._slot_pairs.setdefault(a, []).append(i)
            self._slot_pairs.setdefault(b, []).append(i)
        self.part_state: dict[str, tuple[Arm | None, np.ndarray] | None] = {p: None for p in world.part_names}
        self._slot_active: dict[int, bool] = {}   # part slots only; every other geometry is always there
        self._finger_placements: dict[tuple, list] = {}
        self._ignore_contacts = False
        self.touching = True          # task contacts allowed for the held part (see set_touching)
        # pairs of two bodies fixed in the world (table, waist, obstacles, parts not held) do not depend on q:
        # they are checked once per change of the scene, not per configuration
        fixed = {i for i, obj in enumerate(self.gmodel.geometryObjects) if obj.parentJoint == 0}
        self._static = [a in fixed and b in fixed for a, b in world._pair_geoms]
        self._static_pairs = [i for i, s in enumerate(self._static) if s]
        self._static_hit: bool | None = None          # the fixed pairs' verdict; None = to be computed
        self._pair_on = [True] * len(world._pair_geoms)
        self._requests = list(self.gdata.collisionRequests)    # element references: indexing the vector is slow
        self._margins = np.array([req.security_margin for req in self._requests])
        self._contact = np.array([kind is PairKind.CONTACT for kind in world.pair_kind])
        self._moving_pairs_of = [0] * len(self.gmodel.geometryObjects)   # active per-q pairs of each object
        for i, (a, b) in enumerate(world._pair_geoms):
            if not self._static[i]:
                self._moving_pairs_of[a] += 1
                self._moving_pairs_of[b] += 1
            else:
                self.gdata.activeCollisionPairs[i] = False
        for gid, count in enumerate(self._moving_pairs_of):
            self.gmodel.geometryObjects[gid].disableCollision = count == 0
        for gids in world.part_gid.values():
            for gid in gids:
                self._set_slot(gid, None)
        self.set_clearance(clearance_m)
        # The broad phase culls the far-apart pairs; objects with no active per-q pair (parked part slots, the
        # contact copies of resting parts) are switched off in it. With ~30 objects the naive manager (all AABB
        # pairs) is about twice as fast as the dynamic AABB tree.
        self._broadphase = pin.BroadPhaseManager_NaiveCollisionManager(self.robot.model, self.gmodel, self.gdata)

    # -- state ---------------------------------------------------------------------------------------------
    def set_clearance(self, clearance_m: float, only: np.ndarray | None = None) -> None:
        """Inflate every robot pair by `clearance_m` (only the pairs marked True in `only` when given, every
        other pair then at 0); task contacts keep the contact tolerance."""
        if not np.isfinite(clearance_m) or clearance_m < 0:
            raise PlannerError(f"clearance {clearance_m!r} m must be finite and >= 0")
        self.clearance_m = clearance_m
        margins = np.where(self._contact if only is None else ~np.asarray(only, dtype=bool), 0.0, clearance_m)
        changed = np.flatnonzero(margins != self._margins)
        for i in changed:       # only the requests that change: each write crosses into C++
            self._requests[i].security_margin = margins[i]
        self._margins = margins
        if any(self._static[i] for i in changed):
            self._static_hit = None

    def _set_slot(self, gid: int, placement: np.ndarray | None) -> None:
        obj = self.gmodel.geometryObjects[gid]
        active = placement is not None
        obj.placement = pin.SE3(placement) if active else FAR_AWAY
        self._slot_active[gid] = active
        self._static_hit = None
        for i in self._slot_pairs.get(gid, ()):
            self._refresh_pair(i)

    def _refresh_pair(self, i: int) -> None:
        a, b = self.world._pair_geoms[i]
        on = self._slot_active.get(a, True) and self._slot_active.get(b, True)
        kind = self.world.pair_kind[i]
        if (self._ignore_contacts and kind is PairKind.CONTACT) or (self.touching and kind is PairKind.HELD):
            on = False
        if on == self._pair_on[i]:
            return
        self._pair_on[i] = on
        if self._static[i]:
            self._static_hit = None
            return
        self.gdata.activeCollisionPairs[i] = on
        for gid in (a, b):
            self._moving_pairs_of[gid] += 1 if on else -1
            self.gmodel.geometryObjects[gid].disableCollision = self._moving_pairs_of[gid] == 0

    def set_touching(self, touching: bool) -> None:
        """Whether the held part may touch the table and the other part (within the contact tolerance).

        True for the motions meant to touch (lift off, set down, insert) and for grasp tests at a resting pose;
        False for every other motion with a part in the hand (a carry), which then keeps the full clearance.
        """
        self.touching = bool(touching)
        for i, kind in enumerate(self.world.pair_kind):
            if kind is PairKind.HELD:
                self._refresh_pair(i)

    def ignore_task_contacts(self, ignore: bool) -> None:
        """Skip (or check again) the part–part and part–table pairs.

        For many robot configurations around one fixed arrangement of the parts (a grasp filter), the parts'
        contacts with each other and the table do not change: check them once, then skip them.
        """
        self._ignore_contacts = bool(ignore)
        for i, kind in enumerate(self.world.pair_kind):
            if kind is PairKind.CONTACT:
                self._refresh_pair(i)

    def contacts_ok(self) -> CollisionReport:
        """Part–part and part–table collisions only (beyond the contact tolerance), robot ignored."""
        pairs = []
        for (a, b), kind in zip(self.world._pair_geoms, self.world.pair_kind):
            if kind is not PairKind.CONTACT or not (self._slot_active.get(a, True) and self._slot_active.get(b, True)):
                continue
            ga, gb = self.gmodel.geometryObjects[a], self.gmodel.geometryObjects[b]
            res = coal.CollisionResult()
            if coal.collide(ga.geometry, coal.Transform3s(ga.placement.rotation, ga.placement.translation),
                            gb.geometry, coal.Transform3s(gb.placement.rotation, gb.placement.translation),
                            coal.CollisionRequest(), res):
                pairs.append((self.names[a], self.names[b]))
        return CollisionReport(pairs)

    def _part_slots(self, part: str) -> list[tuple[Arm | None, int]]:
        if part not in self.part_state:
            raise PlannerError(f"unknown part {part!r}; parts in this world: {self.world.part_names}")
        return [(arm, gid) for (p, arm), gids in self.world.part_gid.items() if p == part for gid in gids]

    def place_part(self, part: str, X_WP: np.ndarray) -> None:
        """Put a part at pose X_WP in the world (on the table, on the other part, anywhere not held)."""
        X_WP = check_pose(X_WP, f"pose of part {part!r}")
        self._move_part(part, None, X_WP)
        self.part_state[part] = (None, X_WP)

    def attach_part(self, part: str, arm: Arm, X_GP: np.ndarray) -> None:
        """Let `arm` hold a part at X_GP (the part in the TCP frame); it then moves with the hand."""
        X_GP = check_pose(X_GP, f"grasp of part {part!r}")
        arm = Arm.parse(arm)
        tcp = self.robot.model.frames[self.robot.tcp_frame[arm]]
        self._move_part(part, arm, (tcp.placement * pin.SE3(X_GP)).homogeneous)
        self.part_state[part] = (arm, X_GP)

    def _move_part(self, part: str, slot: Arm | None, placement: np.ndarray) -> None:
        """Show the part in one slot (world or a hand) at `placement`, every other slot parked."""
        state = self.part_state.get(part)
        if state is not None and state[0] == slot:
            # same slot: only its placement changes, the active pairs stay as they are (the grasp filter's loop)
            se3 = pin.SE3(placement)
            for slot_arm, gid in self._part_slots(part):
                if slot_arm == slot:
                    self.gmodel.geometryObjects[gid].placement = se3
            self._static_hit = None
            return
        for slot_arm, gid in self._part_slots(part):
            self._set_slot(gid, placement if slot_arm == slot else None)

    def remove_part(self, part: str) -> None:
        """Take a part out of the scene entirely."""
        for _, gid in self._part_slots(part):
            self._set_slot(gid, None)
        self.part_state[part] = None

    def set_opening(self, arm: Arm, opening_m: float) -> None:
        """Move the fingers of `arm` to a jaw opening (m)."""
        arm = Arm.parse(arm)
        key = (arm, float(opening_m))
        placements = self._finger_placements.get(key)
        if placements is None:   # a handful of openings recur thousands of times in a grasp filter
            tcp = self.robot.model.frames[self.robot.tcp_frame[arm]]
            placements = [(self.world.gripper_gid[(arm, name)], tcp.placement * pin.SE3(X_GB))
                          for name, X_GB, _ in self.robot.gripper.boxes(opening_m)]
            if len(self._finger_placements) < 4096:
                self._finger_placements[key] = placements
        for gid, placement in placements:
            self.gmodel.geometryObjects[gid].placement = placement

    # -- queries -------------------------------------------------------------------------------------------
    def active_pairs(self) -> list[tuple[str, str, PairKind]]:
        """The pairs checked in the scene as it is now: geometry names and how each is treated."""
        return [(self.names[a], self.names[b], kind) for (a, b), kind, on in
                zip(self.world._pair_geoms, self.world.pair_kind, self._pair_on) if on]

    def _fixed_pairs_collide(self) -> bool:
        """The verdict of the active pairs of two world-fixed bodies (their placements are their world poses)."""
        if self._static_hit is None:
            pin.updateGeometryPlacements(self.robot.model, self.data, self.gmodel, self.gdata)
            self._static_hit = any(self._pair_on[i] and pin.computeCollision(self.gmodel, self.gdata, i)
                                   for i in self._static_pairs)
        return self._static_hit

    def in_collision(self, q: np.ndarray) -> bool:
        """Whether configuration q (full, rad) collides with anything checked; stops at the first hit."""
        if self._static_hit is None:
            self._fixed_pairs_collide()
        return self._static_hit or bool(pin.computeCollisions(self.robot.model, self.data, self._broadphase,
                                                              np.asarray(q, dtype=np.float64), True))

    def check(self, q: np.ndarray) -> CollisionReport:
        """All colliding pairs at configuration q, by geometry name (every active pair, no broad phase)."""
        objects, active = self.gmodel.geometryObjects, self.gdata.activeCollisionPairs
        disabled = [gid for gid, count in enumerate(self._moving_pairs_of) if count == 0]
        for gid in disabled:
            objects[gid].disableCollision = False
        for i in self._static_pairs:
            active[i] = self._pair_on[i]
        try:
            pin.computeCollisions(self.robot.model, self.data, self.gmodel, self.gdata,
                                  np.asarray(q, dtype=np.float64), False)
            pairs = [(self.names[a], self.names[b]) for (a, b), res, on in
                     zip(self.world._pair_geoms, self.gdata.collisionResults, self._pair_on)
                     if on and res.isCollision()]
        finally:
            for gid in disabled:
                objects[gid].disableCollision = True
            for i in self._static_pairs:
                active[i] = False
        return CollisionReport(pairs)
