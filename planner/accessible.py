"""Accessible grasps (paper eqs. 11–14): a part's free grasps at a pose in the cell, filtered cheapest test first.

For a part pose X_WP the free grasps become X_WG = X_WP @ X_PG (eq. 12/14). A grasp is accessible for an arm when
  1. the gripper boxes (jaws at the hand's approach opening, and at the grasp at every opening the fingers sweep
     through while closing or letting go) stay above the table plane (analytic, all grasps at once),
  2. those gripper boxes miss the other parts' exact meshes (coal, with a bounding-sphere cull),
  3. the arm reaches it (batched IK, other joints at the rest pose),
  4. the whole robot, holding the part, is collision-free there (`CollisionWorkspace.in_collision`),
  5. optionally, the pre-grasp pose backed off along −z_G by the approach distance passes 1–4 too, with the
     part left in place and the jaws open (the authors' code checked the grasp plus offset poses).
Both arms are tried; one row of the result is one (grasp, arm) pair with its IK solution.

`insertion_grasps` is phase 2 for the second part: the (grasp, arm) pairs accessible at both the retracted and
the assembled pose whose straight insertion line between them passes a sampled filter: at `insertion_steps` poses
along it (5 by default) the IK tracks (each step seeded from the last, joint jumps bounded) and the robot holding
the part is collision-free. Between the samples nothing is checked here; the insertion motion itself is planned
and checked densely later (`planner.cartesian.plan_linear_motion`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import coal
import numpy as np

from planner.collision import CollisionWorld, mesh_to_bvh
from planner.checks import check_configuration, check_pose
from planner.errors import PlannerError
from planner.grasps import GraspSet
from planner.ik import HALF_TURN_Z, BatchIK, IKOptions
from planner.robot import Arm, RobotModel


@dataclass(frozen=True)
class AccessSettings:
    """Knobs of the accessibility tests (lengths in m, angles in rad)."""

    arms: tuple[Arm, ...] = (Arm.RIGHT, Arm.LEFT)
    approach_distance_m: float = 0.06     # pre-grasp / depart offset along −z_G
    clearance_m: float = 0.0              # extra margin of the gripper-vs-table test and of the arm checks
    # BatchIK `restarts`: 0 = the first seed only; >= 1 also retries failures from the other nearest seed-library
    # poses, and from (restarts - those) random configurations when it is larger
    ik_restarts: int = 1
    insertion_steps: int = 5              # IK poses from the retracted to the assembled pose, both ends included
    max_joint_step_rad: float = 0.3       # largest joint change between insertion steps (catches branch flips)

    def __post_init__(self) -> None:
        if not self.arms or any(not isinstance(a, Arm) for a in self.arms):
            raise PlannerError(f"access arms {self.arms!r} must be a non-empty tuple of Arm values {list(Arm)}")
        for name in ("approach_distance_m", "clearance_m", "max_joint_step_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise PlannerError(f"access setting {name} = {value!r} must be finite and >= 0")
        if self.ik_restarts < 0 or self.insertion_steps < 2:
            raise PlannerError(f"ik_restarts = {self.ik_restarts} must be >= 0 and insertion_steps = "
                               f"{self.insertion_steps} >= 2 (the two ends)")


@dataclass
class AccessibleGrasps:
    """Accessible (grasp, arm) pairs of one part at one pose X_WP; `removed` counts what each test dropped."""

    part: str
    X_WP: np.ndarray
    n_input: int                       # free grasps offered
    grasp_ids: np.ndarray              # (M,) int64 grasp ids (a grasp reachable by both arms appears twice)
    arms: list[Arm]                    # (M,)
    q: np.ndarray                      # (M, nq) full configuration at the grasp
    q_approach: np.ndarray | None      # (M, nq) at the pre-grasp pose, when it was checked
    flipped: np.ndarray | None = None  # (M,) bool: the hand reached X_WG turned by pi about z_G (same contacts)
    removed: dict[str, int] = field(default_factory=dict)  # test name -> grasps (or grasp-arm pairs) removed

    def __len__(self) -> int:
        return len(self.grasp_ids)

    def ids(self, arm: Arm | None = None) -> np.ndarray:
        """Sorted unique grasp ids accessible (for one arm, or for any)."""
        mask = np.ones(len(self), bool) if arm is None else np.array([a == arm for a in self.arms], bool)
        return np.unique(self.grasp_ids[mask])

    def summary(self) -> dict:
        """JSON-ready counts: input, removed per test, accessible per arm and in total."""
        return {"input": self.n_input, "removed": dict(self.removed),
                "accessible": {**{a.value: int(len(self.ids(a))) for a in Arm}, "any": int(len(self.ids()))}}


@dataclass
class InsertionGrasps:
    """(grasp, arm) pairs that hold the second part from the retracted down to the assembled pose."""

    part: str
    grasp_ids: np.ndarray        # (M,)
    arms: list[Arm]              # (M,)
    q_path: np.ndarray           # (M, steps, nq): retracted first, assembled last
    flipped: np.ndarray          # (M,) bool, as in `AccessibleGrasps`
    n_input: int                 # (grasp, arm) pairs accessible at the assembled pose
    removed: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.grasp_ids)

    def summary(self) -> dict:
        """JSON-ready counts."""
        return {"input": self.n_input, "removed": dict(self.removed), "usable": {
            **{a.value: int(sum(x == a for x in self.arms)) for a in Arm}, "any": int(len(np.unique(self.grasp_ids))),
            "pairs": len(self)}}


# first test a (grasp, arm) row fails with no other part in the scene; UNTRIED rows are computed on demand
UNTRIED, FAILS_IK, FAILS_ARM, FAILS_APPROACH, REACHED = -1, 1, 2, 3, 4


@dataclass
class ReachTable:
    """A part's grasps at one pose X_WP with no other part in the scene: per arm and grasp row the IK solutions
    and the first failed test (`UNTRIED` until asked for).

    None of it depends on where the other parts are, so it is reused (in memory or on disk) when they move;
    `GraspAccessibility.accessible` fills the rows it needs and checks only the other parts on top.
    """

    part: str
    X_WP: np.ndarray
    approach: bool
    table_ok: np.ndarray                   # (n,) bool: the gripper boxes stay above the table (grasp + pre-grasp)
    status: dict[Arm, np.ndarray]          # (n,) int8 per arm
    q: dict[Arm, np.ndarray]               # (n, nq) at the grasp
    q_approach: dict[Arm, np.ndarray]      # (n, nq) at the pre-grasp
    flipped: dict[Arm, np.ndarray]         # (n,) bool hand turns
    dirty: bool = False                    # rows were computed since it was made or loaded

    def arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (for `np.savez`)."""
        out = {"X_WP": self.X_WP, "approach": np.array(self.approach), "table_ok": self.table_ok}
        for arm in self.status:
            for name in ("status", "q", "q_approach", "flipped"):
                out[f"{arm.value}.{name}"] = getattr(self, name)[arm]
        return out

    @classmethod
    def from_arrays(cls, part: str, arrays, arms: tuple[Arm, ...], n: int, nq: int) -> "ReachTable":
        """Inverse of `arrays`; PlannerError on missing keys or wrong shapes."""
        try:
            table = cls(part, np.array(arrays["X_WP"], float), bool(arrays["approach"]),
                        np.array(arrays["table_ok"], bool),
                        *({arm: np.array(arrays[f"{arm.value}.{name}"], dtype) for arm in arms}
                          for name, dtype in (("status", np.int8), ("q", float), ("q_approach", float),
                                              ("flipped", bool))))
        except KeyError as exc:
            raise PlannerError(f"reach table of part {part!r} lacks array {exc}") from None
        shapes = [(table.X_WP.shape, (4, 4)), (table.table_ok.shape, (n,))]
        for arm in arms:
            shapes += [(table.status[arm].shape, (n,)), (table.q[arm].shape, (n, nq)),
                       (table.q_approach[arm].shape, (n, nq)), (table.flipped[arm].shape, (n,))]
        if any(a != b for a, b in shapes) or not all(np.all(np.isfinite(v)) for v in (*table.q.values(),
                                                                                    *table.q_approach.values())):
            raise PlannerError(f"reach table of part {part!r} has wrong shapes or non-finite values")
        return table


