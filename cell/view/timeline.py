"""What the viewer plays: sampled robot configurations, part poses and the step list, from a plan or a run log.

Times are seconds from the start (plan clock, or the run log's first joint state); q is the full configuration
(rad) in the robot model's joint order; part poses are X_WP (4x4, metres) per sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cell.errors import CellError
from cell.scene3d import CellScene, hand_frame, plan_holds
from cell.steps import gripper_words, segment_words

SAMPLE_RATE_HZ = 25.0
GRIPPER_KINDS = ("grasp", "release")


@dataclass
class Step:
    """One step of the timeline: a motion (its planner kind) or a gripper action (`grasp` / `release`)."""

    kind: str
    words: str
    arm: str
    part: str | None
    t_start_s: float
    t_end_s: float
    X_GP: np.ndarray | None = None      # the grasp in use (the part in the hand frame), if a part is involved


@dataclass
class Candidate:
    """An assembly candidate the planner looked at, with its verdict."""

    base: str
    index: int | None
    verdict: str
    chosen: bool


@dataclass
class Timeline:
    """Sampled configurations and part poses with the steps; a static scene has one sample and no steps."""

    title: str
    t_s: np.ndarray                       # (N,)
    q: np.ndarray                         # (N, nq)
    qd: np.ndarray                        # (N, nq)
    parts: dict[str, np.ndarray]          # part -> (N, 4, 4) X_WP
    steps: list[Step] = field(default_factory=list)
    candidates: list[Candidate] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) else 0.0

    def index_at(self, t: float) -> int:
        """The sample at or just before time t (clamped to the timeline)."""
        return int(np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, len(self.t_s) - 1))

    def step_at(self, t: float) -> int | None:
        """Index of the step running at time t (the last one started), or None before the first."""
        started = [k for k, s in enumerate(self.steps) if s.t_start_s <= t + 1e-9]
        return started[-1] if started else None


def static_timeline(scene: CellScene, poses: dict[str, np.ndarray], title: str) -> Timeline:
    """The cell at rest with its parts at `poses`."""
    q = np.asarray(scene.cell.q_rest, float)[None]
    return Timeline(title, np.zeros(1), q, np.zeros_like(q), {n: np.asarray(X, float)[None] for n, X in poses.items()})


def plan_candidates(plan) -> list[Candidate]:
    """The assembly candidates in the plan's search trace, the chosen one marked."""
    out = []
    for t in plan.trace:
        if t.candidate is None or t.part is not None:
            continue
        out.append(Candidate(t.base, t.candidate, f"{t.outcome}: {t.reason}".rstrip(": "),
                             t.base == plan.base and t.candidate == plan.candidate_index))
    if plan.base is not None and not any(c.chosen for c in out):
        out.append(Candidate(plan.base, plan.candidate_index, "accepted: planned", True))
    return out


def plan_timeline(scene: CellScene, plan, timed=None, rate_hz: float = SAMPLE_RATE_HZ) -> Timeline:
    """The timed plan sampled at rate_hz: joints interpolated per motion, parts following the hands."""
    from planner.trajectory import TimedPlan

    if not plan.solved:
        raise CellError(f"plan is {plan.status.value} ({plan.reason}); only a solved plan can be played")
    if timed is None:
        if plan.timed is None:
            from cell.planning import time_and_check

            timed, _ = time_and_check(scene.cell, plan)
        else:
            timed = TimedPlan.from_dict(plan.timed)
    robot = scene.robot
    t = np.unique(np.append(np.arange(0.0, timed.cycle_time_s, 1.0 / rate_hz), timed.cycle_time_s))
    q = np.tile(np.asarray(plan.q_start, float), (len(t), 1))
    qd = np.zeros_like(q)
    for m in sorted(timed.motions, key=lambda m: m.t_start_s):
        traj = m.trajectory
        cols = [robot.q_index(j) for j in traj.joint_names]
        local = t - m.t_start_s
        inside = (local >= 0) & (local <= traj.t[-1])
        after = local > traj.t[-1]
        for c, col in enumerate(cols):
            q[inside, col] = np.interp(local[inside], traj.t, traj.q[:, c])
            qd[inside, col] = np.interp(local[inside], traj.t, traj.qd[:, c])
            q[after, col] = traj.q[-1, c]
    hands = {arm: np.array([scene.link_poses(qi)[hand_frame(arm)] for qi in q]) for arm in robot.arms}
    parts = {n: np.tile(np.asarray(X, float), (len(t), 1, 1)) for n, X in plan.initial_poses.items()}
    holds = plan_holds(plan)
    events = sorted(timed.gripper_events, key=lambda g: g.t_start_s)
    if len(events) != len(holds):
        raise CellError(f"plan has {len(holds)} gripper actions on parts but its timed plan {len(events)}")
    segments = list(plan.segments)
    holder = {}
    for ev, hold in zip(events, holds):
        k = int(np.searchsorted(t, ev.t_start_s))
        if hold.command == "close":
            parts[hold.part][k:] = hands[hold.arm][k:] @ hold.X_GP
            holder[hold.part] = hold.arm
        elif holder.get(hold.part) == hold.arm:       # a giver opening after a hand-over holds nothing
            parts[hold.part][k:] = parts[hold.part][max(k - 1, 0)]
            del holder[hold.part]
    steps = []
    motions = sorted(timed.motions, key=lambda m: m.t_start_s)
    for k, m in enumerate(motions):
        seg = segments[k] if len(segments) == len(motions) else None
        part = seg.part if seg else None
        kind = seg.kind.value if seg else str(getattr(m.trajectory.kind, "value", m.trajectory.kind))
        i_end = int(np.searchsorted(t, m.t_end_s).clip(0, len(t) - 1))
        X = parts[part][i_end] if part in parts else None
        words = segment_words(kind, part, seg.label if seg else m.trajectory.name, X, plan.base)
        steps.append(Step(kind, words, seg.arm.value if seg else "", part, m.t_start_s, m.t_end_s,
                          None if seg is None or seg.X_GP is None else np.asarray(seg.X_GP)))
    for ev, hold in zip(events, holds):
        X = parts[hold.part][int(np.searchsorted(t, ev.t_start_s).clip(0, len(t) - 1))]
        steps.append(Step("grasp" if hold.command == "close" else "release",
                          gripper_words(hold.command, hold.part, hold.label, X, plan.base,
                                        handover=hold.kind in ("take", "give")), hold.arm.value,
                          hold.part, ev.t_start_s, ev.t_start_s + ev.duration_s, hold.X_GP))
    steps.sort(key=lambda s: (s.t_start_s, s.kind not in ("grasp", "release")))
    return Timeline(f"plan: base {plan.base}, cycle {timed.cycle_time_s:.1f} s", t, q, qd, parts, steps,
                    plan_candidates(plan))


