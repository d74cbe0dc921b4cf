"""The integrated planner's result: status, choices, ordered motion segments and the search trace, with JSON.

The format is documented in `docs/plan-format.md`; `PLAN_SCHEMA_VERSION` changes whenever it does.
"""

from __future__ import annotations

import enum
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.errors import PlannerError
from planner.robot import Arm

PLAN_SCHEMA_VERSION = 2
READABLE_SCHEMA_VERSIONS = (1, 2)   # version 1 plans have no hand-over and read unchanged
INTERMEDIATE_NAME = r"int\d+"          # a placement name for an intermediate (regrasp) placement: `int<k>`


def intermediate_name(pose_id: int) -> str:
    """The plan's placement name of intermediate pose `pose_id`: `int<k>`."""
    return f"int{int(pose_id)}"


def is_intermediate(name: str | None) -> bool:
    """Whether a plan placement name (`start`, `goal`, `int<k>`, `handover<k>`) is an intermediate placement."""
    return name is not None and re.fullmatch(INTERMEDIATE_NAME, name) is not None


class PlanStatus(str, enum.Enum):
    """How planning ended."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    TIMEOUT = "timeout"
    INVALID_INPUT = "invalid_input"


class SegmentKind(str, enum.Enum):
    """What a motion segment does; the linear ones move the TCP on a straight line."""

    TRANSIT = "transit"      # free arm motion, nothing held
    APPROACH = "approach"    # linear, along the gripper's approach axis, onto a grasp
    LIFT = "lift"            # linear, +n_t, holding the part
    CARRY = "carry"          # free arm motion holding the part
    DESCEND = "descend"      # linear, -n_t, holding the part, onto a placement
    INSERT = "insert"        # linear, -n_t, holding the second part, into the base
    RETRACT = "retract"      # linear, back along the approach axis, after releasing
    TAKE = "take"            # hand-over: linear, along the approach axis onto the part the other hand holds
    GIVE = "give"            # hand-over: the hand opens (gripper_before) and backs off along its approach axis

    @property
    def linear(self) -> bool:
        return self not in (SegmentKind.TRANSIT, SegmentKind.CARRY)

    @property
    def touching(self) -> bool:
        """Motions meant to touch: the held part may meet the table or the other part within the contact
        tolerance (everywhere else it keeps the full clearance)."""
        return self in (SegmentKind.LIFT, SegmentKind.DESCEND, SegmentKind.INSERT)


@dataclass
class MotionSegment:
    """One arm motion: full configurations (M, nq), what is held, and the gripper action at its end."""

    arm: Arm
    kind: SegmentKind
    path: np.ndarray
    part: str | None = None            # the part this segment is about (held, or to be grasped/released)
    held: bool = False                 # whether `part` moves with the hand during the segment
    X_GP: np.ndarray | None = None     # the held part in the TCP frame
    opening_m: float = 0.085           # jaw opening during the segment
    gripper_after: str | None = None   # "close" or "open" at the end of the segment
    label: str = ""                    # e.g. "pick block at start with grasp 12"
    gripper_before: str | None = None  # "open" or "close" of this segment's arm before it moves (hand-over: GIVE)

    def to_dict(self) -> dict:
        return {"arm": self.arm.value, "kind": self.kind.value, "path": np.asarray(self.path).tolist(),
                "part": self.part, "held": self.held,
                "X_GP": None if self.X_GP is None else np.asarray(self.X_GP).tolist(),
                "opening_m": self.opening_m, "gripper_before": self.gripper_before,
                "gripper_after": self.gripper_after, "label": self.label}

    @classmethod
    def from_dict(cls, d: dict) -> "MotionSegment":
        return cls(Arm(d["arm"]), SegmentKind(d["kind"]), np.asarray(d["path"], dtype=float), d["part"], d["held"],
                   None if d["X_GP"] is None else np.asarray(d["X_GP"], dtype=float), d["opening_m"],
                   d["gripper_after"], d.get("label", ""), d.get("gripper_before"))


@dataclass
class PartPlan:
    """How one part travels: the arm that finishes, the grasp ids in order (with the arm of each when the part
    changes hands) and the places it passes: table layers it rests on and hand-over poses ("handover<k>")."""

    part: str
    arm: Arm
    grasp_ids: list[int]
    placements: list[str]
    arms: list[Arm] = field(default_factory=list)   # arm of each grasp; empty: all `arm`

    @property
    def regrasps(self) -> int:
        """Table regrasps and hand-overs: every grasp after the first."""
        return max(0, len(self.grasp_ids) - 1)

    @property
    def handovers(self) -> int:
        """How often the part changes hands."""
        return sum(a != b for a, b in zip(self.arms, self.arms[1:]))

    def to_dict(self) -> dict:
        return {"part": self.part, "arm": self.arm.value, "grasp_ids": self.grasp_ids, "placements": self.placements,
                "regrasps": self.regrasps, "arms": [a.value for a in self.arms], "handovers": self.handovers}

    @classmethod
    def from_dict(cls, d: dict) -> "PartPlan":
        return cls(d["part"], Arm(d["arm"]), list(d["grasp_ids"]), list(d["placements"]),
                   [Arm(a) for a in d.get("arms", [])])


@dataclass
class TraceEntry:
    """One step of the search: which base/candidate/part/arm was tried and what happened."""

    base: str
    candidate: int | None
    part: str | None
    arm: str | None
    outcome: str
    reason: str = ""

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class PlanResult:
    """Everything the integrated planner decided; `segments` run in order."""

    status: PlanStatus
    reason: str = ""
    joint_names: list[str] = field(default_factory=list)
    base: str | None = None
    base_placement_id: int | None = None
    candidate_index: int | None = None
    parts: dict[str, PartPlan] = field(default_factory=dict)
    segments: list[MotionSegment] = field(default_factory=list)
    trace: list[TraceEntry] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    initial_poses: dict[str, np.ndarray] = field(default_factory=dict)
    final_poses: dict[str, np.ndarray] = field(default_factory=dict)
    X_AB: np.ndarray | None = None
    q_start: np.ndarray | None = None
    seed: int = 0
    stats: dict = field(default_factory=dict)
    timed: dict | None = None          # the timed plan (planner.trajectory.TimedPlan.to_dict()), when timed
    blocker: dict | None = None        # an infeasible answer's decisive reason (planner.feasibility.Blocker)
    sequence: dict | None = None       # N parts (planner.sequence): the order, its steps, the orders tried

    @property
    def solved(self) -> bool:
        return self.status is PlanStatus.SOLVED

    def to_dict(self) -> dict:
        poses = lambda d: {k: np.asarray(v).tolist() for k, v in d.items()}  # noqa: E731
        extra = {} if self.sequence is None else {"sequence": self.sequence}   # absent for two parts
        return {
            "schema_version": PLAN_SCHEMA_VERSION,
            "status": self.status.value, "reason": self.reason, "joint_names": self.joint_names,
            "base": self.base, "base_placement_id": self.base_placement_id, "candidate_index": self.candidate_index,
            "parts": {k: p.to_dict() for k, p in self.parts.items()},
            "segments": [s.to_dict() for s in self.segments],
            "trace": [t.to_dict() for t in self.trace],
            "timings_s": self.timings_s,
            "initial_poses": poses(self.initial_poses), "final_poses": poses(self.final_poses),
            "X_AB": None if self.X_AB is None else np.asarray(self.X_AB).tolist(),
            "q_start": None if self.q_start is None else np.asarray(self.q_start).tolist(),
            "seed": self.seed, "stats": self.stats, "timed": self.timed, "blocker": self.blocker, **extra,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "PlanResult":
        if not isinstance(d, dict):
            raise PlannerError(f"a plan is a JSON object with schema_version {PLAN_SCHEMA_VERSION}; got "
                               f"{type(d).__name__}")
        if d.get("schema_version") not in READABLE_SCHEMA_VERSIONS:
            raise PlannerError(f"plan schema version {d.get('schema_version')!r} is not supported; "
                               f"this planner reads versions {list(READABLE_SCHEMA_VERSIONS)}")
        arr = lambda v: None if v is None else np.asarray(v, dtype=float)  # noqa: E731
        return cls(
            status=PlanStatus(d["status"]), reason=d["reason"], joint_names=list(d["joint_names"]),
            base=d["base"], base_placement_id=d["base_placement_id"], candidate_index=d["candidate_index"],
            parts={k: PartPlan.from_dict(p) for k, p in d["parts"].items()},
            segments=[MotionSegment.from_dict(s) for s in d["segments"]],
            trace=[TraceEntry(**t) for t in d["trace"]], timings_s=dict(d["timings_s"]),
            initial_poses={k: arr(v) for k, v in d["initial_poses"].items()},
            final_poses={k: arr(v) for k, v in d["final_poses"].items()},
            X_AB=arr(d["X_AB"]), q_start=arr(d["q_start"]), seed=d["seed"], stats=d.get("stats", {}),
            timed=d.get("timed"), blocker=d.get("blocker"), sequence=d.get("sequence"),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(self.to_json())
        return path

    @classmethod
    def load(cls, path: str | Path) -> "PlanResult":
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
            raise PlannerError(f"{path}: not a readable plan file: {exc!r}"[:500]) from exc
