"""The motions along one regrasp-graph path: pick, carry, place or insert, regrasp, return to rest.

`PathRealizer.realize` turns a path of (layer, hold id) nodes of one part and one arm into motion segments, planned
in a shared `CollisionWorkspace`; a motion that fails raises `MotionFailed` naming the graph edge or node to remove
before the search tries again. A hold id encodes a grasp and the hand's turn: `hold_of(grasp_id, turned)` =
2·grasp id + turned, where turned means the hand holds the grasp rotated by pi about its approach axis z_G (the
fingers swapped); `grasp_of` and `is_turned` decode it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
from typing import Callable

import numpy as np

from planner.cartesian import plan_linear_motion
from planner.collision import CollisionWorkspace
from planner.errors import PlannerError
from planner.grasps import GraspSet
from planner.ik import HALF_TURN_Z, IKOptions, solve_ik
from planner.motion import MotionOptions, MotionResult, plan_joint_motion
from planner.plan import MotionSegment, PartPlan, SegmentKind
from planner.plan_timing import first_collision, robot_limits, time_motion
from planner.problem import PlannerOptions
from planner.regrasp import SINK, SOURCE, ArmView, EdgeKind, LayerKind, RegraspGraph, RemoveEdge, RemoveNode
from planner.robot import Arm, RobotModel
from planner.trajectory import TimingError

log = logging.getLogger(__name__)

FINE_IK = IKOptions(position_tol_m=1e-8, rotation_tol_rad=1e-8, max_iterations=30, restarts=0, symmetric_hand=False)


def hold_of(grasp_id: int | np.ndarray, turned: bool | np.ndarray) -> np.ndarray:
    """Hold id(s) 2·grasp id + turned (int or int64 array) of grasp id(s) held with (or without) the hand turned."""
    return np.asarray(grasp_id, dtype=np.int64) * 2 + np.asarray(turned, dtype=bool)


def grasp_of(hold: int | np.ndarray) -> np.ndarray:
    """The grasp id(s) of hold id(s)."""
    return np.asarray(hold, dtype=np.int64) // 2


def is_turned(hold: int | np.ndarray) -> np.ndarray:
    """Whether hold id(s) hold the grasp turned by pi about z_G."""
    return np.asarray(hold, dtype=np.int64) % 2 == 1


def grasp_row(grasps: GraspSet, hold: int) -> int:
    """Row of a hold's grasp in the grasp set."""
    return int(np.flatnonzero(grasps.ids == grasp_of(hold))[0])


class MotionFailed(Exception):
    """A motion along the current graph path failed; `remove` says which edge or node to drop."""

    def __init__(self, remove: RemoveEdge | RemoveNode, reason: str):
        super().__init__(reason)
        self.remove, self.reason = remove, reason


