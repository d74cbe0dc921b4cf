"""The integrated search's hand-over stage: one part's two-arm regrasp graph, searched when neither arm alone can
move the part, or when a hand-over may be cheaper than the one-arm path found.

When both arms' own graphs (direct transfers and table regrasps) fail for a part, `HandoverSearch.search` joins
them into a `DualRegraspGraph` with the intermediate layers and the motion failures they already found, adds
hand-over poses a chunk at a time (only the grasp pairs some path can use: a hold the giver has at the start or an
intermediate placement, and a hold the taker has at the goal or an intermediate placement) until the graph
connects, and plans the cheapest path's motions, removing what fails, as the one-arm search does. With hand-overs
forbidden (`PlannerOptions.handover = False`) it only checks whether a hand-over would connect the graph, so an
infeasible result can say so.

Beside a one-arm path of cost C (`bound`), nothing is computed when no path with a hand-over can cost less than C
(`DualRegraspGraph.handover_floor`); else the first chunk of hand-over poses is added and the cheapest path with a
hand-over is planned only when it costs less than C (a failed motion is removed and the comparison repeated).
"""

from __future__ import annotations

import time

import numpy as np

from planner.handover import HandoverPose, HandoverSettings, handover_pose, sample_handover_poses
from planner.handover_motion import realize_dual
from planner.plan import PartPlan
from planner.realize import MotionFailed, grasp_of
from planner.regrasp import DualRegraspGraph, EdgeKind, Layer, LayerKind, RegraspGraph
from planner.robot import Arm
from planner.session import digest, grasps_digest


def describe_arms(plan: PartPlan) -> str:
    """'right arm', or 'right -> left arm (1 hand-over)' when the part changes hands."""
    if not plan.handovers:
        return f"{plan.arm.value} arm"
    chain = [plan.arms[0]] + [b for a, b in zip(plan.arms, plan.arms[1:]) if a != b]
    return " -> ".join(a.value for a in chain) + f" arm ({plan.handovers} hand-over{'s' * (plan.handovers > 1)})"


