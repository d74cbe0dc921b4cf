"""Closed-loop execution: look again before every pick and after every lift, re-plan when the world is not what
the plan assumed, and check the assembled pair at the end.

The plan is executed in chunks that end at checkpoints. Before each pick (the robot at the pre-grasp pose) the
camera looks at the table; a part at rest more than the pick tolerance from where the plan expects it makes the
loop re-plan from the current state (robot where it stands, parts where they are seen) and continue with the new
plan. After each lift, and after each hand-over (once the giving hand has let go and backed off), the part must be
in the hand where its grasp puts it (else the grasp slipped: the run fails at stage `lift` or `handover`). After the
last step the camera measures the assembled pair's relative pose against X_AB: outcome `assembled` or
`assembled_out_of_tolerance`. Every look, deviation and re-plan goes to the run log.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from cell.build import Cell
from cell.errors import CellError
from cell.execute import PlanExecutor, RunReport, RunStatus, plan_steps
from cell.planning import plan_cell, time_and_check
from perception.parts import pose_error
from perception.sources import FrameSource
from planner.errors import PlannerError
from planner.plan import PlanResult, SegmentKind
from planner.robot import Arm
from planner.trajectory import GripperCommand, GripperEvent, TimedPlan

log = logging.getLogger(__name__)
LOOK_FRAMES = 3
SIGHT_FIX_M = 0.003           # the assembled check slides B along the line of sight by at most this height
VERIFY_FRAMES = 8              # the final X_AB measurement averages more frames: its tolerance is tight
CLOSED_LOOP_TOPIC = "/cell/closed_loop"


@dataclass(frozen=True)
class LoopTolerances:
    """Pick: re-plan beyond this (m, deg); hand: a held part farther than this slipped; assembled: X_AB check."""

    pick_m: float = 0.003
    pick_deg: float = 2.0
    hand_m: float = 0.015          # well above the camera's error on a part held in the air (up to ~7 mm seen)
    hand_deg: float = 15.0
    assembled_m: float = 0.002
    assembled_deg: float = 2.0
    max_replans: int = 3


@dataclass
class LoopOutcome:
    """How the closed loop ended: status (assembled | assembled_out_of_tolerance | a RunStatus value | slipped |
    failed), the stage, the last plan, the reports of its chunks and the measurements."""

    status: str
    stage: str
    message: str
    plan: PlanResult
    report: RunReport
    replans: list[dict] = field(default_factory=list)
    looks: list[dict] = field(default_factory=list)
    X_AB_seen: np.ndarray | None = None
    error_m: float | None = None
    error_deg: float | None = None

    @property
    def ok(self) -> bool:
        return self.status == "assembled"


def loop_tolerances(cell: Cell) -> LoopTolerances:
    """The closed loop's tolerances from the cell file's assembly section."""
    a = cell.config.assembly
    return LoopTolerances(pick_m=a.pick_tolerance_m, pick_deg=a.pick_tolerance_deg,
                          assembled_m=a.assembled_tolerance_m, assembled_deg=a.assembled_tolerance_deg)


@dataclass
class _Chunk:
    start: int                  # first step index (plan_steps order) of the chunk
    end: int                    # one past its last step
    before: str | None          # checkpoint after the chunk: "pick" | "lift" | "handover" | None (the end)
    segment: int | None         # the segment the checkpoint is about (pick: the approach; lift: the lift;
                                # handover: the taker's take, which holds the part's new grasp)


def _segment_of_steps(steps) -> list[int | None]:
    """Segment index per step (trajectories are the plan's segments in order; gripper steps get None)."""
    out, k = [], 0
    for kind, _ in steps:
        out.append(k if kind == "trajectory" else None)
        k += kind == "trajectory"
    return out


def chunks(plan: PlanResult, timed: TimedPlan) -> list[_Chunk]:
    """The plan's steps cut before each pick approach, after each lift and after each hand-over's give."""
    steps = plan_steps(timed)
    seg_of = _segment_of_steps(steps)
    if sum(s is not None for s in seg_of) != len(plan.segments):
        raise CellError(f"timed plan has {sum(s is not None for s in seg_of)} trajectories for "
                        f"{len(plan.segments)} segments; time the plan again")
    cuts: list[tuple[int, str, int]] = []
    for i, k in enumerate(seg_of):
        if k is None:
            continue
        seg = plan.segments[k]
        if seg.kind is SegmentKind.APPROACH and seg.gripper_after == "close":
            cuts.append((i, "pick", k))
        elif seg.kind is SegmentKind.LIFT and seg.held:
            cuts.append((i + 1, "lift", k))
        elif seg.kind is SegmentKind.GIVE:
            take = next((j for j in range(k - 1, -1, -1) if plan.segments[j].kind is SegmentKind.TAKE), None)
            if take is None:
                raise CellError(f"plan segment {k} gives {seg.part} away but no take segment comes before it")
            cuts.append((i + 1, "handover", take))
    out, start = [], 0
    for i, what, k in cuts:
        out.append(_Chunk(start, i, what, k))
        start = i
    out.append(_Chunk(start, len(steps), None, None))
    return out


def expected_rest_poses(cell: Cell, plan: PlanResult, upto_segment: int) -> dict[str, np.ndarray]:
    """Where the plan has each part lying before segment `upto_segment` runs (W)."""
    poses = {n: np.asarray(X) for n, X in plan.initial_poses.items()}
    for seg in plan.segments[:upto_segment]:
        if seg.held and seg.gripper_after == "open" and seg.X_GP is not None:
            poses[seg.part] = cell.robot.fk_tcp(seg.arm, seg.path[-1]) @ seg.X_GP
    return poses


def _sub_plan(timed: TimedPlan, steps, start: int, end: int) -> TimedPlan:
    motions = tuple(m for m in timed.motions if any(o is m.trajectory for _, o in steps[start:end]))
    events = tuple(g for g in timed.gripper_events if any(o is g for _, o in steps[start:end]))
    return replace(timed, motions=motions, gripper_events=events)


def open_widths(plan: PlanResult, steps, start: int, end: int) -> dict[int, float]:
    """Jaw opening (m) of each gripper-open step in [start, end), keyed by its index within the chunk: the
    opening the plan's next segment assumes."""
    seg_of = _segment_of_steps(steps)
    out = {}
    for i in range(start, end):
        kind, obj = steps[i]
        if kind == "gripper" and obj.command.value == "open":
            nxt = next((seg_of[j] for j in range(i + 1, len(steps)) if seg_of[j] is not None), None)
            if nxt is not None:
                out[i - start] = float(plan.segments[nxt].opening_m)
    return out


def preshapes(cell: Cell, plan: PlanResult, steps, start: int, end: int) -> dict[int, tuple[GripperEvent, float]]:
    """The jaw opening (m) to set before each trajectory in [start, end) that ends closing its hand on a part (a
    pick approach, a hand-over take), keyed by its index within the chunk: that hand's jaws may still have the
    narrower opening of its last release (a taker that came with them hit the part it was to take)."""
    seg_of = _segment_of_steps(steps)
    out = {}
    for i in range(start, end):
        seg = None if seg_of[i] is None else plan.segments[seg_of[i]]
        if seg is not None and seg.gripper_after == "close" and seg.opening_m is not None:
            event = GripperEvent(seg.arm.value, GripperCommand.OPEN, 0.0, cell.config.gripper.open_time_s)
            out[i - start] = (event, float(seg.opening_m))
    return out


def loop_camera(cell: Cell, spec=None) -> Callable[[int], FrameSource] | None:
    """What the closed loop looks through (`look(n)`: n frames of now) when the cell's assembly.closed_loop is on,
    else None: the run's source (`spec`, else perception.source) if it sees the cell now - a live camera or the
    sim camera; a CellError for a recording, a folder or the static `synthetic` scene."""
    if not cell.config.assembly.closed_loop:
        return None
    from cell.config import CameraSourceConfig
    from cell.vision import open_source

    pc = cell.config.perception
    if spec is None and pc is not None:
        spec = pc.source
    if isinstance(spec, CameraSourceConfig):
        live = spec.type in ("camera", "sim")
    else:
        text = "" if spec is None else str(spec).strip()
        live = text == "sim" or text.isdigit() or "://" in text
    if not live:
        raise CellError(f"assembly.closed_loop is on but the source {spec!r} does not see the cell now; give a camera "
                        "index or URL, or `sim` (perception.source type camera or sim)")
    return lambda n: open_source(cell, spec, max_frames=n)


def set_jaw_openings(cell: Cell, driver, executor: PlanExecutor, plan: PlanResult, timed: TimedPlan) -> None:
    """Open-loop execution with the plan's jaw openings: every gripper open goes to the width the next segment
    was planned with, each arm's jaws are set to its first approach's width before anything moves (a full
    opening can put a finger onto a pocket wall the plan grasps beside), and to each approach's or take's width
    before it (`preshapes`)."""
    steps = plan_steps(timed)
    executor.open_widths = open_widths(plan, steps, 0, len(steps))
    executor.preshapes = preshapes(cell, plan, steps, 0, len(steps))
    factor = executor.time_factor or 0.1
    first: dict[Arm, float] = {}
    for seg in plan.segments:
        if seg.kind is SegmentKind.APPROACH and seg.arm not in first:
            first[seg.arm] = float(seg.opening_m)
    for arm, width in first.items():
        driver.gripper(arm.value, "open", timeout_s=cell.config.gripper.open_time_s / factor + 5.0, opening_m=width)


class ClosedLoop:
    """Runs a timed plan chunk by chunk with looks at the checkpoints; `look(n)` gives a FrameSource of now."""

    def __init__(self, cell: Cell, driver, executor: PlanExecutor, look: Callable[[int], FrameSource],
                 X_AB: np.ndarray, emit: Callable[..., None], runlog=None, tol: LoopTolerances = LoopTolerances(),
                 time_limit_s: float | None = None) -> None:
        self.cell, self.driver, self.executor, self.look = cell, driver, executor, look
        self.X_AB, self.emit, self.runlog, self.tol, self.time_limit_s = X_AB, emit, runlog, tol, time_limit_s
        self.replans: list[dict] = []
        self.looks: list[dict] = []

    def _log(self, obj: dict) -> None:
        if self.runlog is not None:
            self.runlog.json(CLOSED_LOOP_TOPIC, obj, schema_name="assembly_cell.ClosedLoopEvent")

    def run(self, plan: PlanResult, timed: TimedPlan) -> LoopOutcome:
        """Execute with checkpoints; re-plans at most tol.max_replans times."""
        total = RunReport(RunStatus.DONE, "")
        while True:
            steps = plan_steps(timed)
            restarted = False
            for ch in chunks(plan, timed):
                if ch.end > ch.start:
                    self.executor.open_widths = open_widths(plan, steps, ch.start, ch.end)
                    self.executor.preshapes = preshapes(self.cell, plan, steps, ch.start, ch.end)
                    rep = self.executor.run(_sub_plan(timed, steps, ch.start, ch.end))
                    total.steps += rep.steps
                    total.states_at_gripper += rep.states_at_gripper
                    if not rep.ok:
                        total.status, total.message, total.failed_step = rep.status, rep.message, rep.failed_step
                        return self._end(rep.status.value, "execute", rep.message, plan, total)
                if ch.before == "pick":
                    why = self._check_pick(plan, ch.segment)
                    if why is not None:
                        if len(self.replans) >= self.tol.max_replans:
                            return self._end("failed", "replan", f"{why}; {self.tol.max_replans} re-plans already "
                                             "made, giving up", plan, total)
                        new = self._replan(why)
                        if isinstance(new, str):
                            return self._end("failed", "replan", new, plan, total)
                        plan, timed = new
                        restarted = True
                        break
                elif ch.before in ("lift", "handover"):
                    why = self._check_hand(plan, ch.segment, ch.before)
                    if why is not None:
                        return self._end("slipped", ch.before, why, plan, total)
            if not restarted:
                break
        total.message = f"executed {len(total.steps)} steps, {len(self.replans)} re-plan(s)"
        return self._verify(plan, total)

    def _end(self, status: str, stage: str, message: str, plan, report) -> LoopOutcome:
        self.emit("abort", f"{stage}: {message}", failed_stage=stage, status=status)
        return LoopOutcome(status, stage, message, plan, report, self.replans, self.looks)

    # ---- looks -------------------------------------------------------------------------------------------------
    def _look_on_table(self, n: int = LOOK_FRAMES) -> dict[str, np.ndarray | None]:
        """Each part's pose X_WP lying on the table (snapped to a stable placement), None where not found."""
        from cell.vision import perceive

        found = perceive(self.cell, self.look(n), max_frames=n)
        return {n: None if p.X_WP is None else np.asarray(p.X_WP) for n, p in found.items()}

    def _look_raw(self, n: int = LOOK_FRAMES) -> tuple[list[dict], np.ndarray]:
        """Per frame, each part's pose estimate X_CP (not snapped to the table), and X_WC."""
        from cell.vision import Vision

        vision = Vision.of(self.cell)
        det, est = vision.detector(), vision.estimator()
        out = []
        with self.look(n) as src:
            for frame in src.frames():
                out.append(est.estimate(det.detect(frame.image)))
        return out, vision.X_WC

    def _check_pick(self, plan: PlanResult, segment: int) -> str | None:
        """Why the parts at rest are not where the plan expects them before this pick, or None."""
        seg = plan.segments[segment]
        expected = expected_rest_poses(self.cell, plan, segment)
        seen = self._look_on_table()
        record = {"checkpoint": "pick", "part": seg.part, "arm": seg.arm.value, "segment": segment, "parts": {}}
        why = None
        for name, X_exp in expected.items():
            X = seen.get(name)
            if X is None:
                record["parts"][name] = {"found": False}
                why = why or f"{name} not seen on the table before the {seg.arm.value} arm picks {seg.part}"
                continue
            dt, dr = pose_error(X_exp, X)
            record["parts"][name] = {"found": True, "error_mm": round(1000 * dt, 2), "error_deg": round(dr, 2),
                                     "X_WP": X.tolist()}
            if dt > self.tol.pick_m or dr > self.tol.pick_deg:
                why = why or (f"{name} is {1000 * dt:.1f} mm / {dr:.1f} deg from where the plan expects it "
                              f"(tolerance {1000 * self.tol.pick_m:.0f} mm / {self.tol.pick_deg:.0f} deg)")
        record["replan"] = why is not None
        self.looks.append(record)
        self._log(record)
        self._seen = seen
        self.emit("perceive", f"before picking {seg.part}: " + ", ".join(
            f"{n} {v['error_mm']} mm / {v['error_deg']} deg" if v["found"] else f"{n} not found"
            for n, v in record["parts"].items()), look=record)
        return why

    def _check_hand(self, plan: PlanResult, segment: int, checkpoint: str = "lift") -> str | None:
        """Why the part is not in the hand where segment's grasp puts it, or None; checkpoint "lift" (segment: the
        lift) or "handover" (segment: the taker's take, looked at once the giver has let go and backed off)."""
        seg = plan.segments[segment]
        after = (f"the lift by the {seg.arm.value} arm" if checkpoint == "lift" else
                 f"the hand-over to the {seg.arm.value} arm")
        q = self._q_now()
        X_exp = self.cell.robot.fk_tcp(seg.arm, q) @ seg.X_GP
        per_frame, X_WC = self._look_raw()
        poses = [X_WC @ f[seg.part].X_CP for f in per_frame if seg.part in f and f[seg.part].found]
        record = {"checkpoint": checkpoint, "part": seg.part, "arm": seg.arm.value, "segment": segment}
        if not poses:       # the hand may hide its markers: the part on the table means the grasp failed
            on_table = self._look_on_table().get(seg.part)
            record["seen_in_hand"] = False
            why = None if on_table is None else (
                f"grasp slipped: after {after} {seg.part} is {'still ' * (checkpoint == 'lift')}on the table at "
                f"({on_table[0, 3]:.3f}, {on_table[1, 3]:.3f})")
        else:
            errs = [pose_error(X_exp, X) for X in poses]
            dt, dr = float(np.median([e[0] for e in errs])), float(np.median([e[1] for e in errs]))
            record.update(error_mm=round(1000 * dt, 2), error_deg=round(dr, 2))
            why = None
            if dt > self.tol.hand_m or dr > self.tol.hand_deg:
                why = (f"grasp slipped: after {after} {seg.part} is {1000 * dt:.1f} mm / {dr:.1f} deg from "
                       f"where the {seg.arm.value} hand should hold it (tolerance {1000 * self.tol.hand_m:.0f} mm / "
                       f"{self.tol.hand_deg:.0f} deg)")
        record["slipped"] = why is not None
        self.looks.append(record)
        self._log(record)
        held = (f"{seg.part} is in the {seg.arm.value} hand ({record.get('error_mm')} mm / "
                f"{record.get('error_deg')} deg)" if poses else
                f"{seg.part} not seen in the {seg.arm.value} hand (markers hidden) nor on the table: taken as held")
        self.emit("perceive", why or held, look=record)
        return why

    def _q_now(self) -> np.ndarray:
        state = self.driver.state()
        return self.cell.robot.q_from_named(dict(zip(state.names, state.positions.tolist())), base=self.cell.q_rest)

    def _replan(self, why: str):
        """A new timed, checked plan from where the robot stands and the parts are seen; or why there is none."""
        seen = self._seen
        missing = [n for n, X in seen.items() if X is None]
        if missing:
            return f"cannot re-plan: {missing} not seen"
        self.emit("plan", f"re-planning: {why}")
        t = time.perf_counter()
        q = self._q_now()
        try:
            plan = plan_cell(self.cell, initial_poses=seen, X_AB=self.X_AB, time_limit_s=self.time_limit_s,
                             q_start=q)
        except PlannerError as exc:
            return f"re-plan after '{why}' failed: {exc}"
        record = {"reason": why, "status": plan.status.value, "planning_s": round(time.perf_counter() - t, 3),
                  "plan_reason": plan.reason, "initial_poses": {n: X.tolist() for n, X in seen.items()}}
        self.replans.append(record)
        self._log({"replan": record})
        if not plan.solved:
            return f"re-plan after '{why}' failed: {plan.status.value}: {plan.reason}"
        try:
            timed, check = time_and_check(self.cell, plan, check=True)
        except PlannerError as exc:       # TimingError included
            return f"re-plan after '{why}' could not be timed: {exc}"
        if not check.ok:
            return "re-plan failed the check: " + "; ".join(str(v) for v in check.violations[:3])
        self.emit("plan", f"re-planned in {record['planning_s']} s: {plan.reason}")
        return plan, timed

    def _verify(self, plan: PlanResult, report: RunReport) -> LoopOutcome:
        """Measure the assembled pair's relative pose with the camera against X_AB: the base as it lies on the
        table (snapped to its placement, like every look before a pick), the other part from its markers."""
        from perception.errors import PerceptionError
        from perception.parts import fuse_poses

        a, b = self.cell.part_names
        base, other = plan.base, b if plan.base == a else a
        X_W_base = self._look_on_table(VERIFY_FRAMES).get(base)
        per_frame, X_WC = self._look_raw(VERIFY_FRAMES)
        raw = [X_WC @ f[other].X_CP for f in per_frame if other in f and f[other].found]
        if X_W_base is None or not raw:
            missing = [n for n, ok in ((base, X_W_base is not None), (other, bool(raw))) if not ok]
            return self._end("failed", "verify", f"assembled pair not measured: {missing} not seen", plan, report)
        try:
            X_W_other = fuse_poses(np.array(raw)).X
        except PerceptionError as exc:
            return self._end("failed", "verify", f"assembled pair not measured: {exc}", plan, report)
        X_WA, X_WB = (X_W_base, X_W_other) if base == a else (X_W_other, X_W_base)
        X_AB_seen = np.linalg.inv(X_WA) @ X_WB
        # A marker pose is least certain along the camera's line of sight (its height error, ~2 mm here, comes
        # with a horizontal one). Within SIGHT_FIX_M of the taught height, B is slid along the line of sight to
        # that height; farther off (a part stuck on the rim, not seated) the raw measurement stands.
        up_A = X_WA[:3, :3].T @ np.array([0.0, 0.0, 1.0 if base == a else -1.0])       # B away from A
        ray_A = X_WA[:3, :3].T @ (X_W_other[:3, 3] - X_WC[:3, 3])
        ray_A /= np.linalg.norm(ray_A)
        dh = float(up_A @ (self.X_AB[:3, 3] - X_AB_seen[:3, 3]))
        if abs(dh) <= SIGHT_FIX_M and abs(up_A @ ray_A) > 0.3:
            X_AB_seen = X_AB_seen.copy()
            X_AB_seen[:3, 3] += dh / float(up_A @ ray_A) * ray_A
        dt, dr = pose_error(self.X_AB, X_AB_seen)
        d_A = X_AB_seen[:3, 3] - self.X_AB[:3, 3]
        ok = dt <= self.tol.assembled_m and dr <= self.tol.assembled_deg
        status = "assembled" if ok else "assembled_out_of_tolerance"
        message = (f"{status}: {b} in {a} {1000 * dt:.2f} mm / {dr:.2f} deg from X_AB (tolerance "
                   f"{1000 * self.tol.assembled_m:.0f} mm / {self.tol.assembled_deg:.0f} deg); {report.message}")
        self._log({"checkpoint": "assembled", "error_mm": round(1000 * dt, 3), "error_deg": round(dr, 3),
                   "error_xyz_A_mm": np.round(1000 * d_A, 3).tolist(), "status": status,
                   "X_AB_seen": X_AB_seen.tolist()})
        self.emit("perceive", message, error_xyz_A_mm=np.round(1000 * d_A, 3).tolist())
        return LoopOutcome(status, "verify", message, plan, report, self.replans, self.looks, X_AB_seen, dt, dr)
