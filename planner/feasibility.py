"""Cheap infeasibility tests run before any motion is planned, and the decisive reason of a failure.

`Blocker` names what stopped a plan: the part, the arm(s), the pose (start / assembled / goal / intermediate),
the test that removed the last option and the counts behind it. The integrated planner asks, before planning any
motion: does every part have a grasp at all; is every part reachable at its start; does the optimistic regrasp
graph (every motion assumed possible) connect start and goal for some candidate — a shared grasp of one arm, or
an intermediate placement the arm can reach. Any "no" answers `infeasible` at once with that blocker.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np

from planner.accessible import AccessibleGrasps
from planner.robot import Arm, RobotModel

# accessibility test keys -> what they mean, in the order the tests run
_TESTS = {"gripper_table": "the gripper would hit the table", "gripper_parts": "the gripper would hit the other part",
          "part_in_collision": "the parts overlap there", "ik": "IK fails", "arm_collision": "the arm collides",
          "approach": "the approach line is blocked"}


@dataclass
class Blocker:
    """The decisive reason of an infeasible answer, for people (`text`) and pictures (the rest)."""

    part: str
    pose: str                      # "start", "goal", "assembled", "intermediate", "any"
    test: str                      # the test that removed the last option
    text: str
    arms: list[str] = field(default_factory=list)
    X_WP: list | None = None       # the part's pose in W, when one pose is meant
    counts: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def arm_reach(robot: RobotModel) -> dict[Arm, tuple[np.ndarray, float]]:
    """Per arm: its shoulder (J0 origin, W) and an upper bound of its reach (m): the summed distances from joint
    origin to joint origin and on to the TCP, so a point farther than that is surely out of reach."""
    import pinocchio as pin

    data = robot.new_data()
    q = np.zeros(robot.nq)
    pin.forwardKinematics(robot.model, data, q)
    out = {}
    for arm in robot.arm_indices:
        points = [data.oMi[robot.model.getJointId(j)].translation.copy() for j in robot.arms[arm].joint_names]
        points.append(robot.fk_tcp(arm, q, data)[:3, 3])
        out[arm] = (points[0], float(sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:]))))
    return out


def removed_text(acc: AccessibleGrasps, arms) -> str:
    """'IK fails for 377/377 grasps (right), ...': the counts of each accessibility test that removed grasps."""
    parts = []
    for key, text in _TESTS.items():
        if key in ("ik", "arm_collision", "approach"):
            for arm in arms:
                n = acc.removed.get(f"{arm.value}_{key}", 0)
                if n:
                    parts.append(f"{text} for {n}/{acc.n_input} grasps ({arm.value} arm)")
        elif acc.removed.get(key, 0):
            parts.append(f"{text} for {acc.removed[key]}/{acc.n_input} grasps")
    return "; ".join(parts) if parts else "no grasp offered"


def unreachable_start(part: str, X_WP: np.ndarray, acc: AccessibleGrasps, X_PG: np.ndarray, arms,
                      reach: dict[Arm, tuple[np.ndarray, float]]) -> Blocker:
    """The blocker of a part no arm can grasp at its start pose, with how far its nearest grasp is out of reach."""
    p = (X_WP @ X_PG)[:, :3, 3]
    far = []
    for arm in arms:
        shoulder, r = reach[arm]
        d = float(np.min(np.linalg.norm(p - shoulder, axis=1))) - r
        if d > 0:
            far.append((d, arm))
    text = (f"{part}: at its start pose no grasp is reachable by {'either arm' if len(arms) > 1 else arms[0].value}: "
            f"{removed_text(acc, arms)}")
    if far:
        d, arm = min(far, key=lambda t: t[0])
        text += f"; nearest {d:.2f} m beyond the {arm.value} arm's reach"
    return Blocker(part, "start", "reach", text, [a.value for a in arms], np.asarray(X_WP).tolist(),
                   dict(acc.removed))


def intermediate_in_reach(positions_xy: np.ndarray, table_z: float, arm: Arm,
                          reach: dict[Arm, tuple[np.ndarray, float]]) -> bool:
    """Whether any regrasp spot (on the table) lies within the arm's reach sphere."""
    if not len(positions_xy):
        return False
    shoulder, r = reach[arm]
    pts = np.c_[positions_xy, np.full(len(positions_xy), table_z)]
    return bool(np.any(np.linalg.norm(pts - shoulder, axis=1) <= r))


def candidate_links(start_ids: dict[Arm, np.ndarray], goal_ids: dict[Arm, np.ndarray],
                    can_regrasp: dict[Arm, bool]) -> list[Arm]:
    """Arms for which the optimistic regrasp graph links start and goal: a shared grasp, or a start grasp, a
    goal grasp and an intermediate placement the arm can reach (all motions assumed possible)."""
    out = []
    for arm, s in start_ids.items():
        g = goal_ids.get(arm, np.zeros(0, np.int64))
        if len(s) and len(g) and (len(np.intersect1d(s, g)) or can_regrasp.get(arm, False)):
            out.append(arm)
    return out


def summarize_failures(trace, limit: int = 3) -> str:
    """The distinct search failures with counts, most frequent first: 'peg (left arm): carry: timeout (x4)'."""
    counts = Counter((t.part, t.arm, _reason_kind(t.reason)) for t in trace if t.outcome in ("failed", "repair"))
    if not counts:
        return ""
    items = [f"{part or '-'} ({arm} arm): {why} (x{n})" for (part, arm, why), n in counts.most_common(limit)]
    more = len(counts) - limit
    return "; ".join(items) + (f"; {more} other kinds" if more > 0 else "")


def _reason_kind(reason: str) -> str:
    """A failure reason without its numbers, so that equal failures count together."""
    head = reason.split(" (")[0]
    return head if len(head) <= 120 else head[:117] + "..."


def level_blocker(level, parts: list[str]) -> Blocker:
    """Why no candidate passed the assembly level: the rejection reasons with counts, per base."""
    by_base = {}
    for c in level.candidates:
        by_base.setdefault(c.base, Counter())[c.reason.value] += 1
    bits = []
    for base in parts:
        if base not in by_base:
            bits.append(f"{base} as the base: no stable placement")
        else:
            reasons = ", ".join(f"{k.replace('_', ' ')} x{v}" for k, v in by_base[base].most_common())
            bits.append(f"{base} as the base: {sum(by_base[base].values())} placements, {reasons}")
    top = Counter(c.reason.value for c in level.candidates).most_common(1)
    test = top[0][0] if top else "no_stable_placement"
    return Blocker(parts[-1], "assembled", test, "no assembly candidate passed: " + "; ".join(bits),
                   counts={b: dict(v) for b, v in by_base.items()})
