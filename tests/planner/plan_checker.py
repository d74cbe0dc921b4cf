"""An independent re-validation of a plan, written from the physics of the task and not from the planner's code.

Nothing of `planner` runs here: the robot is the URDF's collision boxes moved by forward kinematics computed
here (xml + numpy), the hand is rebuilt from the gripper's documented sizes (`GripperSpec` is read as data), the
table and the parts are python-fcl geometry (boxes, BVH meshes), and the plan and timed plan are read as data.

`PlanChecker.check(plan)` replays the geometric segments (interpolated here so that no joint moves more than
`max_step_rad` and the TCP no more than `max_tcp_step_m` between checked states); `check_timed(plan, timed, ...)`
replays the timed trajectory at its control-rate samples. Both keep their own state (configuration, where each
part is, which hand holds what) and check:
  - every motion starts where the last one ended and only its arm moves; positions inside the URDF limits;
    timed samples at the control rate, within the velocity/acceleration caps (also by finite differences);
  - collisions, the held part included: robot boxes against each other (pairs mounted overlapping at the
    start configuration, and links of one arm fewer than 3 apart, are not compared), the table and the parts;
    a part may touch the table or the other part only by `contact_tolerance_m` of penetration, and a held part
    only in the motions meant to touch (lift, descend, insert) — everywhere else it must not touch at all;
  - the gripper closes only with part material between the pads (rays along the closing axis), each finger's
    sweep from the open width down to its contact is free of the part, and the part then follows the hand
    rigidly with X_GP from forward kinematics at the closing configuration;
  - a hand-over: a hand may close on a part the other hand holds; nothing moves while both hold it; the first
    hand then opens (a segment's `gripper_before`) and the part stays with the second;
  - a released part rests on the table or is the second part assembled; the final poses match the base composed
    with the relative pose, and the plan's `final_poses`, within 1 mm / 0.5 deg (1e-6 for the geometric replay).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import fcl
import numpy as np
import trimesh

TOUCHING_KINDS = ("lift", "descend", "insert")   # motions meant to touch: the held part may meet its support


@dataclass
class CheckReport:
    """What the replay found: errors (empty when the plan is valid), how much was checked, where parts ended."""

    errors: list[str] = field(default_factory=list)
    states_checked: int = 0
    grasps_closed: int = 0
    releases: int = 0
    handovers: int = 0
    timed_samples_checked: int = 0
    final_poses: dict[str, np.ndarray] = field(default_factory=dict)
    max_joint_step_rad: float = 0.0
    max_tcp_step_m: float = 0.0
    max_penetration_m: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.errors

    def __str__(self) -> str:
        head = (f"{self.states_checked} states, {self.grasps_closed} grasps, {self.releases} releases checked; "
                f"largest steps {self.max_joint_step_rad:.4f} rad / {self.max_tcp_step_m * 1e3:.2f} mm; "
                f"deepest allowed contact {self.max_penetration_m * 1e3:.2f} mm")
        return head if self.ok else head + "\n  " + "\n  ".join(self.errors[:20])


class _Fail(Exception):
    pass


# -- kinematics from the URDF ----------------------------------------------------------------------------------
def _origin(el) -> np.ndarray:
    X = np.eye(4)
    if el is None:
        return X
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    r, p, y = [float(v) for v in el.get("rpy", "0 0 0").split()]
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    X[:3, :3] = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                 [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                 [-sp, cp * sr, cp * cr]]          # URDF: R = Rz(yaw) Ry(pitch) Rx(roll)
    X[:3, 3] = xyz
    return X


class UrdfKinematics:
    """Forward kinematics of a URDF's revolute/fixed tree, batched over configurations, and its collision boxes."""

    def __init__(self, urdf: Path):
        root = ET.parse(urdf).getroot()
        self.boxes: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for link in root.findall("link"):
            for col in link.findall("collision"):
                box = col.find("geometry/box")
                if box is not None:
                    size = np.array([float(v) for v in box.get("size").split()])
                    self.boxes.setdefault(link.get("name"), []).append((_origin(col.find("origin")), size))
        self.joints = []
        for j in root.findall("joint"):
            axis = j.find("axis")
            lim = j.find("limit")
            self.joints.append({
                "name": j.get("name"), "type": j.get("type"), "parent": j.find("parent").get("link"),
                "child": j.find("child").get("link"), "origin": _origin(j.find("origin")),
                "axis": np.array([float(v) for v in (axis.get("xyz") if axis is not None else "1 0 0").split()]),
                "lower": float(lim.get("lower", "-inf")) if lim is not None else -np.inf,
                "upper": float(lim.get("upper", "inf")) if lim is not None else np.inf,
                "velocity": float(lim.get("velocity", "inf")) if lim is not None else np.inf})
        children = {j["child"] for j in self.joints}
        self.root = next(j["parent"] for j in self.joints if j["parent"] not in children)
        order, known = [], {self.root}
        while len(order) < len(self.joints):
            for j in self.joints:
                if j["parent"] in known and j["child"] not in known:
                    order.append(j)
                    known.add(j["child"])
        self.joints = order
        self.parent_link = {j["child"]: j["parent"] for j in self.joints}
        self.velocity = {j["name"]: j["velocity"] for j in self.joints}
        self.joint_of_link = {j["child"]: j["name"] for j in self.joints}

    def limits(self, names) -> tuple[np.ndarray, np.ndarray]:
        by = {j["name"]: j for j in self.joints}
        return np.array([by[n]["lower"] for n in names]), np.array([by[n]["upper"] for n in names])

    def link_poses(self, Q: np.ndarray, names) -> dict[str, np.ndarray]:
        """World poses (N, 4, 4) of every link for configurations Q (N, len(names)) in `names` order."""
        Q = np.atleast_2d(Q)
        n = len(Q)
        col = {name: i for i, name in enumerate(names)}
        T = {self.root: np.broadcast_to(np.eye(4), (n, 4, 4))}
        for j in self.joints:
            X = T[j["parent"]] @ j["origin"]
            if j["type"] in ("revolute", "continuous") and j["name"] in col:
                a = j["axis"] / np.linalg.norm(j["axis"])
                K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                th = Q[:, col[j["name"]]]
                M = np.tile(np.eye(4), (n, 1, 1))
                M[:, :3, :3] = (np.eye(3) + np.sin(th)[:, None, None] * K
                                + (1 - np.cos(th))[:, None, None] * (K @ K))
                X = X @ M
            T[j["child"]] = X
        return T


