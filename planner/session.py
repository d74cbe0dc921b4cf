"""Caches the integrated planner keeps between calls (`PlannerSession`) and the content digests that key them."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from planner.accessible import AccessibleGrasps, AccessSettings, GraspAccessibility
from planner.collision import CollisionWorld
from planner.grasps import GraspSet
from planner.level_cache import world_payload
from planner.parts import PartModel
from planner.robot import Arm


class PlannerSession:
    """Explicit caches reused across `plan_assembly` calls on the same robot, world, parts and grasps.

    Holds the accessibility tester (its IK seed libraries), the assembly level (it does not depend on the initial
    poses), the stable placements, every accessible-grasp set by (part, pose, grasps, other parts' poses) and every
    reach table by (part, pose, grasps) — the IK answers that do not depend on the other parts' poses — each
    arm's roadmap of the static cell, the IK tracking of straight TCP lines and polished grasps, the per-grasp
    answers of intermediate layers (`AccessibleRows`), and per world the motions found and the timed-sample checks
    by scene (`scene_answers`). Keys
    are exact byte digests of the inputs' content (the world by `world_key`: robot URDF, arms, gripper, table,
    obstacles, part meshes), so any change of an input misses and an equal world built again hits. Pass one session
    to successive calls; never shared between threads.
    """

    def __init__(self, max_entries: int = 4096) -> None:
        self.max_entries = max_entries     # accessible-grasp sets kept; the oldest go first
        self.accessibility: dict[tuple, GraspAccessibility] = {}   # by (world, start configuration, settings)
        self.levels: dict[tuple, object] = {}
        self.accessible: dict[tuple, AccessibleGrasps] = {}
        self.placements: dict[tuple, list] = {}
        self.reach: dict[tuple, object] = {}   # planner.accessible.ReachTable by (part, pose, grasps)
        self.roadmaps: dict[tuple, object] = {}   # planner.roadmap.Roadmap by (world, arm, start, settings)
        self.kinematics = _BoundedDict(16 * max_entries)   # IK-tracked lines and polished grasps (pure kinematics)
        self.arm_reach: dict[str, dict] = {}     # world key -> planner.feasibility.arm_reach of its robot
        self.handovers: dict[tuple, object] = {}     # planner.handover.HandoverPose by (part, pose, grasps, ...)
        self._scene_answers: dict[str, _BoundedDict] = {}   # world key -> scene answers (see scene_answers)
        self.accessible_rows = _BoundedDict(max_entries)   # AccessibleRows by accessible_key(only_ids=None)
        self.hits = {"assembly_level": 0}
        self.misses = {"assembly_level": 0}

    def clear(self) -> None:
        """Drop every cached entry (e.g. after the cell changed)."""
        self.__init__(self.max_entries)

    def tester(self, world: CollisionWorld, world_key: str, q_rest: np.ndarray,
               settings: AccessSettings) -> GraspAccessibility:
        """The accessibility tester of this world (its content key `world_key`), rest configuration and settings."""
        key = (world_key, digest(q_rest), settings)
        if key not in self.accessibility:
            self.accessibility[key] = GraspAccessibility(world.robot, world, q_rest, settings)
        return self.accessibility[key]

    def scene_answers(self, world_key: str) -> dict:
        """The scene answers of one world (`world_key`) by digest of query and scene: timed-sample collision checks
        and the paths of motions found (`planner.realize.PathRealizer`)."""
        if world_key not in self._scene_answers:
            self._scene_answers[world_key] = _BoundedDict(4 * self.max_entries)
        return self._scene_answers[world_key]

    @staticmethod
    def reach_key(world_key: str, part: str, X_WP: np.ndarray, q_start: np.ndarray, grasps_key: str,
                  approach_m: float) -> tuple:
        """Content key of a reach table: world, part, its pose and the start configuration, grasps, approach."""
        return (world_key, part, digest(X_WP, q_start), grasps_key, approach_m)

    @staticmethod
    def accessible_key(world_key: str, part: str, X_WP: np.ndarray, q_start: np.ndarray, grasps_key: str,
                       only_ids: np.ndarray | None, approach_m: float, others: dict[str, np.ndarray]) -> tuple:
        """Content key of an accessible-grasp set: the reach table's inputs, the grasp subset, the other parts."""
        only_key = None if only_ids is None else digest(np.asarray(only_ids, np.float64))
        return (world_key, part, digest(X_WP, q_start), grasps_key, only_key, approach_m,
                tuple(sorted((k, digest(v)) for k, v in others.items())))

    @staticmethod
    def level_key(world_key: str, parts: dict[str, PartModel], grasp_keys: dict[str, str], X_AB: np.ndarray,
                  q_start: np.ndarray, assembly_xy_m, retract_m: float, stability_ratio: float,
                  access_settings: AccessSettings) -> tuple:
        """Content key of an assembly level: world, parts and their grasps, X_AB, start, level settings."""
        return (world_key, tuple((n, part_digest(m), grasp_keys[n]) for n, m in parts.items()),
                digest(X_AB, q_start), assembly_xy_m, retract_m, stability_ratio, access_settings)

    def remember(self, key: tuple, value: AccessibleGrasps) -> AccessibleGrasps:
        """Store an accessible-grasp set, evicting the oldest beyond `max_entries`."""
        self.accessible[key] = value
        while len(self.accessible) > self.max_entries:
            self.accessible.pop(next(iter(self.accessible)))
        return value

    def remember_reach(self, key: tuple, table):
        """Store a reach table, evicting the oldest beyond `max_entries`."""
        self.reach[key] = table
        while len(self.reach) > self.max_entries:
            self.reach.pop(next(iter(self.reach)))
        return table


