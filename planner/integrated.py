"""The integrated search of Fig. 7: candidates → regrasp graphs → motions, rolling back on failure.

`plan_assembly(problem, options) -> PlanResult`. For each accepted assembly candidate (base A's placements first,
then base B's), the base is moved from its initial pose to its goal through its regrasp graph, then the second
part from its initial pose to the retracted pose and down the insertion line. Each graph is searched with
Dijkstra; the motions along the best path are planned lazily, and an edge or node whose motion fails is removed
before searching again. A graph that disconnects moves on to the other arm, then to the next candidate, then to
the other base. Intermediate placements are added to a graph only when the start and goal layers do not connect
directly, a chunk of poses at a time (most stable placement first) and first with just the grasps usable at the
start or the goal (the ones a single regrasp can use); motion failures already found stay removed when the graph
is rebuilt with more layers. A `PlannerSession` passed in keeps the assembly level and the accessible-grasp sets
between calls (nothing is cached at module scope).

A part one arm can move is still compared with the cheapest path through a hand-over between the arms on the
part's two-arm graph (`planner.handover_search`), and the cheaper is planned; a part no arm can move alone goes to
the hand-over search after every candidate was tried with one arm per part (candidates that cannot work that way
even with every motion assumed possible are skipped in that first pass).

For the N-part sequence search (`planner.sequence`) one step is this search on given candidates, with the parts
that do not move (`AssemblyProblem.fixed_parts`) as obstacles; a base among them already stands at its goal.

The inputs live in `planner.problem`, the session caches in `planner.session` and the motions along one graph path
in `planner.realize`; the names the cell and the tests use are re-exported here.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from planner.accessible import AccessibleGrasps, GraspAccessibility
from planner.assembly import AssemblyLevelResult, Candidate, plan_assembly_level
from planner.assembly_report import build_report
from planner.checks import check_configuration, check_pose
from planner.errors import PlannerError
from planner.feasibility import (
    Blocker, arm_reach, candidate_links, intermediate_in_reach, level_blocker, summarize_failures, unreachable_start,
)
from planner.grasps import GraspSet
from planner.handover_search import HandoverSearch, describe_arms
from planner.motion import MotionOptions, configure_ompl
from planner.placements import PlacementError, intermediate_placements, stable_placements
from planner.plan import PlanResult, PlanStatus, TraceEntry, intermediate_name
from planner.problem import AssemblyProblem, PlannerOptions
from planner.realize import MotionFailed, PathRealizer, grasp_of, hold_of
from planner.regrasp import Layer, LayerKind, RegraspGraph
from planner.robot import Arm
from planner.session import AccessibleRows, PlannerSession, digest, grasps_digest, part_digest, world_key

__all__ = ["AssemblyProblem", "PlannerOptions", "PlannerSession", "plan_assembly"]

log = logging.getLogger(__name__)

class _Timeout(Exception):
    pass


def subset(grasps: GraspSet, ids: np.ndarray) -> GraspSet:
    """The grasps with the given ids, in their original order."""
    keep = np.isin(grasps.ids, ids)
    return GraspSet(grasps.ids[keep], grasps.X_PG[keep], grasps.p0[keep], grasps.p1[keep], grasps.widths[keep],
                    grasps.scores[keep])


class _Planner:
    def __init__(self, problem: AssemblyProblem, options: PlannerOptions, session: PlannerSession | None = None,
                 candidates: list[Candidate] | None = None):
        self.p, self.o = problem, options
        self.candidates = candidates
        self.robot = problem.robot
        self.session = session if session is not None else PlannerSession()
        self.t0 = time.perf_counter()
        self.deadline = self.t0 + options.time_limit_s
        self.trace: list[TraceEntry] = []
        self.stats = {"motion_queries": 0, "motion_time_s": 0.0, "motion_times_s": [], "graph_searches": 0,
                      "accessible_cache_hits": 0, "accessible_cache_misses": 0}
        self.ws = problem.world.workspace()
        self.timings = {"assembly_level": 0.0, "start_layers": 0.0, "intermediate_layers": 0.0}
        self._grasp_keys = {name: grasps_digest(g) for name, g in problem.grasps.items()}
        self.world_key = world_key(problem.world)     # content key of the world in every session cache key
        self.realizer = PathRealizer(self.robot, self.ws, options, self._motion_options, self._timed,
                                     self._roadmap if options.roadmap is not None else None,
                                     self.session.kinematics, self.session.scene_answers(self.world_key))
        self._reach_context: str | None = None
        self._one_arm_tries: dict[tuple, dict[Arm, tuple[dict, list]]] = {}   # per (base, candidate, part)
        self._one_arm_results: dict[tuple, tuple | None] = {}   # one-arm answers (+ path cost), reused by pass 2
        self._handover_results: dict[tuple, tuple | None] = {}   # two-arm answers by the same key
        self._handover_pass = False
        self._handovers = HandoverSearch(self)
        self._access: GraspAccessibility | None = None

    @property
    def access(self) -> GraspAccessibility:
        """The session's accessibility tester for this world and start configuration (made on first use)."""
        if self._access is None:
            self._access = self.session.tester(self.p.world, self.world_key, self.p.q_start, self.o.access_settings())
        return self._access

    def _accessible(self, part: str, X_WP: np.ndarray, grasps: GraspSet, others: dict[str, np.ndarray],
                    grasps_key: str, only_ids: np.ndarray | None = None) -> AccessibleGrasps:
        """`GraspAccessibility.accessible` through the session cache (same part, pose, grasps, others), from the
        part's reach table at X_WP (session, then disk) so that only the other parts are checked again."""
        key = PlannerSession.accessible_key(self.world_key, part, X_WP, self.p.q_start, grasps_key, only_ids,
                                            self.o.approach_distance_m, others)
        hit = self.session.accessible.get(key)
        if hit is None:
            self.stats["accessible_cache_misses"] += 1
            reach = self._reach_table(part, X_WP, grasps, grasps_key)
            hit = self.session.remember(key, self.access.accessible(part, X_WP, grasps, others, reach=reach,
                                                                    only_ids=only_ids))
            if reach.dirty and self.p.reach_cache is not None:
                self.p.reach_cache.store(self._reach_disk_key(part, X_WP, grasps), reach)
        else:
            self.stats["accessible_cache_hits"] += 1
        return hit

    def _accessible_subset(self, part: str, X_WP: np.ndarray, grasps: GraspSet, others: dict[str, np.ndarray],
                           grasps_key: str, only_ids: np.ndarray | None = None) -> AccessibleGrasps:
        """`_accessible` for a grasp subset (an intermediate layer's tier), testing only the grasps no earlier
        subset at this pose among these other parts tested (`AccessibleRows`); its `removed` counts stay empty."""
        key = PlannerSession.accessible_key(self.world_key, part, X_WP, self.p.q_start, grasps_key, None,
                                            self.o.approach_distance_m, others)
        rows = self.session.accessible_rows.get(key)
        if rows is None:
            rows = AccessibleRows(len(grasps), self.robot.nq, tuple(self.access.settings.arms))
            self.session.accessible_rows[key] = rows
        offered = np.ones(len(grasps), bool) if only_ids is None else np.isin(grasps.ids, only_ids)
        todo = offered & ~rows.decided
        if todo.any():
            self.stats["accessible_cache_misses"] += 1
            reach = self._reach_table(part, X_WP, grasps, grasps_key)
            rows.record(todo, self.access.accessible(part, X_WP, grasps, others, reach=reach,
                                                     only_ids=grasps.ids[todo]), grasps)
            if reach.dirty and self.p.reach_cache is not None:
                self.p.reach_cache.store(self._reach_disk_key(part, X_WP, grasps), reach)
        else:
            self.stats["accessible_cache_hits"] += 1
        return rows.answer(part, X_WP, offered, grasps)

    def _reach_table(self, part: str, X_WP: np.ndarray, grasps: GraspSet, grasps_key: str):
        """The part's reach table at X_WP for `grasps`: from the session, else the disk cache, else a new one."""
        key = PlannerSession.reach_key(self.world_key, part, X_WP, self.p.q_start, grasps_key,
                                       self.o.approach_distance_m)
        table = self.session.reach.get(key)
        if table is None and self.p.reach_cache is not None:
            table = self.p.reach_cache.load(self._reach_disk_key(part, X_WP, grasps), part, self.access.settings.arms,
                                            len(grasps), self.robot.nq)
        if table is None:
            table = self.access.reach_table(part, X_WP, grasps)
        return self.session.remember_reach(key, table)

    def _reach_disk_key(self, part: str, X_WP: np.ndarray, grasps: GraspSet) -> str:
        from planner.reach_cache import reach_context_key, reach_key

        if self._reach_context is None:
            self._reach_context = reach_context_key(self.access)
        return reach_key(self._reach_context, part, self.p.parts[part].content_hash, X_WP, grasps, True)

    def _roadmap(self, arm: Arm):
        """The arm's roadmap of the static cell (the other arm at the start configuration): session, disk, or new."""
        from planner.reach_cache import roadmap_key
        from planner.roadmap import build_roadmap

        settings = dataclasses.replace(self.o.roadmap, seed=self.o.seed)
        key = (self.world_key, arm, digest(self.p.q_start), settings)
        roadmap = self.session.roadmaps.get(key)
        if roadmap is None:
            t = time.perf_counter()
            cache, disk_key = self.p.reach_cache, None
            if cache is not None:
                disk_key = roadmap_key(self.p.world, arm, self.p.q_start, settings)
                roadmap = cache.load_roadmap(disk_key)
            if roadmap is None:
                roadmap = build_roadmap(self.p.world.workspace(), arm, self.p.q_start, settings)
                if cache is not None:
                    cache.store_roadmap(disk_key, roadmap)
            self.session.roadmaps[key] = roadmap
            self.timings["roadmaps"] = self.timings.get("roadmaps", 0.0) + time.perf_counter() - t
        return roadmap

    def _stable_placements(self, part: str) -> list:
        """The part's stable placements; none (a part that cannot rest on any face) means it is not a base and
        gets no intermediate placements."""
        key = (part, part_digest(self.p.parts[part]), self.o.stability_ratio)
        if key not in self.session.placements:
            try:
                found = stable_placements(self.p.parts[part], ratio=self.o.stability_ratio)
            except PlacementError:
                found = []
            self.session.placements[key] = found
        return self.session.placements[key]

    def _assembly_level(self):
        """The assembly level (phases 1 and 2), from the session (or the problem's disk cache) when the same inputs
        were planned before."""
        p, o = self.p, self.o
        settings = o.assembly_settings(p.q_start)
        key = PlannerSession.level_key(self.world_key, p.parts, self._grasp_keys, p.X_AB, p.q_start, o.assembly_xy_m,
                                       o.retract_distance_m, o.stability_ratio, self.access.settings)
        level = self.session.levels.get(key)
        if level is None:
            self.session.misses["assembly_level"] += 1
            level = plan_assembly_level(p.parts, p.X_AB, self.robot, p.world, p.grasps, settings, access=self.access,
                                        cache=p.level_cache)
            self.session.levels[key] = level
        else:
            self.session.hits["assembly_level"] += 1
        return level

    # -- helpers ----------------------------------------------------------------------------------------------
    def _check_time(self) -> None:
        if time.perf_counter() > self.deadline:
            raise _Timeout()

    def _note(self, base, cand, part, arm, outcome, reason=""):
        self.trace.append(TraceEntry(base, cand, part, None if arm is None else arm.value, outcome, reason))
        log.info("%s / cand %s / %s / %s: %s %s", base, cand, part, arm, outcome, reason)

    def _motion_options(self) -> MotionOptions:
        remaining = max(0.05, self.deadline - time.perf_counter())
        m = self.o.motion
        return MotionOptions(time_limit_s=min(m.time_limit_s, remaining), clearance_m=m.clearance_m,
                             resolution=m.resolution, dense_step_rad=m.dense_step_rad,
                             range_rad=m.range_rad, replans=m.replans,
                             try_straight=m.try_straight, seed=self.o.seed)

    def _timed(self, result):
        self.stats["motion_queries"] += 1
        self.stats["motion_time_s"] += result.planning_time_s
        self.stats["motion_times_s"].append(result.planning_time_s)
        return result

    # -- top level --------------------------------------------------------------------------------------------
    def run(self) -> PlanResult:
        """The plan; bad input found at any stage (a PlannerError) is an INVALID_INPUT result, never raised."""
        p = self.p
        result = PlanResult(PlanStatus.INFEASIBLE, joint_names=self.robot.joint_names, X_AB=p.X_AB,
                            q_start=p.q_start, seed=self.o.seed,
                            initial_poses={k: np.asarray(v) for k, v in p.initial_poses.items()})
        try:
            self._validate()
            return self._plan(result)
        except PlannerError as exc:   # e.g. an X_AB that makes the parts interpenetrate, a grasp that is no pose
            result.status, result.reason = PlanStatus.INVALID_INPUT, str(exc)
            self.timings["total"] = time.perf_counter() - self.t0
            result.trace, result.timings_s = self.trace, self.timings
            return result

    def _plan(self, result: PlanResult) -> PlanResult:
        p = self.p
        configure_ompl(self.o.seed)
        notes = [f"{n} has no stable placement: it is not a base and gets no intermediate placements"
                 for n in p.parts if not self._stable_placements(n)]
        # the fast pre-checks are for a plain two-part problem; a sequence step (fixed parts) goes to the search
        step = bool(getattr(p, "fixed_parts", None))
        blocker = None if step else self._grasp_and_reach_blocker()
        if blocker is not None:
            return self._infeasible(result, blocker, notes)
        t = time.perf_counter()
        level = (self._assembly_level() if self.candidates is None
                 else AssemblyLevelResult(self.candidates, build_report(self.candidates)))
        self.timings["assembly_level"] = time.perf_counter() - t
        result.stats["candidates"] = level.report
        for c in level.candidates:
            if not c.accepted:
                self._note(c.base, c.index, None, None, "rejected", f"{c.reason.value} {c.detail}".strip())
        if not level.accepted:
            return self._infeasible(result, level_blocker(level, list(p.parts)), notes)
        blocker = None if step else self._graph_blocker(level.accepted)
        if blocker is not None:
            return self._infeasible(result, blocker, notes)
        t = time.perf_counter()
        try:
            # every candidate with each part moved by one arm (or by a hand-over when that is cheaper on the part's
            # two-arm graph) first, then again with hand-overs for the parts no arm could move alone
            for handover_pass in (False, True):
                self._handover_pass = handover_pass
                solved = next((c for c in level.accepted if self._try_candidate(c, result)), None)
                if solved is not None:
                    c = solved
                    result.status = PlanStatus.SOLVED
                    result.reason = (f"base {c.base} in placement {c.placement_id} (candidate {c.index}); "
                                     + ", ".join(f"{k}: {describe_arms(v)}, {v.regrasps} regrasp(s)"
                                                 for k, v in result.parts.items()))
                    break
            else:
                accepted = len(level.accepted)
                why = summarize_failures(self.trace)
                result.reason = (f"no plan: {len(level.candidates)} candidates, {accepted} passed the assembly level"
                                 + (f"; every one failed in the search: {why}" if why else "")
                                 + self._handovers.needed_reason())
        except _Timeout:
            result.status = PlanStatus.TIMEOUT
            why = summarize_failures(self.trace)
            last = next((t for t in reversed(self.trace) if t.part is not None), None)
            result.reason = (f"time limit {self.o.time_limit_s:g} s reached after {self.stats['motion_queries']} "
                             f"motion queries and {self.stats['graph_searches']} graph searches"
                             + (f"; failures so far: {why}" if why else "")
                             + (f"; last step: {last.part} ({last.arm} arm) {last.outcome} {last.reason}".rstrip()
                                if last is not None else ""))
        if notes:
            result.reason += "; " + "; ".join(notes)
        self.timings["search_and_motion"] = time.perf_counter() - t
        self.timings["motion"] = self.stats["motion_time_s"]
        self.timings["total"] = time.perf_counter() - self.t0
        result.trace, result.timings_s = self.trace, self.timings
        times = np.array(self.stats["motion_times_s"]) if self.stats["motion_times_s"] else np.zeros(1)
        result.stats.update(self.stats, motion_median_s=float(np.median(times)),
                            motion_p95_s=float(np.percentile(times, 95)))
        return result

    # -- fast infeasibility (before any motion) --------------------------------------------------------------
    def _infeasible(self, result: PlanResult, blocker: Blocker, notes: list[str]) -> PlanResult:
        result.status, result.reason, result.blocker = PlanStatus.INFEASIBLE, blocker.text, blocker.to_dict()
        if notes:
            result.reason += "; " + "; ".join(notes)
        self._note(None, None, blocker.part, None, "infeasible", blocker.text)
        self.timings["total"] = time.perf_counter() - self.t0
        result.trace, result.timings_s = self.trace, self.timings
        return result

    def _reach(self) -> dict:
        if self.world_key not in self.session.arm_reach:
            self.session.arm_reach[self.world_key] = arm_reach(self.robot)
        return self.session.arm_reach[self.world_key]

    def _grasp_and_reach_blocker(self) -> Blocker | None:
        """A part with no grasp at all, or one no arm can grasp at its start pose even with the other part gone
        (optimistic: the other part may have moved away by then)."""
        p = self.p
        for name, g in p.grasps.items():
            if len(g) == 0:
                note = p.grasp_notes.get(name, "its grasp set is empty")
                return Blocker(name, "any", "stroke", f"{name}: no grasp fits the gripper: {note}")
        for name in p.parts:
            acc = self._accessible(name, p.initial_poses[name], p.grasps[name], {}, self._grasp_keys[name])
            if not any(len(acc.ids(a)) for a in self.o.arms):
                return unreachable_start(name, p.initial_poses[name], acc, p.grasps[name].X_PG, list(self.o.arms),
                                         self._reach())
        return None

    def _can_regrasp(self, part: str) -> dict[Arm, bool]:
        """Per arm: the part has a stable placement and some regrasp spot is within the arm's reach."""
        spots = np.asarray(self.o.regrasp_positions_xy_m, dtype=float).reshape(-1, 2)
        ok = bool(self._stable_placements(part))
        return {a: ok and intermediate_in_reach(spots, self.p.table_height_m, a, self._reach()) for a in self.o.arms}

    def _graph_blocker(self, accepted: list[Candidate]) -> Blocker | None:
        """None when the optimistic regrasp graphs (every motion assumed possible) link start and goal for both
        parts of some candidate; else the blocker of the part that fails most often."""
        p = self.p
        failed: list[tuple[str, str, dict]] = []
        handover_parts: set[str] = set()    # parts a hand-over would link (hand-overs are off)
        for c in accepted:
            if c.base_goal is None or c.insertion is None:
                return None           # not decidable here: leave it to the search
            bad = self._unlinked(c, self.o.handover, handover_parts)
            if bad is None:
                return None
            failed.append(bad)
        groups: dict[tuple[str, str], list[dict]] = {}
        for part, pose, info in failed:
            groups.setdefault((part, pose), []).append(info)
        bits = []
        for (part, pose), infos in groups.items():
            info = infos[0]
            arms = ", ".join(f"{a}: {v['start']} start / {v['goal']} {pose} grasps, {v['shared']} shared"
                             for a, v in info["grasps"].items())
            why = ("it has no stable placement to regrasp on" if not self._stable_placements(part) else
                   "no regrasp spot is within reach" if not any(info["regrasp_in_reach"].values()) else
                   "no arm has both a start and a goal grasp")
            bits.append(f"{part} from its start to its {pose} pose ({len(infos)} candidate(s)): no grasp of one arm "
                        f"works at both ({arms}) and {why}")
        (part, pose), infos = max(groups.items(), key=lambda kv: len(kv[1]))
        text = f"{part}: no regrasp path in any of {len(accepted)} candidate(s): " + "; ".join(bits)
        if handover_parts:
            text += (f"; a hand-over between the arms would connect the regrasp graph of "
                     f"{', '.join(sorted(handover_parts))} (hand-overs are off: planning.handover / "
                     f"PlannerOptions.handover)")
        return Blocker(part, pose, "regrasp_graph", text, [a.value for a in self.o.arms],
                       np.asarray(p.initial_poses[part]).tolist(), infos[0])

    def _unlinked(self, c: Candidate, handover: bool, handover_parts: set[str] | None = None) -> tuple | None:
        """(part, pose name, info) of the first part of `c` whose optimistic regrasp graph does not link its start
        and goal (every motion assumed possible; with `handover`, a hand-over joins any arm's start grasp to any
        arm's goal grasp), else None. Parts a hand-over would join go to `handover_parts` when `handover` is off."""
        p = self.p
        ids = lambda acc, arm: np.unique(acc.grasp_ids[[i for i, a in enumerate(acc.arms) if a == arm]])  # noqa: E731
        base_start = self._accessible(c.base, p.initial_poses[c.base], p.grasps[c.base],
                                      {c.other: p.initial_poses[c.other]}, self._grasp_keys[c.base])
        # the second part's start with the base gone: a superset of what the search can use
        other_start = self._accessible(c.other, p.initial_poses[c.other], p.grasps[c.other], {},
                                       self._grasp_keys[c.other])
        for part, pose, start, goal in ((c.base, "goal", base_start, c.base_goal),
                                        (c.other, "assembled", other_start, c.insertion)):
            s_ids = {a: ids(start, a) for a in self.o.arms}
            g_ids = {a: ids(goal, a) for a in self.o.arms}
            regrasp = self._can_regrasp(part)
            joinable = any(map(len, s_ids.values())) and any(map(len, g_ids.values()))
            if joinable and not handover and handover_parts is not None:
                handover_parts.add(part)
            if not (handover and joinable) and not candidate_links(s_ids, g_ids, regrasp):
                counts = {a.value: {"start": len(s_ids[a]), "goal": len(g_ids[a]),
                                    "shared": len(np.intersect1d(s_ids[a], g_ids[a]))} for a in self.o.arms}
                return part, pose, {"grasps": counts, "regrasp_in_reach": {a.value: v for a, v in regrasp.items()}}
        return None

    def _validate(self) -> None:
        p = self.p
        if list(p.parts) != list(p.grasps) or len(p.parts) != 2:
            raise PlannerError(f"need two parts with grasps in assembly order; parts {list(p.parts)}, "
                               f"grasps {list(p.grasps)}")
        missing = [name for name, g in p.grasps.items() if g is None]
        if missing:
            raise PlannerError(f"part(s) {missing} have no grasp set; plan grasps for every part first "
                               f"(planner.grasps.plan_grasps)")
        for name in p.parts:
            check_pose(p.initial_poses.get(name, np.full((4, 4), np.nan)), f"initial pose of part {name!r}")
        for name, X in p.fixed_parts.items():
            if name not in p.world.part_names:
                raise PlannerError(f"fixed part {name!r} must be a part of the collision world ({p.world.part_names})")
            check_pose(X, f"pose of fixed part {name!r}")
        if abs(p.table_height_m - p.world.table.height_m) > 1e-9:
            raise PlannerError(f"table_height_m = {p.table_height_m} m differs from the collision world's table "
                               f"({p.world.table.height_m} m); build both from the same cell file")
        check_pose(p.X_AB, "X_AB")
        check_configuration(p.q_start, self.robot.joint_names, "q_start", lower=self.robot.lower,
                            upper=self.robot.upper)

    def _try_candidate(self, c: Candidate, result: PlanResult) -> bool:
        p = self.p
        self._check_time()
        if (not self._handover_pass and not p.fixed_parts and c.base_goal is not None and c.insertion is not None
                and (bad := self._unlinked(c, handover=False)) is not None):
            # no motion is planned for a candidate one arm per part cannot solve even optimistically
            part, pose, info = bad
            arms = ", ".join(f"{a}: {v['start']} at the start, {v['goal']} at the {pose} pose, {v['shared']} shared"
                             for a, v in info["grasps"].items())
            spots = [a for a, ok in info["regrasp_in_reach"].items() if ok]
            self._note(c.base, c.index, part, None, "failed",
                       f"regrasp graph disconnected before any motion, for every arm alone ({arms} grasps; "
                       f"intermediate placements {'in reach of ' + ' and '.join(spots) if spots else 'none'})")
            return False
        q = p.q_start.copy()
        jaws = {arm: self.robot.gripper.max_opening_m for arm in Arm}   # both hands start open
        fixed = {k: np.asarray(v) for k, v in p.fixed_parts.items() if k not in (c.base, c.other)}
        parts: dict = {}
        base_segments: list = []
        if c.base in p.fixed_parts:     # a sequence step: the base (subassembly) already stands at its goal
            X_WA_final = np.asarray(p.fixed_parts[c.base])
        else:
            base_plan = self._plan_part(c, c.base, p.initial_poses[c.base], self._goal_layers(c, base=True),
                                        {**fixed, c.other: p.initial_poses[c.other]}, q, insertion=False, jaws=jaws)
            if base_plan is None:
                return False
            base_segments, parts[c.base], X_WA_final = base_plan
            # each arm keeps the opening it last had (it let go of the base with it) while the other part moves
            jaws = {**jaws, **{s.arm: s.opening_m for s in base_segments}}
        second = self._plan_part(c, c.other, p.initial_poses[c.other], self._goal_layers(c, base=False),
                                 {**fixed, c.base: _planned(X_WA_final, c.X_WA)}, q, insertion=True, jaws=jaws)
        if second is None:
            return False
        other_segments, parts[c.other], X_WB_final = second
        result.base, result.base_placement_id, result.candidate_index = c.base, c.placement_id, c.index
        result.parts = parts
        result.segments = base_segments + other_segments
        result.final_poses = {c.base: X_WA_final, c.other: X_WB_final}
        self._note(c.base, c.index, None, None, "solved", next(iter(parts.values())).arm.value)
        return True

    def _goal_layers(self, c: Candidate, base: bool) -> dict[Arm, Layer]:
        """Goal layer per arm: the base's placement at the assembly position, or the second part's insertion."""
        layers = {}
        if base:
            acc = c.base_goal
            for arm in self.o.arms:
                rows = [i for i, a in enumerate(acc.arms) if a == arm]
                if rows:
                    holds = hold_of(acc.grasp_ids[rows], _turns(acc, rows))
                    layers[arm] = Layer("goal", LayerKind.GOAL, c.X_WA, holds, acc.q[rows], None)
        else:
            ins = c.insertion
            for arm in self.o.arms:
                rows = [i for i, a in enumerate(ins.arms) if a == arm]
                if rows:
                    q_path = ins.q_path[rows]
                    holds = hold_of(ins.grasp_ids[rows], _turns(ins, rows))
                    layers[arm] = Layer("goal", LayerKind.GOAL, c.X_WB, holds, q_path[:, -1], None,
                                        extra={"q_retracted": q_path[:, 0], "X_WP_retracted": c.X_WB_retracted})
        return layers

    # -- one part through its regrasp graph ---------------------------------------------------------------------
    def _layer(self, key: str, kind: LayerKind, part: str, X_WP: np.ndarray, acc: AccessibleGrasps, arm: Arm,
               **kw) -> Layer:
        """The layer of `arm`'s accessible holds of `part` resting at X_WP."""
        rows = [i for i, a in enumerate(acc.arms) if a == arm]
        holds = hold_of(acc.grasp_ids[rows], _turns(acc, rows))
        q_approach = acc.q_approach[rows] if acc.q_approach is not None else None
        return Layer(key, kind, X_WP, holds, acc.q[rows], q_approach, **kw)

    def _arm_order(self, part: str, X_WP: np.ndarray) -> list[Arm]:
        # the arm on the part's side of the robot first (y < 0 is the right side)
        right_first = X_WP[1, 3] <= 0
        order = [Arm.RIGHT, Arm.LEFT] if right_first else [Arm.LEFT, Arm.RIGHT]
        return [a for a in order if a in self.o.arms]

    def _plan_part(self, c: Candidate, part: str, X_start: np.ndarray, goals: dict[Arm, Layer],
                   others: dict[str, np.ndarray], q: np.ndarray, insertion: bool, jaws: dict[Arm, float]):
        """One arm alone first, replaced by a hand-over only when that is cheaper on the part's two-arm graph; in the
        hand-over pass, a part no arm could move alone goes to the two-arm search."""
        key = (c.base, c.index, part, digest(q, X_start), tuple(sorted((k, digest(v)) for k, v in others.items())),
               tuple(sorted((a.value, float(w)) for a, w in jaws.items())))
        if key not in self._one_arm_results:
            self._one_arm_results[key] = self._plan_part_one_arm(c, part, X_start, goals, others, q, insertion, jaws)
        found = self._one_arm_results[key]
        if found is None and not self._handover_pass:
            return None
        if found is not None and not self.o.handover:
            return found[:3]
        if key not in self._handover_results:
            # no one-arm plan: any hand-over; else only a hand-over cheaper than the one-arm path on the graph
            start_acc = self._accessible(part, X_start, self.p.grasps[part], others, self._grasp_keys[part])
            bound = None if found is None else found[3]
            self._handover_results[key] = self._handovers.search(c, part, X_start, start_acc, goals, others, q,
                                                                 insertion, jaws, bound=bound)
        cheaper = self._handover_results[key]
        return cheaper if cheaper is not None or found is None else found[:3]

    def _plan_part_one_arm(self, c: Candidate, part: str, X_start: np.ndarray, goals: dict[Arm, Layer],
                           others: dict[str, np.ndarray], q: np.ndarray, insertion: bool, jaws: dict[Arm, float]):
        grasps = self.p.grasps[part]
        t = time.perf_counter()
        start_acc = self._accessible(part, X_start, grasps, others, self._grasp_keys[part])
        self.timings["start_layers"] += time.perf_counter() - t
        for arm in self._arm_order(part, X_start):
            self._check_time()
            start = self._layer("start", LayerKind.START, part, X_start, start_acc, arm)
            goal = goals.get(arm)
            if not len(start.hold_ids) or goal is None or not len(goal.hold_ids):
                self._note(c.base, c.index, part, arm, "failed",
                           "no accessible grasp at the " + ("start" if not len(start.hold_ids) else "goal"))
                continue
            graph = RegraspGraph(part, arm, self.robot.arm_indices[arm], start, goal, (), q)
            tried = self._one_arm_tries.setdefault((c.base, c.index, part), {})
            # intermediate placements are added lazily, a chunk of poses at a time, first with only the grasps
            # a single regrasp can use (start or goal grasps), then all at once with every grasp
            poses = self._intermediate_poses(part, arm)
            chunk = max(1, self.o.layer_chunk)
            tiers = [(True, poses[i:i + chunk]) for i in range(0, len(poses), chunk)] + [(False, poses)]
            layers: dict[str, Layer] = {}
            removed: list = []          # motion failures, re-applied whenever the graph is rebuilt
            tried[arm] = (layers, removed)   # kept for a two-arm search with hand-overs
            repairs = 0
            while repairs < self.o.max_repairs_per_graph:
                self._check_time()
                self.stats["graph_searches"] += 1
                path = graph.shortest_path()
                if path is None:
                    if not tiers or not poses:
                        self._note(c.base, c.index, part, arm, "failed",
                                   self._disconnected(graph, start, goal, repairs))
                        break
                    restrict, batch = tiers.pop(0)
                    if not restrict:
                        layers.clear()
                    for layer in self._intermediate_layers(part, arm, others, start, goal, restrict, batch):
                        layers[layer.key] = layer
                    graph = RegraspGraph(part, arm, self.robot.arm_indices[arm], start, goal, list(layers.values()), q)
                    for item in removed:
                        graph.remove(item)
                    continue
                try:
                    segments, plan, X_final = self._realize(part, arm, graph, path, others, q, insertion, jaws)
                except MotionFailed as fail:
                    repairs += 1
                    self._note(c.base, c.index, part, arm, "repair", fail.reason)
                    removed.append(fail.remove)
                    graph.remove(fail.remove)
                    continue
                cost = graph.path_cost(path)
                self._note(c.base, c.index, part, arm, "planned", f"{plan.regrasps} regrasp(s) (cost {cost:.2f})")
                return segments, plan, X_final, cost
            else:
                self._note(c.base, c.index, part, arm, "failed", f"gave up after {repairs} motion repairs")
        return None

    @staticmethod
    def _disconnected(graph: RegraspGraph, start: Layer, goal: Layer, repairs: int) -> str:
        """Why no path is left: the layer sizes, shared grasps and the motion failures already removed."""
        shared = len(np.intersect1d(grasp_of(start.hold_ids), grasp_of(goal.hold_ids)))
        middle = sum(layer.kind is LayerKind.INTERMEDIATE for layer in graph.layers.values())
        return (f"regrasp graph disconnected: {len(np.unique(grasp_of(start.hold_ids)))} grasps at the start, "
                f"{len(np.unique(grasp_of(goal.hold_ids)))} at the goal, {shared} usable at both, "
                f"{middle} intermediate placements with accessible grasps, {repairs} motion failures removed")

    def _intermediate_poses(self, part: str, arm: Arm) -> list:
        """Stable placements x yaws at the arm's regrasp spots, most stable placement first."""
        positions = np.asarray(self.o.regrasp_positions_xy_m, dtype=float).reshape(-1, 2)
        if not len(positions):
            return []
        # each arm regrasps on its own side of the robot (y < 0 is the right arm's side) when it has a spot there
        own_side = positions[(positions[:, 1] <= 0.05) if arm == Arm.RIGHT else (positions[:, 1] >= -0.05)]
        return intermediate_placements(self._stable_placements(part), own_side if len(own_side) else positions,
                                       self.o.yaw_count, self.p.table_height_m)

    def _intermediate_layers(self, part, arm, others, start: Layer, goal: Layer, restrict: bool,
                             poses: list) -> list[Layer]:
        t = time.perf_counter()
        grasps, grasps_key = self.p.grasps[part], self._grasp_keys[part]
        # first only the grasps a single regrasp can use (the start's or the goal's)
        useful = np.union1d(grasp_of(start.hold_ids), grasp_of(goal.hold_ids)) if restrict else None
        layers = []
        for ip in poses:
            self._check_time()
            acc = self._accessible_subset(part, ip.X_WP, grasps, others, grasps_key, only_ids=useful)
            layer = self._layer(intermediate_name(ip.id), LayerKind.INTERMEDIATE, part, ip.X_WP, acc, arm,
                                placement_id=ip.placement_id, yaw_rad=ip.yaw_rad)
            if len(layer.hold_ids):
                layers.append(layer)
        self.timings["intermediate_layers"] += time.perf_counter() - t
        return layers

    def _realize(self, part, arm, graph: RegraspGraph, path, others, q0, insertion,
                 jaws: dict[Arm, float] | None = None):
        """`PathRealizer.realize` for the part's grasps; `jaws` defaults to every arm's jaws fully open."""
        jaws = jaws if jaws is not None else {a: self.robot.gripper.max_opening_m for a in Arm}
        return self.realizer.realize(part, self.p.grasps[part], arm, graph, path, others, q0, insertion, jaws)