def _hand(gripper) -> tuple[np.ndarray, callable]:
    """X_LG (TCP in the tip link) and boxes(opening) -> [(name, X_GB, size)], from the gripper's documented sizes:
    the hand hangs off the tip link with approach z_G = -x_L and closing axis y_G = +y_L; the palm face sits
    mount_offset + palm_depth from the link origin, the TCP finger_length - pad_length/2 beyond it."""
    g = gripper
    tcp_depth = g.finger_length_m - g.pad_length_m / 2
    X_LG = np.eye(4)
    X_LG[:3, 0], X_LG[:3, 1], X_LG[:3, 2] = [0, 0, 1], [0, 1, 0], [-1, 0, 0]
    X_LG[:3, 3] = [-(g.mount_offset_m + g.palm_depth_m + tcp_depth), 0, 0]

    def boxes(opening: float):
        palm = np.eye(4)
        palm[2, 3] = -tcp_depth - g.palm_depth_m / 2
        out = [("palm", palm, np.array([g.palm_height_m, g.palm_width_m, g.palm_depth_m]))]
        for k, sign in enumerate((-1.0, 1.0)):
            X = np.eye(4)
            X[1, 3] = sign * (opening / 2 + g.finger_thickness_m / 2)
            X[2, 3] = -tcp_depth + g.finger_length_m / 2
            out.append((f"finger_{k}", X, np.array([g.finger_width_m, g.finger_thickness_m, g.finger_length_m])))
        return out

    return X_LG, boxes


def _bvh(mesh: trimesh.Trimesh) -> fcl.BVHModel:
    m = fcl.BVHModel()
    m.beginModel(len(mesh.vertices), len(mesh.faces))
    m.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    m.endModel()
    return m


@dataclass
class _Body:
    name: str
    owner: str            # "torso", an arm name, "table", or "part"
    chain: int            # position along the arm (0 = J0 link, 6 = hand); -1 otherwise
    obj: fcl.CollisionObject
    link: str | None      # moves with this link (None: fixed in the world)
    X_LB: np.ndarray      # pose in the link (or the world)
    centre: np.ndarray    # bounding box in the body frame: centre and half extents
    half: np.ndarray
    part: str | None = None
    finger: bool = False


def _bounds_of_box(size) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(3), np.asarray(size, float) / 2