class PathRealizer:
    """Plans the motions of graph paths in one workspace; `motion_options()` gives the joint planner's options
    (e.g. capped by the time left) and `record(result)` sees every motion result (e.g. for statistics)."""

    def __init__(self, robot: RobotModel, ws: CollisionWorkspace, options: PlannerOptions,
                 motion_options: Callable[[], MotionOptions], record: Callable[[MotionResult], MotionResult],
                 roadmap_of: Callable[[Arm], object] | None = None, kinematics: dict | None = None,
                 scene_answers: dict | None = None):
        self.robot, self.ws, self.o = robot, ws, options
        self.motion_options, self.record = motion_options, record
        self.roadmap_of = roadmap_of          # an arm's planner.roadmap.Roadmap (or None)
        self.kinematics = kinematics          # IK answers kept between calls (line tracking, polished grasps)
        self.scene_answers = scene_answers    # timed-sample checks and motions found by scene, this world only
        self._openings: dict[Arm, float] = {}    # every arm's jaw opening as `scene` set it
        self._max_gap_rad = None
        if options.timing is not None:
            # checking every sample at the control rate guarantees this joint gap at the velocity cap
            limits = robot_limits(robot, options.timing)
            self._max_gap_rad = float(np.max(limits.velocity)) / options.timing.control_rate_hz

    # -- one motion --------------------------------------------------------------------------------------------
    def scene(self, others: dict[str, np.ndarray], part: str, arm: Arm, jaws: dict[Arm, float], opening: float,
              X_WP: np.ndarray | None = None, held: tuple[Arm, np.ndarray] | None = None,
              touching: bool = True) -> None:
        """Place the other parts, the part (resting at X_WP or held), and set every arm's jaws explicitly: `arm`'s
        to `opening`, the idle arms' to `jaws` (what they were left at), so no earlier query's opening leaks.
        `touching`: whether a held part may touch the table and the other part (lift, set down, insert)."""
        self.ws.set_touching(touching)
        for name, X in others.items():
            self.ws.place_part(name, X)
        if held is not None:
            self.ws.attach_part(part, held[0], held[1])
        elif X_WP is not None:
            self.ws.place_part(part, X_WP)
        for a in Arm:
            if a in self.robot.arm_indices:
                self._openings[a] = float(opening if a == arm else jaws[a])
                self.ws.set_opening(a, self._openings[a])

    def joint(self, arm: Arm, q_from, q_to, fail_remove: RemoveEdge | RemoveNode, what: str) -> np.ndarray:
        """A joint-space motion of the arm, else MotionFailed(fail_remove)."""
        options = self.motion_options()
        settings = {k: v for k, v in dataclasses.asdict(options).items() if k != "time_limit_s"}
        key = self._scene_key("joint", arm, q_from, q_to, repr(sorted(settings.items())))
        path = self._motions_found(key)
        if path is not None:
            return path
        # built (or loaded) only when the straight segment is blocked
        roadmap = (lambda: self.roadmap_of(arm)) if self.roadmap_of is not None else None
        res = self.record(plan_joint_motion(self.ws, arm, q_from, q_to, options, roadmap))
        if not res.ok:
            raise MotionFailed(fail_remove, f"{what}: {res.status.value} {res.reason}".strip())
        return self._motion_found(key, res.path)

    def linear(self, arm: Arm, q_from, displacement, fail_remove: RemoveEdge | RemoveNode, what: str) -> np.ndarray:
        """A straight TCP motion by `displacement` (m, W), else MotionFailed(fail_remove)."""
        key = self._scene_key("linear", arm, q_from, displacement, repr(self.o.linear))
        path = self._motions_found(key)
        if path is not None:
            return path
        res = self.record(plan_linear_motion(self.robot, self.ws, arm, q_from, np.asarray(displacement, float),
                                             self.o.linear, self.kinematics))
        if not res.ok:
            raise MotionFailed(fail_remove, f"{what}: {res.status.value} {res.reason}".strip())
        return self._motion_found(key, res.path)

    # motions found are kept (per world, by scene) and reused: the same query in the same scene gives the same
    # path (each query seeds its own planner); failures are not kept (a time-limited search may do better later)
    def _motions_found(self, key: str | None) -> np.ndarray | None:
        path = None if key is None or self.scene_answers is None else self.scene_answers.get(key)
        return None if path is None else path.copy()

    def _motion_found(self, key: str | None, path: np.ndarray) -> np.ndarray:
        if key is not None and self.scene_answers is not None:
            self.scene_answers[key] = np.array(path, dtype=float)
        return path

    def _scene_key(self, *items) -> str | None:
        """Digest of `items` (strings, arms, arrays) and the scene as set up: where each part is (resting or held,
        and by which hand), every jaw opening, task contacts and the clearance; None without a memo."""
        if self.scene_answers is None:
            return None
        h = hashlib.sha1()
        for item in items:
            if isinstance(item, Arm):
                item = item.value
            h.update(item.encode() if isinstance(item, str) else
                     np.ascontiguousarray(item, dtype=np.float64).tobytes())
            h.update(b"|")
        for name, state in sorted(self.ws.part_state.items()):
            h.update(repr((name, None if state is None else (None if state[0] is None else state[0].value))).encode())
            if state is not None:
                h.update(np.ascontiguousarray(state[1], dtype=np.float64).tobytes())
        h.update(repr((sorted((a.value, v) for a, v in self._openings.items()), self.ws.touching,
                       self.ws.clearance_m)).encode())
        return h.hexdigest()

    def add(self, segments: list[MotionSegment], seg: MotionSegment, fail_remove: RemoveEdge | RemoveNode,
            what: str) -> None:
        """Append a segment after timing it and checking its timed samples (no clearance) in the scene as set up,
        else MotionFailed(fail_remove): the executed trajectory, not only the polyline, must be collision-free."""
        if np.ptp(np.asarray(seg.path), axis=0).max() <= 1e-9 and seg.gripper_after is None:
            return        # nothing moves (e.g. a transit to where the arm already is): no motion to execute
        caps = self.o.timing
        if caps is not None:
            try:
                traj = time_motion(seg, self.robot, caps, name=what)
            except TimingError as exc:
                raise MotionFailed(fail_remove, f"{what}: cannot be timed: {exc}") from None
            self.ws.set_touching(seg.kind.touching)
            key = self._scene_key("timed check", seg.arm, traj.q, seg.path[0], repr(self._max_gap_rad))
            if key is not None and key in self.scene_answers:
                hit = self.scene_answers[key]
            else:
                clearance = self.ws.clearance_m
                if clearance:
                    self.ws.set_clearance(0.0)
                try:
                    hit = first_collision(self.ws, seg, traj, self.robot, self._max_gap_rad)
                finally:
                    if clearance:
                        self.ws.set_clearance(clearance)
                if key is not None:
                    self.scene_answers[key] = hit
            if hit is not None:
                raise MotionFailed(fail_remove, f"{what}: the timed trajectory collides at t = {hit[0]:.2f} s "
                                                f"({hit[1]})")
        segments.append(seg)

    def refine(self, arm: Arm, q: np.ndarray, X_WG: np.ndarray) -> np.ndarray:
        """Polish a grasp configuration so the part ends exactly where planned (1e-8 m)."""
        key = ("refine", arm.value, np.asarray(q, float).tobytes(), np.asarray(X_WG, float).tobytes())
        r = self.kinematics.get(key) if self.kinematics is not None else None
        if r is None:
            r = solve_ik(self.robot, arm, X_WG, q_seed=q, options=FINE_IK)
            if self.kinematics is not None:
                self.kinematics[key] = r
        if not r.success[0]:
            log.warning("grasp configuration not polished (residual %.2e m, %.2e rad): kept the IK answer",
                        r.position_error[0], r.rotation_error[0])
            return q
        return r.q[0].copy()

    @staticmethod
    def X_PG(grasps: GraspSet, hold: int) -> np.ndarray:
        """The TCP in the part frame for a hold (the grasp pose, turned by pi about z_G when the hold is)."""
        X = grasps.X_PG[grasp_row(grasps, hold)]
        return X @ HALF_TURN_Z if is_turned(hold) else X

    # -- one path ----------------------------------------------------------------------------------------------
    def realize(self, part: str, grasps: GraspSet, arm: Arm, graph: RegraspGraph | ArmView, path, others, q0,
                insertion: bool, jaws: dict[Arm, float], held_start: tuple[np.ndarray, int] | None = None,
                q_home: np.ndarray | None = None, home: bool = True):
        """Plan every motion along a graph path; raises MotionFailed naming what to remove.

        `jaws` is every arm's jaw opening (m) when the path starts. Returns (segments, PartPlan, final X_WP).
        A stretch of a two-arm path (`planner.handover_motion`) may start with the part already in the hand
        (`held_start` = (X_GP, hold id) at path[0], from q0), end holding it after a CARRY edge (`home=False`)
        and go back to `q_home` instead of q0.
        """
        walk = _Walk(self, part, grasps, arm, graph, others, q0, graph.layers[path[0][0]].X_WP, insertion, jaws,
                     held_start)
        # dispatch on the kind of each edge of the path, not on what the hand happens to hold
        prev, rest = (SOURCE, path) if held_start is None else (path[0], path[1:])
        for node in rest:
            kind = graph.edge_kind(prev, node)
            edge = RemoveEdge(prev, node)
            if kind in (EdgeKind.PICK, EdgeKind.REGRASP):
                walk.pick(node, edge)
            elif kind in (EdgeKind.TRANSFER, EdgeKind.CARRY):
                if walk.held is None:      # the part rests at prev's layer (placed there by the last transfer)
                    walk.pick(prev, edge)
                (walk.carry_and_place if kind is EdgeKind.TRANSFER else walk.carry_to)(node, edge)
            elif kind is not EdgeKind.RELEASE:
                raise PlannerError(f"regrasp graph edge {prev} -> {node} has an unknown kind {kind!r}")
            prev = node
        if not home:
            if walk.held is None:
                raise PlannerError(f"path {path} was to end holding {part}, but the hand let go of it")
            return walk.segments, walk.part_plan(), walk.X_part
        if walk.held is not None:
            raise PlannerError(f"path {path} ends with {part} still in the hand")
        walk.back_to_rest(RemoveEdge(prev, SINK), q0 if q_home is None else q_home)
        return walk.segments, walk.part_plan(), walk.X_part