def _box_corners(size: np.ndarray) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return 0.5 * signs * size


class GraspAccessibility:
    """Accessibility tests for one robot and collision world; reuse one instance across calls (IK seed libraries)."""

    def __init__(self, robot: RobotModel, world: CollisionWorld, q_rest: np.ndarray,
                 settings: AccessSettings = AccessSettings()):
        q_rest = check_configuration(q_rest, robot.joint_names, "q_rest")
        self.robot, self.world, self.q_rest, self.settings = robot, world, q_rest, settings
        self._ik: dict[Arm, BatchIK] = {}
        self._bvh: dict[str, tuple[coal.BVHModelOBBRSS, np.ndarray, float]] = {}
        self._ws = None

    # -- lazily built pieces (no heavy work in the constructor) ---------------------------------------------
    def ik(self, arm: Arm) -> BatchIK:
        """The batched IK solver of an arm (its seed library is built on first use)."""
        if arm not in self._ik:
            self._ik[arm] = BatchIK(self.robot, arm, IKOptions(restarts=self.settings.ik_restarts))
        return self._ik[arm]

    @property
    def workspace(self):
        if self._ws is None:
            self._ws = self.world.workspace(self.settings.clearance_m)
        return self._ws

    def _part_bvh(self, part: str):
        if part not in self._bvh:
            mesh = self.world.part_meshes[part]
            centre = np.asarray(mesh.bounding_sphere.primitive.center, float)
            self._bvh[part] = (mesh_to_bvh(mesh), centre, float(mesh.bounding_sphere.primitive.radius))
        return self._bvh[part]

    def _scene(self, others: dict[str, np.ndarray]) -> None:
        """Only `others` in the scene, nothing held, both hands' jaws fully open (no earlier query's opening)."""
        ws = self.workspace
        for name in self.world.part_names:
            if name in others:
                ws.place_part(name, others[name])
            else:
                ws.remove_part(name)
        for arm in self.robot.arm_indices:
            ws.set_opening(arm, self.robot.gripper.max_opening_m)

    # -- gripper-only tests ---------------------------------------------------------------------------------
    def _gripper_boxes(self, X_WG: np.ndarray, openings: np.ndarray):
        """World poses (N,3,4,4) and sizes (3,3) of palm + two fingers at per-grasp jaw openings."""
        boxes = self.robot.gripper.boxes(0.0)
        X_GB = np.broadcast_to(np.stack([b[1] for b in boxes]), (len(X_WG), 3, 4, 4)).copy()
        half = openings / 2.0 + self.robot.gripper.finger_thickness_m / 2.0
        X_GB[:, 1, 1, 3], X_GB[:, 2, 1, 3] = -half, half
        return X_WG[:, None] @ X_GB, np.stack([b[2] for b in boxes])

    def _above_table(self, X_WB: np.ndarray, sizes: np.ndarray) -> np.ndarray:
        """Mask (N,): every box corner above the table plane plus clearance (a box's lowest point is a corner)."""
        corners = np.stack([_box_corners(s) for s in sizes])                     # (3, 8, 3)
        z = np.einsum("nbj,bkj->nbk", X_WB[:, :, 2, :3], corners) + X_WB[:, :, 2, 3][..., None]
        return z.reshape(len(X_WB), -1).min(axis=1) >= self.world.table.height_m + self.settings.clearance_m

    def _miss_parts(self, X_WB: np.ndarray, sizes: np.ndarray, others: dict[str, np.ndarray]) -> np.ndarray:
        """Mask (N,): no gripper box touches any other part's exact mesh (coal), after a bounding-sphere cull."""
        free = np.ones(len(X_WB), bool)
        shapes = [coal.Box(*s) for s in sizes]  # held in a local: coal functors keep raw pointers
        radii = 0.5 * np.linalg.norm(sizes, axis=1)
        req, res = coal.CollisionRequest(), coal.CollisionResult()
        for name, X_WO in others.items():
            bvh, centre, radius = self._part_bvh(name)
            c_W = X_WO[:3, :3] @ centre + X_WO[:3, 3]
            near = np.linalg.norm(X_WB[:, :, :3, 3] - c_W, axis=2) < radii + radius   # (N, 3)
            T_O = coal.Transform3s(X_WO[:3, :3], X_WO[:3, 3])
            fns = [coal.ComputeCollision(s, bvh) for s in shapes]
            for i in np.flatnonzero(free & near.any(axis=1)):
                for b in np.flatnonzero(near[i]):
                    res.clear()
                    if fns[b](coal.Transform3s(X_WB[i, b, :3, :3], X_WB[i, b, :3, 3]), T_O, req, res):
                        free[i] = False
                        break
        return free

    # -- the full filter ------------------------------------------------------------------------------------
    def reach_table(self, part: str, X_WP: np.ndarray, grasps: GraspSet, approach: bool = True) -> ReachTable:
        """An empty reach table of `part` at X_WP (only the cheap gripper-above-table test done)."""
        X_WP = check_pose(X_WP, f"pose of part {part!r}")
        n, nq = len(grasps), self.robot.nq
        X_WG, X_WG_app, opening = self._grasp_poses(X_WP, grasps)
        table_ok = np.ones(n, bool)
        for X, openings in self._gripper_checks(X_WG, X_WG_app, np.asarray(grasps.widths, float), opening, approach):
            for o in openings:
                boxes_W, sizes = self._gripper_boxes(X, o)
                table_ok &= self._above_table(boxes_W, sizes)
        arms = self.settings.arms
        return ReachTable(part, X_WP, approach, table_ok, {a: np.full(n, UNTRIED, np.int8) for a in arms},
                          {a: np.zeros((n, nq)) for a in arms}, {a: np.zeros((n, nq)) for a in arms},
                          {a: np.zeros(n, bool) for a in arms})

    def _grasp_poses(self, X_WP: np.ndarray, grasps: GraspSet):
        """Grasp poses X_WG (N,4,4), pre-grasp poses backed off along −z_G, and the approach jaw openings (N,)."""
        gripper = self.robot.gripper
        X_WG = X_WP @ grasps.X_PG
        opening = gripper.approach_opening_m(np.asarray(grasps.widths, float))
        back = np.eye(4)
        back[2, 3] = -self.settings.approach_distance_m
        return X_WG, X_WG @ back, opening

    def _gripper_checks(self, X_WG: np.ndarray, X_WG_app: np.ndarray, widths: np.ndarray, opening: np.ndarray,
                        approach: bool) -> list[tuple[np.ndarray, np.ndarray]]:
        """(hand poses, jaw openings (K, N)) to test: at the grasp the fingers sweep from the opening down to the
        part (and back when letting go), boxes a finger thickness apart cover that; on the approach line the hand
        is open."""
        steps = self.robot.gripper.closing_openings_m(widths, opening)
        return [(X_WG, steps)] + ([(X_WG_app, opening[None])] if approach else [])

    # -- the full filter ------------------------------------------------------------------------------------
    def accessible(self, part: str, X_WP: np.ndarray, grasps: GraspSet, others: dict[str, np.ndarray],
                   approach: bool = True, within: AccessibleGrasps | None = None, reach: ReachTable | None = None,
                   only_ids: np.ndarray | None = None) -> AccessibleGrasps:
        """(grasp, arm) pairs usable on `part` at X_WP with `others` (name -> X_WO) in the scene.

        `within` restricts the IK to the pairs accessible in another set (seeded by their solutions), e.g. the
        retracted pose tested only for the pairs that work at the assembled pose. `reach` is this part's
        `ReachTable` at X_WP for `grasps` (made by `reach_table`, maybe filled by earlier calls): the rows needed
        are filled in, so a caller that keeps it answers again for other `others` without IK. `only_ids` offers
        just those grasp ids (the answer is that of the subset of `grasps`).
        """
        unknown = [p for p in (part, *others) if p not in self.world.part_names]
        if unknown:
            raise PlannerError(f"unknown part(s) {unknown}; parts in the collision world: {self.world.part_names}")
        X_WP = check_pose(X_WP, f"pose of part {part!r}")
        others = {k: check_pose(v, f"pose of part {k!r}") for k, v in others.items()}
        if reach is None:
            reach = self.reach_table(part, X_WP, grasps, approach)
        elif within is not None:
            raise PlannerError("a reach table holds unseeded IK answers: pass either `reach` or `within`")
        elif (reach.part != part or reach.approach != approach or len(reach.table_ok) != len(grasps)
              or not np.array_equal(reach.X_WP, X_WP)):
            raise PlannerError(f"reach table of part {reach.part!r} at another pose, grasp set or approach "
                               f"setting than the query for part {part!r}")
        offered = np.ones(len(grasps), bool) if only_ids is None else np.isin(grasps.ids, only_ids)
        n = int(offered.sum())
        X_WG, X_WG_app, opening = self._grasp_poses(X_WP, grasps)
        widths = np.asarray(grasps.widths, float)
        poses = self._gripper_checks(X_WG, X_WG_app, widths, opening, approach)
        removed: dict[str, int] = {}
        keep = offered & reach.table_ok
        removed["gripper_table"] = int(n - keep.sum())
        before = int(keep.sum())
        for X, openings in poses:
            for o in openings:
                boxes_W, sizes = self._gripper_boxes(X[keep], o[keep])
                keep[np.flatnonzero(keep)] = self._miss_parts(boxes_W, sizes, others)
        removed["gripper_parts"] = int(before - keep.sum())
        idx = np.flatnonzero(keep)
        # the part and its neighbours stay put for every grasp: check their contacts once, then skip them
        self._scene({**others, part: X_WP})
        clash = self.workspace.contacts_ok()
        if clash.colliding:
            idx = idx[:0]
        removed["part_in_collision"] = int(len(np.flatnonzero(keep)) - len(idx))
        self.workspace.ignore_task_contacts(True)
        try:
            rows = self._arms_filter(part, X_WP, X_WG, X_WG_app if approach else None, idx, within, grasps,
                                     widths, opening, others, removed, reach)
        finally:
            self.workspace.ignore_task_contacts(False)
        self._scene({})
        nq = self.robot.nq
        return AccessibleGrasps(
            part=part, X_WP=X_WP, n_input=n,
            grasp_ids=grasps.ids[np.concatenate([r[0] for r in rows])].astype(np.int64),
            arms=[a for arm, r in zip(self.settings.arms, rows) for a in [arm] * len(r[0])],
            q=np.concatenate([r[1] for r in rows]).reshape(-1, nq),
            q_approach=np.concatenate([r[2] for r in rows]).reshape(-1, nq) if approach else None,
            flipped=np.concatenate([r[3] for r in rows]).astype(bool), removed=removed)

    def _arms_filter(self, part, X_WP, X_WG, X_WG_app, idx, within, grasps, widths, opening, others,
                     removed, reach: ReachTable) -> list[tuple]:
        """`_arm_filter` for every arm on grasp rows `idx`, restricted to the pairs of `within` when given."""
        rows, allowed = [], set(idx.tolist())
        row_of = {int(g): i for i, g in enumerate(grasps.ids)}
        for arm in self.settings.arms:
            arm_idx, seed = idx, None
            if within is not None:  # only the pairs accessible there, seeded by their solutions
                mine = [i for i, a in enumerate(within.arms) if a == arm]
                pairs = [(row_of[int(within.grasp_ids[i])], i) for i in mine
                         if row_of[int(within.grasp_ids[i])] in allowed]
                arm_idx = np.array([r for r, _ in pairs], dtype=np.int64)
                seed = within.q[[i for _, i in pairs]] if pairs else None
            rows.append(self._arm_filter(arm, part, X_WP, X_WG, X_WG_app, arm_idx, seed, widths, opening, others,
                                         removed, reach))
        return rows

    def _reach_rows(self, arm: Arm, reach: ReachTable, part: str, X_WP, X_WG, X_WG_app, rows: np.ndarray, seed,
                    widths, opening) -> None:
        """Fill `rows` of the reach table for one arm: IK, the robot holding the part (no other part in the
        scene), and the pre-grasp (IK keeping the hand turn, open hand, the part resting at X_WP)."""
        gripper, ws = self.robot.gripper, self.workspace
        status = reach.status[arm]
        ik = self.ik(arm)
        res = ik.solve(X_WG[rows], q_seed=seed, q_base=self.q_rest)
        reach.q[arm][rows], reach.flipped[arm][rows] = res.q, res.flipped
        status[rows] = FAILS_IK
        self._scene({})
        X_GP = np.linalg.inv(X_WG[rows]) @ X_WP
        ok = res.success.copy()
        for j in np.flatnonzero(ok):
            # a half-turned hand holds the part turned too (the IK accepts either: symmetric fingers)
            ws.attach_part(part, arm, HALF_TURN_Z @ X_GP[j] if res.flipped[j] else X_GP[j])
            ws.set_opening(arm, min(widths[rows[j]], gripper.max_opening_m))
            ok[j] = not ws.in_collision(res.q[j])
        status[rows[res.success & ~ok]] = FAILS_ARM
        sel = np.flatnonzero(ok)
        if X_WG_app is not None and sel.size:
            ra = ik.solve(X_WG_app[rows[sel]], q_seed=res.q[sel], q_base=self.q_rest)
            self._scene({part: X_WP})   # released: the part stays, the open hand backs off
            reach.q_approach[arm][rows[sel]] = ra.q
            for k, j in enumerate(sel):
                ws.set_opening(arm, opening[rows[j]])
                # the pre-grasp must keep the grasp's hand turn, or the approach line would spin the wrist
                same_turn = bool(ra.flipped[k]) == bool(res.flipped[j])
                ok[j] = bool(ra.success[k]) and same_turn and not ws.in_collision(ra.q[k])
            status[rows[sel[~ok[sel]]]] = FAILS_APPROACH
        status[rows[ok]] = REACHED
        reach.dirty = True

    def _arm_filter(self, arm: Arm, part: str, X_WP, X_WG, X_WG_app, idx: np.ndarray, seed, widths, opening,
                    others, removed: dict[str, int], reach: ReachTable):
        """IK, arm collision (holding the part) and the approach pose for one arm on grasp rows `idx`: the reach
        table answers for the robot alone, then only the other parts are checked."""
        nq, gripper, ws = self.robot.nq, self.robot.gripper, self.workspace
        empty = (np.zeros(0, np.int64), np.zeros((0, nq)), np.zeros((0, nq)), np.zeros(0, bool))
        tag = arm.value
        removed[f"{tag}_ik"] = removed[f"{tag}_arm_collision"] = 0
        if X_WG_app is not None:
            removed[f"{tag}_approach"] = 0
        if len(idx) == 0:
            return empty
        status = reach.status[arm]
        todo = status[idx] == UNTRIED
        if todo.any():
            self._reach_rows(arm, reach, part, X_WP, X_WG, X_WG_app, idx[todo],
                             None if seed is None else np.asarray(seed)[todo], widths, opening)
        st = status[idx]
        removed[f"{tag}_ik"] = int((st == FAILS_IK).sum())
        q, q_app, flipped = reach.q[arm], reach.q_approach[arm], reach.flipped[arm]
        ok = st >= FAILS_APPROACH       # the robot alone is free at the grasp
        if others and ok.any():
            self._scene(others)
            X_GP = np.linalg.inv(X_WG[idx]) @ X_WP
            for j in np.flatnonzero(ok):
                r = idx[j]
                ws.attach_part(part, arm, HALF_TURN_Z @ X_GP[j] if flipped[r] else X_GP[j])
                ws.set_opening(arm, min(widths[r], gripper.max_opening_m))
                ok[j] = not ws.in_collision(q[r])
        removed[f"{tag}_arm_collision"] = int((st >= FAILS_ARM).sum() - ok.sum())
        if X_WG_app is not None:
            n_sel = int(ok.sum())
            ok &= st == REACHED
            if others and ok.any():
                self._scene({**others, part: X_WP})
                for j in np.flatnonzero(ok):
                    ws.set_opening(arm, opening[idx[j]])
                    ok[j] = not ws.in_collision(q_app[idx[j]])
            removed[f"{tag}_approach"] = int(n_sel - ok.sum())
        sel = idx[ok]
        return sel, q[sel], q_app[sel] if X_WG_app is not None else np.zeros((len(sel), nq)), flipped[sel]

    def insertion_grasps(self, part: str, grasps: GraspSet, assembled: AccessibleGrasps,
                         retracted: AccessibleGrasps, others: dict[str, np.ndarray]) -> InsertionGrasps:
        """Pairs accessible at both poses whose insertion line (retracted → assembled) passes the sampled filter.

        Only the `insertion_steps` sampled poses are checked (IK tracking, robot collisions holding the part); the
        dense check of the whole line comes when the insertion is planned.
        """
        s, nq = self.settings, self.robot.nq
        at_asm = {(int(g), a) for g, a in zip(assembled.grasp_ids, assembled.arms)}
        both = [i for i, key in enumerate(zip(retracted.grasp_ids.tolist(), retracted.arms)) if key in at_asm]
        removed = {"not_at_retracted": int(len(assembled) - len(both))}
        row_of = {int(g): i for i, g in enumerate(grasps.ids)}
        fractions = np.linspace(0.0, 1.0, s.insertion_steps)
        d = assembled.X_WP[:3, 3] - retracted.X_WP[:3, 3]
        ids_out, arms_out, paths_out, flips_out = [], [], [], []
        lost_ik = lost_collision = 0
        ws = self.workspace
        for arm in s.arms:
            rows = [i for i in both if retracted.arms[i] == arm]
            if not rows:
                continue
            gids = retracted.grasp_ids[rows]
            X_PG = grasps.X_PG[[row_of[int(g)] for g in gids]]
            path = np.zeros((len(rows), s.insertion_steps, nq))
            path[:, 0] = retracted.q[rows]
            ok = np.ones(len(rows), bool)
            flip = retracted.flipped[rows]
            for k in range(1, s.insertion_steps):
                X_WP = retracted.X_WP.copy()
                X_WP[:3, 3] += fractions[k] * d
                res = self.ik(arm).solve(X_WP @ X_PG, q_seed=path[:, k - 1], q_base=self.q_rest)
                step = np.abs(self.robot.arm_q(arm, res.q) - self.robot.arm_q(arm, path[:, k - 1])).max(axis=1)
                tracked = res.success & (step <= s.max_joint_step_rad) & (res.flipped == flip)
                lost_ik += int((ok & ~tracked).sum())
                ok &= tracked
                path[:, k] = res.q
            self._scene(others)
            widths = grasps.widths[[row_of[int(g)] for g in gids]]
            # the part's own sweep along the insertion line was checked by the assembly level (V): robot only
            ws.ignore_task_contacts(True)
            try:
                for j in np.flatnonzero(ok):
                    X_GP = np.linalg.inv(X_PG[j])
                    ws.attach_part(part, arm, HALF_TURN_Z @ X_GP if flip[j] else X_GP)
                    ws.set_opening(arm, min(widths[j], self.robot.gripper.max_opening_m))
                    if any(ws.in_collision(q) for q in path[j, 1:]):
                        ok[j] = False
                        lost_collision += 1
            finally:
                ws.ignore_task_contacts(False)
            ids_out.append(gids[ok])
            arms_out += [arm] * int(ok.sum())
            paths_out.append(path[ok])
            flips_out.append(flip[ok])
        self._scene({})
        removed["insertion_ik"], removed["insertion_collision"] = lost_ik, lost_collision
        return InsertionGrasps(
            part=part, grasp_ids=np.concatenate(ids_out).astype(np.int64) if ids_out else np.zeros(0, np.int64),
            arms=arms_out, q_path=np.concatenate(paths_out) if paths_out else np.zeros((0, s.insertion_steps, nq)),
            flipped=np.concatenate(flips_out).astype(bool) if flips_out else np.zeros(0, bool),
            n_input=len(assembled), removed=removed)