def _planned(X_reached: np.ndarray, X_planned: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """The planned pose where the reached one (FK of the polished release, within ~1e-8 m) matches it to `tol`
    (m, and rad-sized rotation entries): the second part is then planned against the same base pose whichever
    grasp placed the base, so its session caches serve re-plans in which only the base's start moved."""
    X_reached, X_planned = np.asarray(X_reached, float), np.asarray(X_planned, float)
    return X_planned if np.abs(X_reached - X_planned).max() <= tol else X_reached


def _turns(grasps, rows: list[int]) -> np.ndarray:
    """Hand turns of the given rows of an AccessibleGrasps / InsertionGrasps (from its IK, `flipped`)."""
    if grasps.flipped is None:
        raise PlannerError(f"accessible grasps of part {grasps.part!r} carry no hand turns (flipped); they come "
                           f"from an older planner: clear the assembly-level cache and plan again")
    return np.asarray(grasps.flipped, dtype=bool)[rows]


def plan_assembly(problem: AssemblyProblem, options: PlannerOptions = PlannerOptions(),
                  session: PlannerSession | None = None, candidates: list[Candidate] | None = None) -> PlanResult:
    """Plan which part is the base, where it goes and every motion to assemble the pair (Fig. 7).

    Pass the same `session` to successive calls to reuse the assembly level and accessible grasps. `candidates`
    (e.g. one step of a sequence, filled by `planner.assembly.phase_two`) replace the assembly level's.
    """
    return _Planner(problem, options, session, candidates).run()
