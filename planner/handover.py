"""Hand-over poses: where one hand can pass a part to the other in the air, and with which pairs of grasps.

A hand-over pose is a part pose X_WP in the shared workspace in front of the robot (above the table, clear of the
torso), sampled over a few positions and the 24 axis-aligned orientations of the part. At each pose the
accessible grasps of both arms come from the accessibility filter (IK, the robot holding the part collision-free,
the pre-grasp backed off along −z_G with the part in place). A pair (right hold, left hold) is kept when, with the
other arm where the pair puts it, all three states of a hand-over are collision-free:
  1. both hands at their grasps around the part, jaws open (the part itself, each gripper, both arms);
  2. the right hand backed off at its pre-grasp while the left holds the part (closed to the grasp width);
  3. the left hand backed off at its pre-grasp while the right holds the part.
So a pair works in both directions: the taker approaches from its pre-grasp (2 or 3 at the start), and the giver,
having opened, retracts to its pre-grasp (the other one at the end). The straight lines between those states are
checked densely when the hand-over is planned (`planner.handover_motion`).

Nothing here depends on the parts' initial poses or the other part: the layers are computed once per part, grasp
set and settings, and kept in the planner session.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from planner.accessible import AccessibleGrasps, GraspAccessibility
from planner.collision import CollisionWorld
from planner.errors import PlannerError
from planner.grasps import GraspSet
from planner.robot import Arm, RobotModel


@dataclass(frozen=True)
class HandoverSettings:
    """Where hand-overs are sampled (m, in W) and how many grasp pairs are checked and kept per pose."""

    positions_xy_m: tuple[tuple[float, float], ...] = ((0.40, 0.0),)
    height_above_table_m: float = 0.25     # the part's origin this far above the table top
    max_pairs_checked: int = 400           # candidate pairs (evenly spread over the right x left holds) per pose
    max_pairs: int = 60                    # valid pairs kept per pose

    def __post_init__(self) -> None:
        xy = np.asarray(self.positions_xy_m, dtype=float).reshape(-1, 2)
        if not len(xy) or not np.all(np.isfinite(xy)):
            raise PlannerError(f"HandoverSettings.positions_xy_m = {self.positions_xy_m!r}: one or more finite "
                               f"(x, y) positions in m")
        if not (np.isfinite(self.height_above_table_m) and self.height_above_table_m > 0):
            raise PlannerError(f"HandoverSettings.height_above_table_m = {self.height_above_table_m!r}: must be "
                               f"finite and > 0 m")
        if self.max_pairs_checked < 1 or self.max_pairs < 1:
            raise PlannerError(f"HandoverSettings: max_pairs_checked = {self.max_pairs_checked} and max_pairs = "
                               f"{self.max_pairs} must be >= 1")


@dataclass
class HandoverPose:
    """One hand-over pose of a part: the accessible grasps of both arms there and the collision-free pairs."""

    id: int
    X_WP: np.ndarray                   # the part's pose (4x4, W)
    holds: dict[Arm, np.ndarray]       # per arm (M_a,) hold ids (2·grasp id + hand turned)
    q: dict[Arm, np.ndarray]           # per arm (M_a, nq) configuration at the grasp (other arm at rest)
    q_approach: dict[Arm, np.ndarray]  # per arm (M_a, nq) at the pre-grasp
    pairs: np.ndarray                  # (K, 2) rows into holds[RIGHT], holds[LEFT]
    removed: dict[str, int] = field(default_factory=dict)

    def pair_holds(self) -> np.ndarray:
        """(K, 2) hold ids (right, left) of the valid pairs."""
        if not len(self.pairs):
            return np.zeros((0, 2), np.int64)
        return np.stack([self.holds[Arm.RIGHT][self.pairs[:, 0]], self.holds[Arm.LEFT][self.pairs[:, 1]]], axis=1)


def pair_configuration(robot: RobotModel, pose: HandoverPose, q_rest: np.ndarray, right_row: int, left_row: int,
                       backed_off: Arm | None = None) -> np.ndarray:
    """The full configuration with each arm at its grasp of a pair (`backed_off` at its pre-grasp); rest elsewhere."""
    q = np.asarray(q_rest, float).copy()
    for arm, row in ((Arm.RIGHT, right_row), (Arm.LEFT, left_row)):
        idx = robot.arm_indices[arm]
        q[idx] = (pose.q_approach if arm == backed_off else pose.q)[arm][row][idx]
    return q


def handover_rotations() -> np.ndarray:
    """The 24 axis-aligned rotations of the part (the octahedral group), (24, 3, 3): those that lay the part's z
    axis horizontal first (a part turned over in the air passes through them), then z up, then z down."""
    R = Rotation.create_group("O").as_matrix()
    z = R[:, 2, 2].round()                     # z component of the part's z axis in W
    rank = np.where(z == 0, 0, np.where(z > 0, 1, 2))
    # within a rank, a fixed order: by the rotation's entries (the group's own order is not documented)
    keys = [(int(k), tuple(np.round(r, 6).ravel())) for k, r in zip(rank, R)]
    return R[sorted(range(len(R)), key=lambda i: keys[i])]


def sample_handover_poses(table_height_m: float, settings: HandoverSettings = HandoverSettings()) -> np.ndarray:
    """Candidate part poses (N, 4, 4) in W: every orientation (`handover_rotations` order) at every position."""
    xy = np.asarray(settings.positions_xy_m, dtype=float).reshape(-1, 2)
    rotations = handover_rotations()
    X = np.tile(np.eye(4), (len(xy) * len(rotations), 1, 1))
    for j, R in enumerate(rotations):
        for i, (x, y) in enumerate(xy):
            k = j * len(xy) + i
            X[k, :3, :3] = R
            X[k, :3, 3] = [x, y, table_height_m + settings.height_above_table_m]
    return X


def _hold_rows(acc: AccessibleGrasps, arm: Arm) -> np.ndarray:
    return np.array([i for i, a in enumerate(acc.arms) if a == arm], dtype=np.int64)


def _candidate_pairs(holds: dict[Arm, np.ndarray], useful: dict[Arm, tuple[set, set]] | None,
                     limit: int) -> np.ndarray:
    """Up to `limit` (right row, left row) pairs, spread evenly over the useful ones (deterministic).

    `useful[arm] = (holds the arm may give, holds it may take)`; a pair is useful when one arm can give its hold
    and the other take its own. None: every pair.
    """
    n_r, n_l = len(holds[Arm.RIGHT]), len(holds[Arm.LEFT])
    ri, li = np.meshgrid(np.arange(n_r), np.arange(n_l), indexing="ij")
    pairs = np.stack([ri.ravel(), li.ravel()], axis=1)
    if useful is not None:
        role = {arm: [np.isin(holds[arm], list(useful[arm][k])) for k in (0, 1)] for arm in (Arm.RIGHT, Arm.LEFT)}
        ok = ((role[Arm.RIGHT][0][pairs[:, 0]] & role[Arm.LEFT][1][pairs[:, 1]])
              | (role[Arm.LEFT][0][pairs[:, 1]] & role[Arm.RIGHT][1][pairs[:, 0]]))
        pairs = pairs[ok]
    if len(pairs) > limit:
        pairs = pairs[np.unique(np.linspace(0, len(pairs) - 1, limit).round().astype(int))]
    return pairs


def handover_pose(access: GraspAccessibility, world: CollisionWorld, part: str, grasps: GraspSet, pose_id: int,
                  X_WP: np.ndarray, settings: HandoverSettings = HandoverSettings(),
                  useful: dict[Arm, tuple[set, set]] | None = None,
                  accessible: AccessibleGrasps | None = None) -> HandoverPose:
    """The accessible grasps of both arms at one hand-over pose and the grasp pairs valid for a hand-over.

    `useful` limits the pairs checked to those some path can use (`_candidate_pairs`); `accessible` is the
    accessibility result at X_WP with no other part in the scene, when the caller has it (e.g. cached).
    """
    robot: RobotModel = access.robot
    if set(robot.arm_indices) != {Arm.RIGHT, Arm.LEFT}:
        raise PlannerError(f"a hand-over needs both arms; the robot has {sorted(a.value for a in robot.arm_indices)}")
    acc = accessible if accessible is not None else access.accessible(part, X_WP, grasps, {}, approach=True)
    gripper = robot.gripper
    holds, q, q_app, widths = {}, {}, {}, {}
    width_of = {int(g): float(w) for g, w in zip(grasps.ids, grasps.widths)}
    for arm in (Arm.RIGHT, Arm.LEFT):
        rows = _hold_rows(acc, arm)
        holds[arm] = acc.grasp_ids[rows] * 2 + np.asarray(acc.flipped, bool)[rows]
        q[arm], q_app[arm] = acc.q[rows], acc.q_approach[rows]
        widths[arm] = np.array([min(width_of[int(g)], gripper.max_opening_m) for g in acc.grasp_ids[rows]])
    pose = HandoverPose(pose_id, np.asarray(X_WP, float), holds, q, q_app, np.zeros((0, 2), np.int64),
                        removed=dict(acc.removed))
    candidates = _candidate_pairs(holds, useful, settings.max_pairs_checked)
    if not len(candidates):
        pose.removed["pairs_checked"] = 0
        return pose
    ws = access.workspace          # the filter's own workspace: its next query resets parts and jaws
    for name in world.part_names:
        ws.remove_part(name)
    X_GP = {a: np.linalg.inv(np.stack([robot.fk_tcp(a, qq) for qq in q[a]])) @ X_WP for a in (Arm.RIGHT, Arm.LEFT)}
    q_rest = access.q_rest
    kept = []
    for ri, li in candidates:
        if _pair_free(ws, robot, part, pose, q_rest, ri, li, X_WP, X_GP, widths):
            kept.append((ri, li))
            if len(kept) >= settings.max_pairs:
                break
    ws.remove_part(part)
    pose.pairs = np.array(kept, dtype=np.int64).reshape(-1, 2)
    pose.removed["pairs_checked"] = int(len(candidates))
    return pose


def _pair_free(ws, robot: RobotModel, part: str, pose: HandoverPose, q_rest, ri: int, li: int, X_WP, X_GP,
               widths) -> bool:
    """The three hand-over states of the pair (right row ri, left row li) are collision-free (module docstring)."""
    margin, top = robot.gripper.open_margin_m, robot.gripper.max_opening_m
    open_r, open_l = min(widths[Arm.RIGHT][ri] + margin, top), min(widths[Arm.LEFT][li] + margin, top)
    ws.place_part(part, X_WP)
    ws.set_opening(Arm.RIGHT, open_r)
    ws.set_opening(Arm.LEFT, open_l)
    if ws.in_collision(pair_configuration(robot, pose, q_rest, ri, li)):
        return False
    for holder, row, backer in ((Arm.LEFT, li, Arm.RIGHT), (Arm.RIGHT, ri, Arm.LEFT)):
        ws.attach_part(part, holder, X_GP[holder][row])
        ws.set_opening(holder, widths[holder][row])
        ws.set_opening(backer, open_r if backer == Arm.RIGHT else open_l)
        if ws.in_collision(pair_configuration(robot, pose, q_rest, ri, li, backed_off=backer)):
            return False
    return True


def handover_poses(access: GraspAccessibility, world: CollisionWorld, part: str, grasps: GraspSet,
                   table_height_m: float, settings: HandoverSettings = HandoverSettings(),
                   useful: dict[Arm, tuple[set, set]] | None = None) -> list[HandoverPose]:
    """Every sampled hand-over pose of `part` that has at least one valid grasp pair, in sampling order."""
    out = []
    for k, X_WP in enumerate(sample_handover_poses(table_height_m, settings)):
        pose = handover_pose(access, world, part, grasps, k, X_WP, settings, useful)
        if len(pose.pairs):
            out.append(pose)
    return out