class _Walk:
    """The state of one arm moving one part along a graph path: where the arm and the part are, what the hand
    holds, the jaws' last opening, and the segments, holds and placements so far."""

    def __init__(self, r: PathRealizer, part: str, grasps: GraspSet, arm: Arm, graph: RegraspGraph | ArmView,
                 others: dict[str, np.ndarray], q0: np.ndarray, X_WP: np.ndarray, insertion: bool,
                 jaws: dict[Arm, float], held: tuple[np.ndarray, int] | None):
        self.r, self.part, self.grasps, self.arm, self.graph = r, part, grasps, arm, graph
        self.others, self.insertion, self.jaws = others, insertion, jaws
        self.q = q0.copy()
        self.X_part = X_WP                  # where the part rests (W), from the first layer's pose
        self.held = held                    # (X_GP, hold id) while the hand holds the part
        self.last_open = jaws[arm]          # m: the jaws' opening after the last gripper action
        self.segments: list[MotionSegment] = []
        self.holds_used: list[int] = []
        self.placements: list[str] = []

    def width(self, hold: int) -> float:
        """The grasp's width (m)."""
        return float(self.grasps.widths[grasp_row(self.grasps, hold)])

    def opening(self, hold: int) -> float:
        """The jaws open as the hand does (grasp width + margin, or the full stroke) to approach and to let go."""
        return self.r.robot.gripper.approach_opening_m(self.width(hold))

    def scene(self, opening: float, **kw) -> None:
        self.r.scene(self.others, self.part, self.arm, self.jaws, opening, **kw)

    def pick(self, node: tuple, came_by: RemoveEdge) -> None:
        """Transit to the pre-grasp, approach, close, lift: the part rests at X_part in `node`'s layer."""
        r, robot, o, arm, part = self.r, self.r.robot, self.r.o, self.arm, self.part
        layer_key, hold = node
        drop = RemoveNode(node)
        layer = self.graph.layers[layer_key]
        X_WG = self.X_part @ r.X_PG(self.grasps, hold)
        q_grasp = r.refine(arm, layer.q[layer.row(hold)], X_WG)
        self.scene(self.opening(hold), X_WP=self.X_part)
        z = robot.fk_tcp(arm, q_grasp)[:3, 2]
        back = r.linear(arm, q_grasp, -o.approach_distance_m * z, drop, "approach")
        r.add(self.segments, MotionSegment(arm, SegmentKind.TRANSIT, r.joint(arm, self.q, back[-1], came_by,
                                           "transit to pre-grasp"), part, False, opening_m=self.opening(hold),
                                           label=f"to pre-grasp of {part} at {layer_key}"),
              came_by, "transit to pre-grasp")
        X_GP = np.linalg.inv(robot.fk_tcp(arm, q_grasp)) @ self.X_part
        r.add(self.segments, MotionSegment(arm, SegmentKind.APPROACH, back[::-1], part, False, X_GP,
                                           self.opening(hold), gripper_after="close",
                                           label=f"grasp {part} ({grasp_of(hold)}) at {layer_key}"),
              drop, "approach")
        self.scene(self.width(hold), held=(arm, X_GP))
        lift = r.linear(arm, q_grasp, [0, 0, o.lift_distance_m], drop, "lift")
        r.add(self.segments, MotionSegment(arm, SegmentKind.LIFT, lift, part, True, X_GP, self.width(hold),
                                           label=f"lift {part}"), drop, "lift")
        self.q, self.held = lift[-1], (X_GP, hold)
        self.holds_used.append(hold)
        self.placements.append(layer_key)

    def carry_and_place(self, node: tuple, came_by: RemoveEdge) -> None:
        """Carry the held part, descend (or insert) into `node`'s layer, open, retract."""
        r, robot, o, arm, part = self.r, self.r.robot, self.r.o, self.arm, self.part
        layer_key, hold = node
        drop = RemoveNode(node)
        layer = self.graph.layers[layer_key]
        X_GP, _ = self.held
        row = layer.row(hold)
        self.scene(self.width(hold), held=(arm, X_GP))
        if self.insertion and layer.kind is LayerKind.GOAL:
            q_ret = r.refine(arm, layer.extra["q_retracted"][row], layer.extra["X_WP_retracted"] @ np.linalg.inv(X_GP))
            down = r.linear(arm, q_ret, -o.retract_distance_m * np.array([0, 0, 1.0]), drop, "insert")
            r.ws.set_touching(False)      # the carry keeps the full clearance to the table and the base
            carry = r.joint(arm, self.q, q_ret, came_by, "carry to the retracted pose")
            place_kind, descend = SegmentKind.INSERT, down
        else:
            q_place = r.refine(arm, layer.q[row], layer.X_WP @ np.linalg.inv(X_GP))
            up = r.linear(arm, q_place, [0, 0, o.lift_distance_m], drop, "descend")
            r.ws.set_touching(False)
            carry = r.joint(arm, self.q, up[-1], came_by, "carry")
            place_kind, descend = SegmentKind.DESCEND, up[::-1]
        r.add(self.segments, MotionSegment(arm, SegmentKind.CARRY, carry, part, True, X_GP, self.width(hold),
                                           label=f"carry {part} to {layer_key}"), came_by, "carry")
        r.add(self.segments, MotionSegment(arm, place_kind, descend, part, True, X_GP, self.width(hold),
                                           gripper_after="open", label=f"{place_kind.value} {part} at {layer_key}"),
              drop, place_kind.value)
        q_release = descend[-1]
        self.X_part = robot.fk_tcp(arm, q_release) @ X_GP
        self.scene(self.opening(hold), X_WP=self.X_part)
        z = robot.fk_tcp(arm, q_release)[:3, 2]
        retract = r.linear(arm, q_release, -o.approach_distance_m * z, drop, "retract")
        r.add(self.segments, MotionSegment(arm, SegmentKind.RETRACT, retract, part, False, None, self.opening(hold),
                                           label=f"retract from {part}"), drop, "retract")
        self.q, self.held, self.last_open = retract[-1], None, self.opening(hold)
        self.placements.append(layer_key)

    def carry_to(self, node: tuple, came_by: RemoveEdge) -> None:
        """Carry the held part to `node`'s layer (a hand-over pose) and hold it there."""
        r, arm, part = self.r, self.arm, self.part
        layer_key, hold = node
        layer = self.graph.layers[layer_key]
        X_GP, _ = self.held
        q_to = r.refine(arm, layer.q[layer.row(hold)], layer.X_WP @ np.linalg.inv(X_GP))
        self.scene(self.width(hold), held=(arm, X_GP), touching=False)
        carry = r.joint(arm, self.q, q_to, came_by, f"carry to {layer_key}")
        r.add(self.segments, MotionSegment(arm, SegmentKind.CARRY, carry, part, True, X_GP, self.width(hold),
                                           label=f"carry {part} to {layer_key}"), came_by, "carry")
        self.q = carry[-1]
        self.placements.append(layer_key)

    def back_to_rest(self, edge: RemoveEdge, q_rest: np.ndarray) -> None:
        """The empty hand goes back to `q_rest`."""
        r, arm = self.r, self.arm
        self.scene(self.last_open, X_WP=self.X_part)
        back = r.joint(arm, self.q, q_rest, edge, "return to rest")
        r.add(self.segments, MotionSegment(arm, SegmentKind.TRANSIT, back, None, False, opening_m=self.last_open,
                                           label="back to rest"), edge, "return to rest")

    def part_plan(self) -> PartPlan:
        """The grasps used and the placements visited, in order."""
        return PartPlan(self.part, self.arm, [int(grasp_of(h)) for h in self.holds_used], self.placements)