def run_timeline(scene: CellScene, path: str | Path) -> Timeline:
    """A run log's joint states and TF part poses, with the executed trajectories and gripper actions as steps."""
    import struct

    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from google.protobuf.message import DecodeError
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader
    from scipy.spatial.transform import Rotation

    from cell.runlog import (
        GRIPPER_TOPIC, JOINT_STATES_TOPIC, TF_TOPIC, TRAJECTORY_REPLY_TOPIC, TRAJECTORY_TOPIC, read_runlog,
    )

    log = read_runlog(path)
    if not log.joint_states:
        raise CellError(f"run log {path} has no joint states on {JOINT_STATES_TOPIC}: nothing was executed")
    t0 = log.joint_states[0][0]
    t = np.array([(s - t0) * 1e-9 for s, _ in log.joint_states])
    q = np.array([scene.q_from_joint_state(list(js), list(js.values())) for _, js in log.joint_states])
    qd = np.vstack([np.zeros((1, q.shape[1])), np.diff(q, axis=0) / np.maximum(np.diff(t), 1e-6)[:, None]])
    names = list(scene.part_meshes)
    tf_rows = []
    with open(path, "rb") as f:
        try:
            for _, channel, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == TF_TOPIC:
                    tf_rows.append((m.publish_time, FrameTransforms.FromString(m.data)))
        except (McapError, struct.error, ValueError, DecodeError):   # a log cut by a crash: the part read so far
            pass
    # where each part hangs from sample k on: (parent frame, X_parent_P); a held part follows its hand in between
    hangs: dict[str, list[tuple[int, str, np.ndarray]]] = {n: [] for n in names}
    for stamp, msg in tf_rows:
        k = int(np.clip(np.searchsorted(t, (stamp - t0) * 1e-9), 0, len(t) - 1))
        for tr in msg.transforms:
            if tr.child_frame_id in hangs:
                X = np.eye(4)
                X[:3, :3] = Rotation.from_quat([tr.rotation.x, tr.rotation.y, tr.rotation.z,
                                                tr.rotation.w]).as_matrix()
                X[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
                hangs[tr.child_frame_id].append((k, tr.parent_frame_id, X))
    parts = {n: np.tile(np.eye(4), (len(t), 1, 1)) for n in names}
    link_poses = {}
    for n, rows in hangs.items():
        if not rows:
            continue
        starts = [k for k, _, _ in rows]
        for i in range(len(t)):
            _, parent, X = rows[max(int(np.searchsorted(starts, i, side="right")) - 1, 0)]
            if parent == scene.root:
                parts[n][i] = X
            else:
                if i not in link_poses:
                    link_poses[i] = scene.link_poses(q[i])
                parts[n][i] = link_poses[i][parent] @ X
    steps = []
    sent = log.documents.get(TRAJECTORY_TOPIC, [])
    replies = {obj.get("step"): (ns, obj) for ns, obj in log.documents.get(TRAJECTORY_REPLY_TOPIC, [])}
    for ns, obj in sent:
        end_ns = replies.get(obj.get("step"), (ns, {}))[0]
        kind = str(obj.get("kind", "motion"))
        steps.append(Step(kind, f"{kind} {obj.get('name', '')}".strip(), "", None, (ns - t0) * 1e-9,
                          (end_ns - t0) * 1e-9))
    for ns, obj in log.documents.get(GRIPPER_TOPIC, []):
        command = obj.get("command", "")
        steps.append(Step("grasp" if command == "close" else "release", f"{obj.get('arm', '')} hand {command}",
                          obj.get("arm", ""), None, (ns - t0) * 1e-9, (ns - t0) * 1e-9))
    steps.sort(key=lambda s: s.t_start_s)
    title = f"run log {Path(path).name}" + ("" if log.complete else " (cut short)")
    plan = log.last_plan
    timeline = Timeline(title, t, q, qd, parts, steps)
    if isinstance(plan, dict) and plan.get("status") == "solved":
        from planner.plan import PlanResult

        result = PlanResult.from_dict(plan)
        timeline.candidates = plan_candidates(result)
        planned = plan_timeline(scene, result).steps
        for is_gripper in (False, True):   # the plan's words for the steps sent, motions and gripper actions apart
            ran = [s for s in steps if (s.kind in GRIPPER_KINDS) == is_gripper]
            plan_side = [s for s in planned if (s.kind in GRIPPER_KINDS) == is_gripper]
            if len(ran) <= len(plan_side):
                for run_step, plan_step in zip(ran, plan_side):
                    run_step.kind, run_step.words, run_step.arm, run_step.part, run_step.X_GP = (
                        plan_step.kind, plan_step.words, plan_step.arm, plan_step.part, plan_step.X_GP)
    return timeline