@dataclass
class AccessibleRows:
    """Per-grasp answers of `GraspAccessibility.accessible` for one part at one pose among fixed other parts, filled
    in as grasp subsets are asked for.

    Each grasp's answer depends on that grasp alone (its gripper and arm checks; the IK of a reach-table row is the
    same whichever subset asked first, since a row decided here was solved, or ruled out before any IK, by the
    same tests), so the answer for a subset is the answered rows in `accessible`'s order: arm by arm, grasps in
    the set's order.
    """

    n_grasps: int
    nq: int
    arms: tuple[Arm, ...]
    decided: np.ndarray = field(init=False)
    ok: dict = field(init=False)
    q: dict = field(init=False)
    q_approach: dict = field(init=False)
    flipped: dict = field(init=False)

    def __post_init__(self) -> None:
        n, nq = self.n_grasps, self.nq
        self.decided = np.zeros(n, bool)
        self.ok = {a: np.zeros(n, bool) for a in self.arms}
        self.q = {a: np.zeros((n, nq)) for a in self.arms}
        self.q_approach = {a: np.zeros((n, nq)) for a in self.arms}
        self.flipped = {a: np.zeros(n, bool) for a in self.arms}

    def record(self, asked: np.ndarray, acc: AccessibleGrasps, grasps: GraspSet) -> None:
        """Note the answer `acc` of `accessible` asked for the grasp rows `asked` (bool mask)."""
        row_of = {int(g): i for i, g in enumerate(grasps.ids)}
        self.decided |= asked
        for k, (gid, arm) in enumerate(zip(acc.grasp_ids.tolist(), acc.arms)):
            r = row_of[int(gid)]
            self.ok[arm][r] = True
            self.q[arm][r], self.q_approach[arm][r] = acc.q[k], acc.q_approach[k]
            self.flipped[arm][r] = bool(acc.flipped[k])

    def answer(self, part: str, X_WP: np.ndarray, offered: np.ndarray, grasps: GraspSet) -> AccessibleGrasps:
        """The accessible pairs among the offered grasp rows (all decided), as `accessible` orders them."""
        rows = [np.flatnonzero(offered & self.ok[a]) for a in self.arms]
        return AccessibleGrasps(
            part=part, X_WP=X_WP, n_input=int(offered.sum()),
            grasp_ids=np.concatenate([grasps.ids[r] for r in rows]).astype(np.int64),
            arms=[a for a, r in zip(self.arms, rows) for _ in range(len(r))],
            q=np.concatenate([self.q[a][r] for a, r in zip(self.arms, rows)]).reshape(-1, self.nq),
            q_approach=np.concatenate([self.q_approach[a][r] for a, r in zip(self.arms, rows)]).reshape(-1, self.nq),
            flipped=np.concatenate([self.flipped[a][r] for a, r in zip(self.arms, rows)]).astype(bool))


class _BoundedDict(dict):
    """A dict that forgets its oldest entries beyond `limit`."""

    def __init__(self, limit: int) -> None:
        super().__init__()
        self.limit = limit

    def __setitem__(self, key, value) -> None:
        super().__setitem__(key, value)
        while len(self) > self.limit:
            self.pop(next(iter(self)))


def world_key(world: CollisionWorld) -> str:
    """Content digest of a collision world and its robot, for cache keys (never the objects' ids)."""
    return hashlib.sha256(json.dumps(world_payload(world), sort_keys=True).encode()).hexdigest()


def digest(*arrays) -> str:
    """Short content hash of arrays / strings, for cache keys."""
    h = hashlib.sha1()
    for a in arrays:
        h.update(a.encode() if isinstance(a, str) else np.ascontiguousarray(a, dtype=np.float64).tobytes())
        h.update(b"|")
    return h.hexdigest()


def part_digest(part: PartModel) -> str:
    """Mesh, centre of mass and mass: everything about a part that placements and stability depend on."""
    return digest(part.content_hash, part.com, np.array([part.mass_kg]))


def grasps_digest(g: GraspSet) -> str:
    """Ids, poses and widths of a grasp set."""
    return digest(g.ids.astype(np.float64), g.X_PG, g.widths)

