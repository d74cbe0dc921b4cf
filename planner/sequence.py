"""The sequence search for N parts, one level above the two-part search of `planner.integrated`.

`plan_sequence(problem, options) -> PlanResult`. The sequence level (`planner.disassembly`) gives the executable
(order, base placement) pairs, ranked; they are tried lazily, best first. Each order is a chain of steps: step 1
is the two-part search with the base moving to its placement and the second part inserted (the other parts are
obstacles where they wait); every later step inserts one part into the subassembly standing at the assembly
position (the base is fixed at its goal, its parts are obstacles fixed together, the waiting parts too). A step
that fails rolls back to the next order; a step's outcome depends only on the placed set, the part and the base
placement, so it is remembered and shared between orders (a failure rejects every order needing it at once).
Frames: W robot base; the assembly frame is the first part's (`assembled_poses` = X_1P).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from planner.accessible import GraspAccessibility
from planner.assembly import Candidate, phase_two
from planner.collision import CollisionWorld
from planner.disassembly import (
    SequenceCandidate,
    SequenceLevel,
    SequenceSettings,
    assembly_sequences,
)
from planner.errors import PlannerError
from planner.grasps import GraspSet
from planner.handover_search import describe_arms
from planner.integrated import PlannerSession, plan_assembly
from planner.parts import PartModel
from planner.plan import PlanResult, PlanStatus, TraceEntry
from planner.problem import AssemblyProblem, PlannerOptions
from planner.robot import RobotModel
from planner.session import world_key

log = logging.getLogger(__name__)


@dataclass
class SequenceProblem:
    """Plain inputs for N parts: robot, world, the parts (the first one's frame is the assembly frame) with their
    free grasps, every part's assembled pose X_1P in that frame, the initial poses X_WP and the start."""

    robot: RobotModel
    world: CollisionWorld
    parts: dict[str, PartModel]
    grasps: dict[str, GraspSet]
    assembled_poses: dict[str, np.ndarray]
    initial_poses: dict[str, np.ndarray]
    q_start: np.ndarray
    table_height_m: float


@dataclass
class StepOutcome:
    """How one step went: ok, or why not; the step's plan when it worked."""

    ok: bool
    reason: str
    plan: PlanResult | None = None
    time_s: float = 0.0


StepPlanner = Callable[[SequenceCandidate, int], StepOutcome]


@dataclass
class OrderSearch:
    """What the lazy search over orders did: the solved order and its step plans, every order tried, the trace."""

    solved: SequenceCandidate | None = None
    plans: list[PlanResult] = field(default_factory=list)
    tried: list[dict] = field(default_factory=list)
    trace: list[TraceEntry] = field(default_factory=list)
    steps_planned: int = 0
    timed_out: bool = False


def search_orders(candidates: list[SequenceCandidate], plan_step: StepPlanner, deadline: float) -> OrderSearch:
    """Try the orders best first, step by step; a failing step rolls back to the next order.

    A step's outcome is remembered by (base, placement, placed parts, part): an order needing a step that already
    failed is rejected without planning, one sharing a solved step reuses its plan.
    """
    out = OrderSearch()
    memo: dict[tuple, StepOutcome] = {}
    for cand in candidates:
        if time.perf_counter() > deadline:
            out.timed_out = True
            break
        plans: list[PlanResult] | None = []
        why = ""
        for k, step in enumerate(cand.steps):
            key = (cand.base, cand.placement_id, frozenset(step.into), step.part)
            outcome = memo.get(key)
            if outcome is None:
                out.steps_planned += 1
                outcome = memo[key] = plan_step(cand, k)
            what = f"step {k + 1} (insert {step.part} into {{{', '.join(step.into)}}})"
            if not outcome.ok:
                why = f"{what}: {outcome.reason}"
                out.trace.append(TraceEntry(cand.base, cand.rank, step.part, None, "failed",
                                            f"order ({', '.join(cand.order)}): {why}"))
                plans = None
                break
            if outcome.plan is not None:
                out.trace.extend(dataclasses.replace(t, reason=f"{what}: {t.reason}") for t in outcome.plan.trace)
                plans.append(outcome.plan)
        out.tried.append({"rank": cand.rank, "order": list(cand.order), "base": cand.base,
                          "placement_id": cand.placement_id, "expected_regrasps": cand.expected_regrasps,
                          "outcome": "solved" if plans is not None else "failed", "reason": why})
        if plans is not None:
            out.solved, out.plans = cand, plans
            break
    return out


def sequence_settings(options: PlannerOptions) -> SequenceSettings:
    """The sequence level's settings from the integrated planner's options."""
    return SequenceSettings(assembly_xy_m=options.assembly_xy_m, stability_ratio=options.stability_ratio)


def _validate(p: SequenceProblem) -> None:
    names = list(p.parts)
    if len(names) < 2:
        raise PlannerError(f"need at least two parts; got {names}")
    for what, d in (("grasps", p.grasps), ("assembled_poses", p.assembled_poses), ("initial_poses", p.initial_poses)):
        missing = [n for n in names if n not in d]
        if missing:
            raise PlannerError(f"{what} missing for part(s) {missing}; parts {names}")
    empty = [n for n in names if p.grasps[n] is None or len(p.grasps[n]) == 0]
    if empty:
        raise PlannerError(f"part(s) {empty} have no free grasps; plan grasps for every part first")
    if not np.allclose(np.asarray(p.assembled_poses[names[0]], float), np.eye(4), atol=1e-9):
        raise PlannerError(f"the assembled pose of the first part {names[0]!r} must be the identity (it defines the "
                           f"assembly frame)")
    unknown = [n for n in names if n not in p.world.part_names]
    if unknown:
        raise PlannerError(f"part(s) {unknown} are not in the collision world; its parts: {p.world.part_names}")


def plan_sequence(problem: SequenceProblem, options: PlannerOptions = PlannerOptions(),
                  session: PlannerSession | None = None, level: SequenceLevel | None = None) -> PlanResult:
    """Plan the assembly order, the base and its placement, and every motion to assemble N parts.

    The result is an ordinary `PlanResult` (segments of every step in order) with `sequence` telling the order,
    the steps and every order tried or rejected with its reason.
    """
    t0 = time.perf_counter()
    p = problem
    result = PlanResult(PlanStatus.INFEASIBLE, joint_names=p.robot.joint_names, q_start=p.q_start, seed=options.seed,
                        initial_poses={k: np.asarray(v) for k, v in p.initial_poses.items()})
    try:
        _validate(p)
        if level is None:
            level = assembly_sequences(p.parts, p.assembled_poses, p.world, sequence_settings(options),
                                       initial_poses=p.initial_poses)
    except PlannerError as exc:
        result.status, result.reason = PlanStatus.INVALID_INPUT, str(exc)
        return result
    t_level = time.perf_counter() - t0
    session = session if session is not None else PlannerSession()
    deadline = t0 + options.time_limit_s
    found = search_orders(level.candidates, lambda cand, k: plan_step(p, options, session, deadline, cand, k),
                          deadline)
    result.trace = [TraceEntry(r.base, None, None, None, "rejected",
                               f"order ({', '.join(r.order)}), placement {r.placement_id}: {r.reason}")
                    for r in level.rejected] + found.trace
    result.sequence = {
        "order": None, "assembled_poses": {k: np.asarray(v).tolist() for k, v in p.assembled_poses.items()},
        "candidates": level.report()["candidates"], "rejected": [r.to_dict() for r in level.rejected],
        "tried": found.tried, "orders_tried": len(found.tried), "steps_planned": found.steps_planned,
        "steps": []}
    result.timings_s = {"sequence_level": t_level, "total": time.perf_counter() - t0}
    if found.solved is None:
        if found.timed_out or time.perf_counter() > deadline:
            result.status = PlanStatus.TIMEOUT
            result.reason = f"time limit {options.time_limit_s:g} s reached after {len(found.tried)} order(s) tried"
        else:
            result.reason = (f"no plan: {len(level.candidates)} executable order(s) of {len(p.parts)} parts, "
                             f"{len(level.rejected)} rejected by the sequence level"
                             + (f"; last failure: {found.tried[-1]['reason']}" if found.tried else ""))
        return result
    _merge(result, found.solved, found.plans)
    result.timings_s["total"] = time.perf_counter() - t0
    return result


def _merge(result: PlanResult, cand: SequenceCandidate, plans: list[PlanResult]) -> None:
    """One plan from the steps' plans: segments in order, every part's plan, final poses, statistics."""
    result.status = PlanStatus.SOLVED
    result.base, result.base_placement_id, result.candidate_index = cand.base, cand.placement_id, cand.rank
    for step_plan in plans:
        result.parts.update(step_plan.parts)
        result.segments += step_plan.segments
        result.final_poses.update(step_plan.final_poses)
    for key in ("motion_queries", "graph_searches"):
        result.stats[key] = sum(sp.stats.get(key, 0) for sp in plans)
    result.stats["motion_time_s"] = sum(sp.stats.get("motion_time_s", 0.0) for sp in plans)
    result.timings_s["steps"] = [sp.timings_s.get("total", 0.0) for sp in plans]
    result.sequence["order"] = list(cand.order)
    result.sequence["steps"] = [{"part": s.part, "into": list(s.into)} for s in cand.steps]
    result.reason = (f"order ({', '.join(cand.order)}), base {cand.base} in placement {cand.placement_id} "
                     f"(rank {cand.rank}); " + ", ".join(f"{k}: {describe_arms(v)}, {v.regrasps} regrasp(s)"
                                                        for k, v in result.parts.items()))


def plan_step(p: SequenceProblem, o: PlannerOptions, session: PlannerSession, deadline: float,
               cand: SequenceCandidate, k: int) -> StepOutcome:
    """Step k of an order through the two-part search: the base moves in step 0 only."""
    t = time.perf_counter()
    step = cand.steps[k]
    remaining = max(0.05, deadline - t)
    if deadline - t <= 0:
        return StepOutcome(False, "time limit reached")
    base, part = cand.base, step.part
    X_W1 = cand.X_WB @ np.linalg.inv(np.asarray(p.assembled_poses[base]))
    final = {n: X_W1 @ np.asarray(p.assembled_poses[n]) for n in cand.order}
    placed = set(step.into)
    waiting = {n: np.asarray(p.initial_poses[n]) for n in p.parts if n not in placed and n != part}
    fixed = {**waiting, **{n: final[n] for n in placed if n != base or k > 0}}
    base_moves = k == 0
    X_AB = np.linalg.inv(final[base]) @ final[part]
    X_WBr = final[part].copy()
    X_WBr[2, 3] += o.retract_distance_m
    c = Candidate(index=cand.rank, base=base, other=part, placement_id=cand.placement_id, X_WA=final[base],
                  X_WB=final[part], X_WB_retracted=X_WBr,
                  checks={"collision_free": True, "stable": True, "retractable": True})
    access = _access(p, o, session)
    obstacles = {n: X for n, X in fixed.items() if n != base}
    phase_two(c, {base: p.grasps[base], part: p.grasps[part]}, access, obstacles=obstacles, base_moves=base_moves)
    if not c.accepted:
        return StepOutcome(False, c.reason.value.replace("_", " "), time_s=time.perf_counter() - t)
    step_problem = AssemblyProblem(
        robot=p.robot, world=p.world, parts={base: p.parts[base], part: p.parts[part]},
        grasps={base: p.grasps[base], part: p.grasps[part]}, X_AB=X_AB,
        initial_poses={base: np.asarray(p.initial_poses[base]) if base_moves else final[base],
                       part: np.asarray(p.initial_poses[part])},
        q_start=p.q_start, table_height_m=p.table_height_m, fixed_parts=fixed)
    plan = plan_assembly(step_problem, dataclasses.replace(o, time_limit_s=remaining), session, [c])
    dt = time.perf_counter() - t
    log.info("sequence %s step %d (%s): %s in %.2f s", cand.order, k + 1, part, plan.status.value, dt)
    if not plan.solved:
        return StepOutcome(False, f"{plan.status.value}: {plan.reason}", time_s=dt)
    return StepOutcome(True, "", plan, dt)


def _access(p: SequenceProblem, o: PlannerOptions, session: PlannerSession) -> GraspAccessibility:
    """The session's accessibility tester (the same key the two-part search uses, so both share it)."""
    return session.tester(p.world, world_key(p.world), p.q_start, o.access_settings())