class HandoverSearch:
    """The hand-over stage of one `_Planner` run (it reads the planner's problem, options, session and caches)."""

    def __init__(self, planner):
        self.pl = planner
        o = planner.o
        self.settings = HandoverSettings(positions_xy_m=o.handover_positions_xy_m,
                                         height_above_table_m=o.handover_height_m)
        self._poses: np.ndarray | None = None
        self.needed: list[str] = []       # parts a forbidden hand-over would have moved

    def needed_reason(self) -> str:
        """The suffix of an infeasible result's reason when a hand-over would have connected a part's graph."""
        if not self.needed:
            return ""
        parts = ", ".join(sorted(set(self.needed)))
        return (f"; a hand-over between the arms would connect the regrasp graph of {parts} (hand-overs are off: "
                f"planning.handover / PlannerOptions.handover)")

    # -- building the two-arm graph ---------------------------------------------------------------------------
    def _sampled(self) -> np.ndarray:
        if self._poses is None:
            self._poses = sample_handover_poses(self.pl.p.table_height_m, self.settings)
        return self._poses

    def _layers(self, c, part, X_start, start_acc, goals) -> dict[Arm, tuple[Layer, Layer, list, list]]:
        """Per arm: start and goal layers, the intermediate layers and the motion failures the one-arm search
        left."""
        pl = self.pl
        tried = pl._one_arm_tries.get((c.base, c.index, part), {})
        out = {}
        for arm in (Arm.RIGHT, Arm.LEFT):
            if arm not in pl.o.arms:
                continue
            start = pl._layer("start", LayerKind.START, part, X_start, start_acc, arm)
            goal = goals.get(arm)
            if goal is None:   # this arm cannot finish: it may still give the part away
                goal = Layer("goal", LayerKind.GOAL, np.eye(4), np.zeros(0, np.int64), np.zeros((0, pl.robot.nq)), None)
            layers, failures = tried.get(arm, ({}, []))
            out[arm] = (start, goal, list(layers.values()), failures)
        return out

    def _graphs(self, part, layers: dict, q, intermediates: bool = True) -> dict[Arm, RegraspGraph]:
        """Both arms' one-arm graphs (without the intermediate layers: enough for `handover_floor`)."""
        idx = self.pl.robot.arm_indices
        return {arm: RegraspGraph(part, arm, idx[arm], start, goal, mids if intermediates else (), q)
                for arm, (start, goal, mids, _) in layers.items()}

    def _useful(self, layers: dict) -> dict[Arm, tuple[set, set]]:
        """Per arm: the holds it could give (start, intermediates) and take (goal, intermediates)."""
        out = {}
        for arm, (start, goal, mids, _) in layers.items():
            give, take = set(), set()
            for layer in (start, goal, *mids):
                holds = {int(h) for h in layer.hold_ids}
                if layer.kind is not LayerKind.GOAL:
                    give |= holds
                if layer.kind is not LayerKind.START:
                    take |= holds
            out[arm] = (give, take)
        return out

    def _pose(self, part: str, k: int, useful: dict[Arm, tuple[set, set]]) -> HandoverPose:
        """Hand-over pose k of `part` with the pairs `useful` allows, through the session cache."""
        from planner.integrated import subset  # the planner's own grasp-subset rule (it imports this module)

        pl = self.pl
        X_WP = self._sampled()[k]
        ids = np.unique(grasp_of(np.array(sorted(set().union(*(g | t for g, t in useful.values()))), np.int64)))
        grasps = subset(pl.p.grasps[part], ids)
        grasps_key = grasps_digest(grasps)
        key = (pl.world_key, part, digest(X_WP, pl.p.q_start), grasps_key, pl.o.approach_distance_m, self.settings,
               tuple(sorted((a.value, tuple(sorted(g)), tuple(sorted(t))) for a, (g, t) in useful.items())))
        hit = pl.session.handovers.get(key)
        if hit is None:
            acc = pl._accessible(part, X_WP, grasps, {}, grasps_key)
            hit = handover_pose(pl.access, pl.p.world, part, grasps, k, X_WP, self.settings, useful, accessible=acc)
            pl.session.handovers[key] = hit
        return hit

    # -- the search -------------------------------------------------------------------------------------------
    def search(self, c, part: str, X_start: np.ndarray, start_acc, goals: dict, others: dict, q: np.ndarray,
               insertion: bool, jaws: dict[Arm, float], bound: float | None = None):
        """(segments, PartPlan, final X_WP) through hand-overs, or None (noted in the trace).

        `bound`: the cost of a one-arm path already planned; then only a path with a hand-over that costs less
        on the two-arm graph is planned, and None means the one-arm path stays."""
        pl = self.pl
        if len([a for a in (Arm.RIGHT, Arm.LEFT) if a in pl.o.arms]) < 2:
            return None
        t = time.perf_counter()
        layers = self._layers(c, part, X_start, start_acc, goals)
        useful = self._useful(layers)
        if not any(g for g, _ in useful.values()) or not any(t_ for _, t_ in useful.values()):
            return None
        # the floor needs only the start and goal layers: the full graphs are built when it does not settle it
        floor = (None if bound is None else
                 DualRegraspGraph.handover_floor(self._graphs(part, layers, q, False), pl.o.handover_cost, q))
        if floor is not None and floor >= bound:     # no hand-over can beat the one-arm path: no pose is computed
            pl._note(c.base, c.index, part, None, "kept",
                     f"the one-arm path (cost {bound:.2f}) is no dearer than any hand-over (cost >= {floor:.2f})")
            pl.timings["handover_search"] = pl.timings.get("handover_search", 0.0) + time.perf_counter() - t
            return None
        graphs = self._graphs(part, layers, q)
        removed = [item.lifted(arm) for arm, (_, _, _, failures) in layers.items() for item in failures]
        chunk = pl.o.handover_chunk
        # beside a one-arm plan only the first chunk of poses is looked at: a bounded price for the comparison
        n = len(self._sampled()) if bound is None else min(chunk, len(self._sampled()))
        poses: list[HandoverPose] = []
        next_k, repairs = 0, 0
        dual = None
        try:
            while True:
                pl._check_time()
                if dual is None:
                    dual = DualRegraspGraph(part, graphs, poses, q, pl.o.handover_cost)
                    for item in removed:
                        dual.remove(item)
                if not pl.o.handover:
                    path = None
                elif bound is None:
                    path = dual.shortest_path()
                else:
                    path = dual.shortest_handover_path()
                    if path is not None and dual.path_cost(path) >= bound:
                        pl._note(c.base, c.index, part, None, "kept",
                                 f"the one-arm path (cost {bound:.2f}) is no dearer than a hand-over "
                                 f"(cost {dual.path_cost(path):.2f})")
                        return None
                if not pl.o.handover and dual.connected(without=EdgeKind.HANDOVER):
                    return None      # one arm alone still has paths: it is not a hand-over that is missing
                connected = path is not None or (not pl.o.handover and dual.connected())
                if not connected:
                    if next_k >= n:
                        pl._note(c.base, c.index, part, None, "failed" if bound is None else "kept",
                                 f"no hand-over connects the two arms' regrasp graphs ({len(poses)} of {n} hand-over "
                                 f"poses with grasp pairs, {repairs} motion failures removed)")
                        return None
                    t_pose = time.perf_counter()
                    for k in range(next_k, min(n, next_k + chunk)):
                        pose = self._pose(part, k, useful)
                        if len(pose.pairs):
                            poses.append(pose)
                    spent = time.perf_counter() - t_pose
                    pl.timings["handover_layers"] = pl.timings.get("handover_layers", 0.0) + spent
                    next_k += chunk
                    dual = None
                    continue
                if not pl.o.handover:
                    self.needed.append(part)
                    pl._note(c.base, c.index, part, None, "failed",
                             "hand-overs are off; one would connect the two arms' regrasp graphs")
                    return None
                if repairs >= pl.o.max_repairs_per_graph:
                    pl._note(c.base, c.index, part, None, "failed" if bound is None else "kept",
                             f"hand-over search gave up after {repairs} motion repairs")
                    return None
                pl.stats["graph_searches"] += 1
                try:
                    out = realize_dual(pl.realizer, part, pl.p.grasps[part], dual, path, others, q, pl.p.q_start,
                                       insertion, jaws)
                except MotionFailed as fail:
                    repairs += 1
                    pl._note(c.base, c.index, part, None, "repair", fail.reason)
                    removed.append(fail.remove)
                    dual.remove(fail.remove)
                    continue
                plan = out[1]
                pl._note(c.base, c.index, part, plan.arm, "planned",
                         f"{describe_arms(plan)}, {plan.regrasps} regrasp(s) (cost {dual.path_cost(path):.2f})")
                return out
        finally:
            pl.timings["handover_search"] = pl.timings.get("handover_search", 0.0) + time.perf_counter() - t