def closing(mesh: trimesh.Trimesh, X_PG: np.ndarray, opening: float, gripper) -> tuple[float, bool]:
    """Close the jaws from `opening` on a part (mesh in P, TCP at X_PG): the width between the pads where they
    meet it (rays along the closing axis y_G from each pad), and whether each finger's sweep from the opening down
    to its contact is free of the part. Raises ValueError (with the reason) when no material is between the pads
    or the part is wider than the stroke."""
    centre, x, y, z = X_PG[:3, 3], X_PG[:3, 0], X_PG[:3, 1], X_PG[:3, 2]
    half = opening / 2 + 1e-4
    travel = []
    for sign in (1.0, -1.0):
        origin = centre + sign * half * y
        locs, _, _ = mesh.ray.intersects_location([origin], [-sign * y])
        d = np.linalg.norm(locs - origin, axis=1) if len(locs) else np.zeros(0)
        d = d[d <= 2 * half]
        if not len(d):
            raise ValueError(f"but no part surface lies between the pads (opening {opening * 1e3:.1f} mm)")
        travel.append(float(d.min()))
    width = 2 * half - sum(travel)
    if width <= 0:
        raise ValueError("with the pads outside the part")
    if width > gripper.max_opening_m:
        raise ValueError(f"{width * 1e3:.1f} mm wide between the pads, beyond the stroke")
    g = gripper
    tcp_depth = g.finger_length_m - g.pad_length_m / 2
    part = fcl.CollisionObject(_bvh(mesh))
    for sign, d in zip((1.0, -1.0), travel):
        inner = half - d + 2e-4                  # 0.2 mm short of the contact
        outer = opening / 2 + g.finger_thickness_m
        if outer <= inner:
            continue
        X = np.eye(4)
        X[:3, :3] = np.c_[x, y, z]
        X[:3, 3] = centre + sign * (inner + outer) / 2 * y + (-tcp_depth + g.finger_length_m / 2) * z
        box = fcl.CollisionObject(fcl.Box(g.finger_width_m, outer - inner, g.finger_length_m),
                                  fcl.Transform(X[:3, :3], X[:3, 3]))
        if fcl.collide(box, part, fcl.CollisionRequest(), fcl.CollisionResult()):
            return width, False
    return width, True


class PlanChecker:
    """Replays a plan on its own geometry; `check(plan)` / `check_timed(plan, timed, ...)` return a `CheckReport`.

    Reads only data from `robot` (URDF path, arm joint names and tip links, gripper sizes) and `world` (table
    sizes, part meshes, contact tolerance).
    """

    def __init__(self, robot, world, order: tuple[str, str], X_AB: np.ndarray,
                 max_step_rad: float = 0.01, max_tcp_step_m: float = 0.005, pose_tol_m: float = 1e-6,
                 rest_tol_m: float = 1.5e-3, width_tol_m: float = 2e-3,
                 assembled_poses: dict[str, np.ndarray] | None = None):
        self.kin = UrdfKinematics(Path(robot.urdf_path))
        self.arms = {a.value: (tuple(spec.joint_names), spec.tip_link) for a, spec in robot.arms.items()}
        self.gripper = robot.gripper
        self.X_LG, self.hand_boxes = _hand(robot.gripper)
        self.table = world.table
        self.tolerance = float(world.contact_tolerance_m)
        self.meshes: dict[str, trimesh.Trimesh] = dict(world.part_meshes)
        self.order = tuple(order)
        self.X_AB = None if X_AB is None else np.asarray(X_AB, float)
        # N parts: every part's assembled pose in the first part's frame (then X_AB is None)
        self.assembled = None if assembled_poses is None else {k: np.asarray(v, float)
                                                               for k, v in assembled_poses.items()}
        self.max_step, self.max_tcp = max_step_rad, max_tcp_step_m
        self.pose_tol, self.rest_tol, self.width_tol = pose_tol_m, rest_tol_m, width_tol_m
        self.samples = {n: np.vstack([m.vertices, trimesh.sample.sample_surface(m, 400, seed=1)[0]])
                        for n, m in self.meshes.items()}
        self._depth_cache: dict[bytes, float] = {}
        self._build_bodies()

    # -- geometry -------------------------------------------------------------------------------------------
    def _build_bodies(self) -> None:
        arm_rank = {j: (arm, i) for arm, (joints, _) in self.arms.items() for i, j in enumerate(joints)}
        self.bodies: list[_Body] = []
        for link, boxes in self.kin.boxes.items():
            owner, chain = "torso", -1
            joint = self.kin.joint_of_link.get(link)
            if joint in arm_rank:
                owner, chain = arm_rank[joint]
            for k, (X, size) in enumerate(boxes):
                self.bodies.append(_Body(f"{link}_{k}", owner, chain, fcl.CollisionObject(fcl.Box(*size)), link, X,
                                         *_bounds_of_box(size)))
        self.finger_index: dict[tuple[str, str], int] = {}
        for arm, (_, tip) in self.arms.items():
            for name, X_GB, size in self.hand_boxes(self.gripper.max_opening_m):
                self.finger_index[(arm, name)] = len(self.bodies)
                self.bodies.append(_Body(f"{arm}_{name}", arm, 6, fcl.CollisionObject(fcl.Box(*size)), tip,
                                         self.X_LG @ X_GB, *_bounds_of_box(size), finger=name.startswith("finger")))
        t = self.table
        (x0, x1), (y0, y1) = t.x_range_m, t.y_range_m
        X = np.eye(4)
        X[:3, 3] = [(x0 + x1) / 2, (y0 + y1) / 2, t.height_m - t.thickness_m / 2]
        size = np.array([x1 - x0, y1 - y0, t.thickness_m])
        self.bodies.append(_Body("table", "table", -1, fcl.CollisionObject(fcl.Box(*size)), None, X,
                                 *_bounds_of_box(size)))
        self.part_index = {}
        for name, mesh in self.meshes.items():
            lo, hi = mesh.bounds
            self.part_index[name] = len(self.bodies)
            self.bodies.append(_Body(name, "part", -1, fcl.CollisionObject(_bvh(mesh)), None, np.eye(4),
                                     (lo + hi) / 2, (hi - lo) / 2,
                                     part=name))

    def _robot_pairs(self, q_start: np.ndarray, names) -> list[tuple[int, int]]:
        """Robot-robot and robot-table pairs to compare: not mounted overlapping at the start configuration."""
        robot = [i for i, b in enumerate(self.bodies) if b.owner not in ("table", "part")]
        pairs = []
        for ii, i in enumerate(robot):
            for j in robot[ii + 1:]:
                a, b = self.bodies[i], self.bodies[j]
                if a.owner == "torso" and b.owner == "torso":
                    continue
                if a.owner == b.owner and abs(a.chain - b.chain) < 3:
                    continue
                pairs.append((i, j))
        table = next(i for i, b in enumerate(self.bodies) if b.owner == "table")
        pairs += [(i, table) for i in robot if self.bodies[i].owner != "torso"]
        poses = self._poses(np.atleast_2d(q_start), names, {}, {})
        return [(i, j) for i, j in pairs if not self._collide(i, j, poses, 0)]

    def _poses(self, Q, names, held: dict, resting: dict) -> list[np.ndarray | None]:
        """World poses (N, 4, 4) of every body; None for a part that is not in the scene."""
        T = self.kin.link_poses(Q, names)
        out = []
        for b in self.bodies:
            if b.part is not None:
                if b.part in held:
                    arm, X_GP = held[b.part]
                    out.append(T[self.arms[arm][1]] @ self.X_LG @ X_GP)
                elif b.part in resting:
                    out.append(np.broadcast_to(resting[b.part], (len(Q), 4, 4)))
                else:
                    out.append(None)
            elif b.link is None:
                out.append(np.broadcast_to(b.X_LB, (len(Q), 4, 4)))
            else:
                out.append(T[b.link] @ b.X_LB)
        return out

    def _collide(self, i: int, j: int, poses, k: int) -> bool:
        a, b = self.bodies[i], self.bodies[j]
        Xa, Xb = poses[i][k], poses[j][k]
        a.obj.setTransform(fcl.Transform(Xa[:3, :3], Xa[:3, 3]))
        b.obj.setTransform(fcl.Transform(Xb[:3, :3], Xb[:3, 3]))
        return fcl.collide(a.obj, b.obj, fcl.CollisionRequest(), fcl.CollisionResult()) > 0

    def _depth(self, part: str, X_WP: np.ndarray, other: str | None, X_WO: np.ndarray | None) -> float:
        """Penetration (m) of a part into the table (other None) or into the other part, and of that into it."""
        if other is None:
            z = (self.meshes[part].vertices @ X_WP[:3, :3].T + X_WP[:3, 3])[:, 2].min()
            return max(0.0, self.table.height_m - z)
        key = np.r_[X_WP.ravel(), X_WO.ravel()].round(9).tobytes() + (part + other).encode()
        if key not in self._depth_cache:
            depth = 0.0
            for (p, X), (o, Y) in (((part, X_WP), (other, X_WO)), ((other, X_WO), (part, X_WP))):
                pts = self.samples[p] @ X[:3, :3].T + X[:3, 3]
                local = (pts - Y[:3, 3]) @ Y[:3, :3]
                depth = max(depth, float(np.max(trimesh.proximity.signed_distance(self.meshes[o], local))))
            self._depth_cache[key] = depth
        return self._depth_cache[key]

    def _scene_pairs(self, robot_pairs, held: dict, resting: dict, openings: dict) -> list[tuple[int, int, str]]:
        """Every pair to check in this scene, with its rule: 'none' (no touching) or 'contact' (tolerance)."""
        pairs = [(i, j, "none") for i, j in robot_pairs]
        robot = [i for i, b in enumerate(self.bodies) if b.owner not in ("table", "part")]
        table = next(i for i, b in enumerate(self.bodies) if b.owner == "table")
        present = [p for p in self.meshes if p in held or p in resting]
        for p in present:
            ip = self.part_index[p]
            for i in robot:
                b = self.bodies[i]
                if p in held and b.owner == held[p][0] and b.finger:
                    continue       # the fingers hold the part by design
                pairs.append((ip, i, "none"))
            pairs.append((ip, table, "contact"))
        for a_i, a in enumerate(present):
            for b in present[a_i + 1:]:
                pairs.append((self.part_index[a], self.part_index[b], "contact"))
        return pairs

    def _set_fingers(self, openings: dict) -> None:
        for arm, opening in openings.items():
            for name, X_GB, _ in self.hand_boxes(opening):
                self.bodies[self.finger_index[(arm, name)]].X_LB = self.X_LG @ X_GB

    def _check_states(self, tag: str, Q: np.ndarray, names, held, resting, openings, touching: bool) -> None:
        """Collisions of every state of Q in the scene; a part contact within the tolerance is allowed for
        resting parts, and for a held part only when `touching`."""
        self._set_fingers(openings)
        poses = self._poses(Q, names, held, resting)
        self.report.states_checked += len(Q)
        boxes = {}   # world AABB (centre, half extents) per body and state: a cheap cull before fcl
        for i, b in enumerate(self.bodies):
            if poses[i] is not None:
                R = poses[i][:, :3, :3]
                boxes[i] = (np.einsum("nij,j->ni", R, b.centre) + poses[i][:, :3, 3],
                            np.einsum("nij,j->ni", np.abs(R), b.half) + 1e-6)
        for i, j, rule in self._scene_pairs(self._pairs, held, resting, openings):
            a, b = self.bodies[i], self.bodies[j]
            (ca, ha), (cb, hb) = boxes[i], boxes[j]
            near = np.flatnonzero(np.all(np.abs(ca - cb) <= ha + hb, axis=1))
            for k in near:
                if not self._collide(i, j, poses, k):
                    continue
                held_part = a.part in held or b.part in held
                if rule == "contact" and (touching or not held_part):
                    other = None if b.owner == "table" else b.part
                    d = self._depth(a.part, poses[i][k], other, None if other is None else poses[j][k])
                    self.report.max_penetration_m = max(self.report.max_penetration_m, d)
                    if d <= self.tolerance + 1e-6:
                        continue
                    self._err(f"{tag}: {a.name} is {d * 1e3:.2f} mm into {b.name} at state {k}/{len(Q)} "
                              f"(contact tolerance {self.tolerance * 1e3:.2f} mm)")
                else:
                    why = " (a held part may touch only while lifting, setting down or inserting)" \
                        if rule == "contact" else ""
                    self._err(f"{tag}: collision {a.name}↔{b.name} at state {k}/{len(Q)}{why}")
                return

    # -- the gripper -------------------------------------------------------------------------------------------
    def _where(self, part: str, q: np.ndarray, poses, held) -> np.ndarray:
        """The part's pose now: where it rests, or where the hand holding it carries it."""
        if held.get(part):
            arm, X_GP = next(iter(held[part].items()))
            return self._tcp(arm, q[None])[0] @ X_GP
        return poses[part]

    def _close(self, tag, seg, X_WG, poses, held, openings, q) -> None:
        if seg.part not in self.meshes:
            raise _Fail(f"{tag}: closes on {seg.part!r}, which is not a part ({list(self.meshes)})")
        if any(seg.arm.value in hands for hands in held.values()):
            raise _Fail(f"{tag}: closes on {seg.part!r} with a hand that already holds a part")
        X_WP = self._where(seg.part, q, poses, held)
        X_PG = np.linalg.inv(X_WP) @ X_WG
        try:
            width, sweep_free = closing(self.meshes[seg.part], X_PG, openings[seg.arm.value], self.gripper)
        except ValueError as exc:
            raise _Fail(f"{tag}: gripper closes on {seg.part} {exc}") from None
        if not sweep_free:
            self._err(f"{tag}: a finger closing on {seg.part} meets the part before its contact (it would stop "
                      f"early)")
        X_GP = np.linalg.inv(X_WG) @ X_WP
        if seg.X_GP is not None and np.abs(np.asarray(seg.X_GP) - X_GP).max() > max(self.pose_tol, 1e-6):
            self._err(f"{tag}: the plan's X_GP differs from forward kinematics by "
                      f"{np.abs(np.asarray(seg.X_GP) - X_GP).max():.2e}")
        held.setdefault(seg.part, {})[seg.arm.value] = X_GP
        openings[seg.arm.value] = width
        self.report.grasps_closed += 1

    def _open(self, tag, arm: str, q: np.ndarray, poses, held) -> None:
        """`arm` lets go: the part stays in the other hand if one holds it, else it must rest."""
        mine = [p for p, hands in held.items() if arm in hands]
        if not mine:
            raise _Fail(f"{tag}: opens the {arm} gripper while holding nothing")
        part = mine[0]
        X_WP = self._tcp(arm, q[None])[0] @ held[part].pop(arm)
        if held[part]:              # a hand-over: the part rides on in the other hand
            other, X_GP = next(iter(held[part].items()))
            if np.abs(self._tcp(other, q[None])[0] @ X_GP - X_WP).max() > 1e-6:
                self._err(f"{tag}: the two hands disagree on where {part} is")
            self.report.handovers += 1
            return
        del held[part]
        poses[part] = X_WP
        self._resting(part, poses[part], poses)
        self.report.releases += 1

    def _resting(self, part: str, X_WP: np.ndarray, poses: dict[str, np.ndarray]) -> str:
        z = (self.meshes[part].vertices @ X_WP[:3, :3].T + X_WP[:3, 3])[:, 2].min()
        if abs(z - self.table.height_m) <= self.rest_tol:
            return "table"
        if self.assembled is not None:
            for o, X_WO in poses.items():
                if o != part and o in self.assembled and part in self.assembled:
                    X_expect = X_WO @ np.linalg.inv(self.assembled[o]) @ self.assembled[part]
                    if _pose_error(X_expect, X_WP)[0] <= max(self.pose_tol, 1e-4):
                        return "assembled"
            raise _Fail(f"{part} released at a pose that is neither on the table (lowest point {z:.4f} m) nor "
                        f"assembled on another part")
        a, b = self.order
        X_expect = None
        if part == b and a in poses:
            X_expect = poses[a] @ self.X_AB
        elif part == a and b in poses:
            X_expect = poses[b] @ np.linalg.inv(self.X_AB)
        if X_expect is not None and _pose_error(X_expect, X_WP)[0] <= max(self.pose_tol, 1e-4):
            return "assembled"
        raise _Fail(f"{part} released at a pose that is neither on the table (lowest point {z:.4f} m, table "
                    f"{self.table.height_m} m) nor assembled on the other part")

    # -- replays ------------------------------------------------------------------------------------------------
    def check(self, plan, timed: bool = False) -> CheckReport:
        """Replay the plan's geometric segments, densely interpolated here; with `timed`, replay `plan.timed` at
        its samples instead (velocity caps: the URDF's limits)."""
        if timed:
            return self.check_timed(plan, plan.timed, self.kin.velocity, np.inf, plan.timed["control_rate_hz"])
        self._events = None
        return self._run(plan, lambda i, seg, q: self._dense(seg, q))

    def check_timed(self, plan, timed, velocity_rad_s, acceleration_rad_s2, control_rate_hz: float,
                    pose_tol_m: float = 1e-3, pose_tol_rad: float = math.radians(0.5)) -> CheckReport:
        """Replay the timed plan (a `TimedPlan` or its dict) at its samples; caps are scalars or per joint name."""
        from planner.trajectory import TimedPlan   # the timed plan's data format

        timed = TimedPlan.from_dict(timed) if isinstance(timed, dict) else timed
        motions = sorted(timed.motions, key=lambda m: m.t_start_s)
        by_segment = {}
        for m in motions:
            i = int(m.trajectory.name.split("-")[0])
            by_segment[i] = m
        self._timed_args = (velocity_rad_s, acceleration_rad_s2, control_rate_hz)
        self._events = sorted(timed.gripper_events, key=lambda e: e.t_start_s)
        self._clock = 0.0
        tol = (pose_tol_m, pose_tol_rad)
        return self._run(plan, lambda i, seg, q: self._timed_states(i, seg, q, by_segment), tol)

    def _err(self, msg: str) -> None:
        self.report.errors.append(msg)
        if len(self.report.errors) >= 20:
            raise _Fail("too many errors; stopped")

    def _tcp(self, arm: str, Q: np.ndarray) -> np.ndarray:
        return self.kin.link_poses(Q, self.names)[self.arms[arm][1]] @ self.X_LG

    def _dense(self, seg, q) -> np.ndarray:
        path = np.asarray(seg.path, float)
        states = [path[:1]]
        for a, b in zip(path[:-1], path[1:]):
            n = max(1, int(np.ceil(np.max(np.abs(b - a)) / self.max_step)))
            while True:
                s = np.arange(0, n + 1) / n
                S = a + s[:, None] * (b - a)
                p = self._tcp(seg.arm.value, S)[:, :3, 3]
                steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
                if steps.max(initial=0.0) <= self.max_tcp or n > 4096:
                    break
                n *= 2
            self.report.max_tcp_step_m = max(self.report.max_tcp_step_m, float(steps.max(initial=0.0)))
            self.report.max_joint_step_rad = max(self.report.max_joint_step_rad, float(np.max(np.abs(b - a)) / n))
            states.append(S[1:])
        return np.concatenate(states)

    def _timed_states(self, i, seg, q, by_segment) -> np.ndarray:
        velocity, acceleration, rate = self._timed_args
        tag = f"timed segment {i} ({seg.kind.value})"
        m = by_segment.get(i)
        if m is None:
            raise _Fail(f"{tag}: no timed trajectory for this segment")
        tr = m.trajectory
        if m.t_start_s < self._clock - 1e-9:
            self._err(f"{tag}: starts at {m.t_start_s:.3f} s, before the last motion or gripper action ended")
        self._clock = m.t_end_s
        cols = [self.names.index(n) for n in tr.joint_names]
        self.report.timed_samples_checked += len(tr.t)
        Q = np.tile(q, (len(tr.t), 1))
        Q[:, cols] = tr.q
        dt = np.diff(tr.t)
        # control-rate steps; the last one may absorb a final sliver of up to a fifth of a step
        if len(dt) and (np.abs(dt[:-1] - 1.0 / rate).max(initial=0.0) > 1e-9 or dt[-1] > 1.2 / rate + 1e-9
                        or dt.min() <= 0):
            self._err(f"{tag}: samples {dt.min():.4f}..{dt.max():.4f} s apart, not at the {rate:g} Hz control rate")
        vmax = np.array([velocity[n] if isinstance(velocity, dict) else velocity for n in tr.joint_names])
        amax = np.array([acceleration[n] if isinstance(acceleration, dict) else acceleration for n in tr.joint_names])
        if np.any(np.abs(tr.qd) > vmax * (1 + 1e-6)) or np.any(np.abs(tr.qdd) > amax * (1 + 1e-6)):
            self._err(f"{tag}: velocity {np.abs(tr.qd).max():.3f} or acceleration {np.abs(tr.qdd).max():.3f} "
                      f"beyond the caps")
        if len(dt) and np.any(np.abs(np.diff(tr.q, axis=0)) > vmax * dt[:, None] * (1 + 1e-3) + 1e-9):
            self._err(f"{tag}: positions change faster than the velocity cap between samples")
        if tr.qd.size and (np.abs(tr.qd[[0, -1]]).max() > 1e-9):
            self._err(f"{tag}: does not start and end at rest")
        self.report.max_joint_step_rad = max(self.report.max_joint_step_rad,
                                             float(np.abs(np.diff(Q, axis=0)).max(initial=0.0)))
        return Q

    def _run(self, plan, states_of, final_tol=None) -> CheckReport:
        self.report = CheckReport()
        self.names = list(plan.joint_names)
        self._n_event = 0
        try:
            self._replay(plan, states_of, final_tol)
        except _Fail as exc:
            self.report.errors.append(str(exc))
        return self.report

    def _replay(self, plan, states_of, final_tol) -> None:
        names = self.names
        lo, hi = self.kin.limits(names)
        lo, hi = lo - 1e-9, hi + 1e-9
        poses = {k: np.asarray(v, float).copy() for k, v in plan.initial_poses.items()}
        held: dict[str, dict[str, np.ndarray]] = {}   # part -> {arm: X_GP from FK at closing}, closing order
        q = np.asarray(plan.q_start, float).copy()
        if not np.all((q >= lo) & (q <= hi)):
            raise _Fail("q_start is outside the joint limits")
        self._pairs = self._robot_pairs(q, names)
        openings = {arm: self.gripper.max_opening_m for arm in self.arms}
        self._check_states("start", q[None], names, {}, poses, openings, True)
        n_events = 0
        for i, seg in enumerate(plan.segments):
            arm = seg.arm.value
            tag = f"segment {i} ({seg.kind.value}, {arm}, {seg.label!r})"
            if seg.gripper_before == "open":
                n_events += 1
                self._event(tag, seg, "open")
                self._open(tag, arm, q, poses, held)
            elif seg.gripper_before is not None:
                self._err(f"{tag}: unknown gripper action before it {seg.gripper_before!r}")
            both = [p for p, hands in held.items() if len(hands) > 1]
            if both:
                self._err(f"{tag}: moves while both hands hold {both}")
            path = np.asarray(seg.path, float)
            if path.ndim != 2 or path.shape[1] != len(names) or not np.all(np.isfinite(path)):
                raise _Fail(f"{tag}: path is not a finite (M, {len(names)}) array")
            Q = states_of(i, seg, q)
            if np.abs(Q[0] - q).max() > 1e-6:
                self._err(f"{tag}: starts {np.abs(Q[0] - q).max():.2e} rad away from where the last one ended")
            moving = [names.index(n) for n in self.arms[arm][0]]
            still = np.setdiff1d(np.arange(len(names)), moving)
            if np.abs(Q[:, still] - q[still]).max() > 1e-12:
                self._err(f"{tag}: joints outside the {arm} arm move")
            if np.any((Q < lo) | (Q > hi)):
                self._err(f"{tag}: a state outside the joint limits")
            mine = [p for p, hands in held.items() if arm in hands]
            if seg.held != bool(mine) or (mine and seg.part not in mine):
                self._err(f"{tag}: plan says held={seg.held} for {seg.part}, replay holds {mine}")
            if mine:
                if abs(seg.opening_m - openings[arm]) > self.width_tol:
                    self._err(f"{tag}: plan holds {mine[0]} at {seg.opening_m * 1e3:.1f} mm, the part is "
                              f"{openings[arm] * 1e3:.1f} mm wide between the pads")
            else:
                if not (0.0 < seg.opening_m <= self.gripper.max_opening_m + 1e-12):
                    self._err(f"{tag}: jaw opening {seg.opening_m} m outside the stroke")
                openings[arm] = min(seg.opening_m, self.gripper.max_opening_m)
            resting = {p: X for p, X in poses.items() if not held.get(p)}
            carried = {p: list(hands.items())[-1] for p, hands in held.items() if hands}
            self._check_states(tag, Q, names, carried, resting, openings, seg.kind.value in TOUCHING_KINDS)
            q = Q[-1].copy()
            X_WG = self._tcp(arm, q[None])[0]
            if seg.gripper_after in ("close", "open"):
                n_events += 1
                self._event(tag, seg, seg.gripper_after)
            if seg.gripper_after == "close":
                self._close(tag, seg, X_WG, poses, held, openings, q)
            elif seg.gripper_after == "open":
                self._open(tag, arm, q, poses, held)
            elif seg.gripper_after is not None:
                self._err(f"{tag}: unknown gripper action {seg.gripper_after!r}")
        if self._events is not None and n_events != len(self._events):
            self._err(f"the timed plan has {len(self._events)} gripper events, the plan {n_events}")
        if any(held.values()):
            self._err(f"the plan ends with {sorted(p for p, h in held.items() if h)} still held")
        self.report.final_poses = poses
        self._final(plan, poses, final_tol or (self.pose_tol, self.pose_tol))

    def _event(self, tag, seg, command: str) -> None:
        if self._events is None:      # the geometric replay has no gripper events
            return
        k = self._n_event
        self._n_event += 1
        if k >= len(self._events):
            raise _Fail(f"{tag}: no gripper event for its {seg.gripper_after}")
        e = self._events[k]
        if e.t_start_s < self._clock - 1e-9:
            self._err(f"{tag}: the gripper acts at {e.t_start_s:.3f} s, while the arm still moves")
        self._clock = max(self._clock, e.t_end_s)
        if e.arm != seg.arm.value or e.command.value != command:
            self._err(f"{tag}: gripper event {k} is {e.command.value} on {e.arm}, the plan says "
                      f"{command} on {seg.arm.value}")

    def _final(self, plan, poses, tol) -> None:
        if self.assembled is not None:
            if plan.base not in self.assembled:
                raise _Fail(f"plan base {plan.base!r} is not one of {list(self.assembled)}")
            X_W1 = poses[plan.base] @ np.linalg.inv(self.assembled[plan.base])
            for name, X_1P in self.assembled.items():
                dp, dR = _pose_error(X_W1 @ X_1P, poses[name])
                if dp > tol[0] or dR > tol[1]:
                    self._err(f"{name} ends {dp * 1e3:.3f} mm / {math.degrees(dR):.3f} deg away from its assembled "
                              f"pose on {plan.base}")
            return
        a, b = self.order
        if plan.base not in (a, b):
            raise _Fail(f"plan base {plan.base!r} is not one of {self.order}")
        other = b if plan.base == a else a
        X_rel = self.X_AB if plan.base == a else np.linalg.inv(self.X_AB)
        dp, dR = _pose_error(poses[plan.base] @ X_rel, poses[other])
        if dp > tol[0] or dR > tol[1]:
            self._err(f"{other} ends {dp * 1e3:.3f} mm / {math.degrees(dR):.3f} deg away from its assembled pose "
                      f"on {plan.base}")
        for name, X in plan.final_poses.items():
            dp, dR = _pose_error(np.asarray(X), poses[name])
            if dp > tol[0] or dR > tol[1]:
                self._err(f"plan.final_poses[{name!r}] differs from the replay by {dp * 1e3:.3f} mm / "
                          f"{math.degrees(dR):.3f} deg")


def _pose_error(X: np.ndarray, Y: np.ndarray) -> tuple[float, float]:
    """Position (m) and rotation angle (rad) between two poses."""
    dR = X[:3, :3].T @ Y[:3, :3]
    return (float(np.linalg.norm(X[:3, 3] - Y[:3, 3])),
            float(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))))
