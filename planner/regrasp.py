"""The regrasp graph of one part and one arm (paper Figs. 5–6), searched with Dijkstra.

Layers: the part's start pose (top), its goal pose (bottom) and intermediate placements on the table (middle),
each with the grasps accessible there. A node is (layer, hold id), hold id = 2·grasp id + 1 if the hand holds the
grasp turned by pi about its approach axis (the fingers swapped), else 2·grasp id. Edges:
  transfer — same grasp id, different layers: the hand carries the part; weight = joint-space distance between
             the two grasp configurations + `transfer_cost`;
  transit  — within an intermediate layer, through the layer's "released" hub: put the part down, move, grasp it
             again; weight = `regrasp_cost` (so the search prefers few regrasps, then short motions).
A virtual source connects to every start node (weight: distance from the arm's current configuration to the
pre-grasp), every goal node connects to a virtual sink. Edges are checked lazily by the caller, which removes
an edge or node that fails motion planning and searches again.

`DualRegraspGraph` joins the two arms' graphs of one part into one graph over (arm, layer, hold) nodes through
hand-over layers (`planner.handover`): `carry` edges take the part to a hand-over pose, `handover` edges pass it
from one hand to the other there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from planner.robot import Arm

SOURCE, SINK = ("source", -1), ("sink", -1)


@dataclass
class Layer:
    """One placement of the part with the grasps (of one arm) accessible there."""

    key: str                        # "start", "goal" or "int<k>"
    X_WP: np.ndarray                # the part's pose when resting here (goal: assembled pose for the second part)
    grasp_ids: np.ndarray           # (M,)
    q: np.ndarray                   # (M, nq) configuration at the grasp
    q_approach: np.ndarray | None   # (M, nq) at the pre-grasp pose, if known
    placement_id: int | None = None
    yaw_rad: float | None = None
    extra: dict = field(default_factory=dict)   # e.g. the insertion paths of the goal layer

    def row(self, gid: int) -> int:
        return int(np.flatnonzero(self.grasp_ids == gid)[0])

    @property
    def intermediate(self) -> bool:
        return self.key.startswith("int")


class RegraspGraph:
    """Nodes (layer key, hold id); see the module docstring for the edges and weights."""

    def __init__(self, part: str, arm: Arm, robot_arm_indices: np.ndarray, start: Layer, goal: Layer,
                 intermediates: list[Layer] = (), q_current: np.ndarray | None = None,
                 transfer_cost: float = 0.5, regrasp_cost: float = 5.0):
        self.part, self.arm = part, arm
        self.idx = np.asarray(robot_arm_indices)
        self.layers: dict[str, Layer] = {layer.key: layer for layer in (start, goal, *intermediates)}
        self.transfer_cost, self.regrasp_cost = transfer_cost, regrasp_cost
        g = nx.DiGraph()
        for layer in self.layers.values():
            for gid in layer.grasp_ids:
                g.add_node((layer.key, int(gid)))
        # transfer edges: same grasp id between layers (start -> int -> ... -> goal)
        by_grasp: dict[int, list[str]] = {}
        for layer in self.layers.values():
            for gid in layer.grasp_ids:
                by_grasp.setdefault(int(gid), []).append(layer.key)
        for gid, keys in by_grasp.items():
            for a in keys:
                for b in keys:
                    if a == b or a == "goal" or b == "start":
                        continue
                    g.add_edge((a, gid), (b, gid), kind="transfer", weight=self._transfer_weight(a, b, gid))
        # transit edges through each intermediate layer's hub
        for layer in self.layers.values():
            if layer.intermediate:
                hub = (layer.key, -1)
                for gid in layer.grasp_ids:
                    g.add_edge((layer.key, int(gid)), hub, kind="release", weight=self.regrasp_cost / 2)
                    g.add_edge(hub, (layer.key, int(gid)), kind="regrasp", weight=self.regrasp_cost / 2)
        q0 = None if q_current is None else np.asarray(q_current)[self.idx]
        for gid in start.grasp_ids:
            q = start.q_approach[start.row(int(gid))] if start.q_approach is not None else start.q[start.row(int(gid))]
            w = 0.0 if q0 is None else float(np.linalg.norm(q[self.idx] - q0))
            g.add_edge(SOURCE, ("start", int(gid)), kind="pick", weight=w)
        for gid in goal.grasp_ids:
            g.add_edge(("goal", int(gid)), SINK, kind="done", weight=0.0)
        self.graph = g

    def _transfer_weight(self, a: str, b: str, gid: int) -> float:
        la, lb = self.layers[a], self.layers[b]
        qa, qb = la.q[la.row(gid)][self.idx], lb.q[lb.row(gid)][self.idx]
        return float(np.linalg.norm(qa - qb)) + self.transfer_cost

    def shortest_path(self) -> list[tuple[str, int]] | None:
        """The cheapest node sequence from the start layer to the goal layer, or None if disconnected."""
        try:
            path = nx.dijkstra_path(self.graph, SOURCE, SINK, weight="weight")
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            return None
        return path[1:-1]

    def path_cost(self, path: list[tuple[str, int]]) -> float:
        """The summed edge weights of a path from the source through `path` to the sink."""
        return _path_cost(self.graph, path)

    def remove_edge(self, a: tuple[str, int], b: tuple[str, int]) -> None:
        if self.graph.has_edge(a, b):
            self.graph.remove_edge(a, b)

    def remove_node(self, node: tuple[str, int]) -> None:
        if self.graph.has_node(node):
            self.graph.remove_node(node)

    @property
    def size(self) -> dict[str, int]:
        kinds = nx.get_edge_attributes(self.graph, "kind").values()
        return {"nodes": self.graph.number_of_nodes(), "edges": self.graph.number_of_edges(),
                "transfer": sum(k == "transfer" for k in kinds), "layers": len(self.layers)}


def _path_cost(g: nx.DiGraph, path: list[tuple]) -> float:
    nodes = [SOURCE, *path, SINK]
    return float(sum(g.edges[a, b]["weight"] for a, b in zip(nodes, nodes[1:])))


HANDOVER_EDGE = "handover"    # the giving arm's hold -> the taking arm's hold at one hand-over pose
CARRY_EDGE = "carry"          # a transfer into a hand-over layer: the hand carries the part there, holding on


def dual_node(arm: Arm, node: tuple) -> tuple:
    """A node of one arm's graph as a node of the part's two-arm graph: (arm value, layer key, hold id)."""
    return node if node in (SOURCE, SINK) else (arm.value, *node)


def arm_node(node: tuple) -> tuple[Arm | None, tuple]:
    """The inverse of `dual_node`: (arm, (layer key, hold id)); (None, node) for the source and the sink."""
    return (None, node) if node in (SOURCE, SINK) else (Arm(node[0]), tuple(node[1:]))


class DualRegraspGraph:
    """One part's regrasp graph over both arms: each arm's `RegraspGraph` plus hand-over layers joining them.

    Nodes are (arm value, layer key, hold id). Each hand-over pose k adds, per arm, a layer "give<k>" (reached by
    `carry` edges from the arm's start and intermediate layers with the same hold: the hand carries the part there)
    and a layer "take<k>" (left by transfer edges to the arm's intermediate and goal layers with the same hold).
    A `handover` edge joins (giver, give<k>, g) to (taker, take<k>, t) for every valid grasp pair; its weight,
    `handover_cost` plus the joint distances both arms travel between their current configuration and the
    hand-over, stands for the extra motion (the taker comes over, the giver goes back). Table regrasps, hand-overs
    or both: Dijkstra takes the cheapest path from the source to the sink.
    """

    def __init__(self, part: str, graphs: dict[Arm, RegraspGraph], handovers: list, q_current: np.ndarray,
                 handover_cost: float = 8.0):
        self.part, self.graphs, self.handover_cost = part, dict(graphs), handover_cost
        self.layers: dict[tuple[Arm, str], Layer] = {}
        g = nx.DiGraph()
        for arm, rg in self.graphs.items():
            for key, layer in rg.layers.items():
                self.layers[(arm, key)] = layer
            for u, v, data in rg.graph.edges(data=True):
                g.add_edge(dual_node(arm, u), dual_node(arm, v), **data)
        q_current = np.asarray(q_current, float)
        for pose in handovers:
            self._add_handover(g, pose, q_current)
        self.graph = g

    def _add_handover(self, g: nx.DiGraph, pose, q_current: np.ndarray) -> None:
        rows_of: dict[Arm, dict[int, int]] = {}
        for arm, rg in self.graphs.items():
            give = Layer(f"give{pose.id}", pose.X_WP, pose.holds[arm], pose.q[arm], pose.q_approach[arm],
                         extra={"handover": pose.id})
            take = Layer(f"take{pose.id}", pose.X_WP, pose.holds[arm], pose.q[arm], pose.q_approach[arm],
                         extra={"handover": pose.id})
            self.layers[(arm, give.key)], self.layers[(arm, take.key)] = give, take
            rows_of[arm] = {int(h): i for i, h in enumerate(pose.holds[arm])}
            idx = rg.idx
            for layer in rg.layers.values():
                for h in np.intersect1d(layer.grasp_ids, pose.holds[arm]):
                    h = int(h)
                    d = float(np.linalg.norm(layer.q[layer.row(h)][idx] - pose.q[arm][rows_of[arm][h]][idx]))
                    if layer.key != "goal":
                        g.add_edge((arm.value, layer.key, h), (arm.value, give.key, h), kind=CARRY_EDGE,
                                   weight=d + rg.transfer_cost)
                    if layer.key != "start":
                        g.add_edge((arm.value, take.key, h), (arm.value, layer.key, h), kind="transfer",
                                   weight=d + rg.transfer_cost)
        pairs = pose.pair_holds()
        for giver, taker in ((Arm.RIGHT, Arm.LEFT), (Arm.LEFT, Arm.RIGHT)):
            if giver not in self.graphs or taker not in self.graphs:
                continue
            gi, ti = self.graphs[giver].idx, self.graphs[taker].idx
            for hr, hl in pairs:
                hg, ht = (int(hr), int(hl)) if giver == Arm.RIGHT else (int(hl), int(hr))
                u, v = (giver.value, f"give{pose.id}", hg), (taker.value, f"take{pose.id}", ht)
                if not (g.has_node(u) and g.in_degree(u)) or not (g.has_node(v) and g.out_degree(v)):
                    continue    # no path can use it: keep the graph small
                qg, qt = pose.q[giver][rows_of[giver][hg]], pose.q[taker][rows_of[taker][ht]]
                w = (self.handover_cost + float(np.linalg.norm(qt[ti] - q_current[ti]))
                     + float(np.linalg.norm(qg[gi] - q_current[gi])))
                g.add_edge(u, v, kind=HANDOVER_EDGE, weight=w)

    def shortest_path(self) -> list[tuple] | None:
        """The cheapest node sequence from a start layer to a goal layer, or None if disconnected."""
        try:
            path = nx.dijkstra_path(self.graph, SOURCE, SINK, weight="weight")
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            return None
        return path[1:-1]

    def path_cost(self, path: list[tuple]) -> float:
        """The summed edge weights of a path from the source through `path` to the sink."""
        return _path_cost(self.graph, path)

    def shortest_handover_path(self) -> list[tuple] | None:
        """The cheapest path (as `shortest_path`) that passes the part between the hands at least once, or None.

        Its first hand-over edge (u, v) minimises d(source, u) + w(u, v) + d(v, sink); an edge whose two halves
        share a node (a walk, not a path) is skipped. Ties go to the edge first in the graph's edge order.
        """
        g = self.graph
        if not (g.has_node(SOURCE) and g.has_node(SINK)):
            return None
        d_from, p_from = nx.single_source_dijkstra(g, SOURCE, weight="weight")
        d_to, p_to = nx.single_source_dijkstra(g.reverse(copy=False), SINK, weight="weight")
        best = None
        for u, v, data in g.edges(data=True):
            if data["kind"] != HANDOVER_EDGE or u not in d_from or v not in d_to:
                continue
            cost = d_from[u] + data["weight"] + d_to[v]
            if best is not None and cost >= best[0]:
                continue
            nodes = p_from[u] + p_to[v][::-1]
            if len(set(nodes)) == len(nodes):
                best = (cost, nodes)
        return None if best is None else best[1][1:-1]

    @staticmethod
    def handover_floor(graphs: dict[Arm, RegraspGraph], handover_cost: float, q_current: np.ndarray) -> float:
        """A lower bound on the cost of any path with a hand-over, known before any hand-over pose is computed.

        The first hand-over's giver picks at its start (pick weight w), maybe regrasps on the table, carries the
        part to the hand-over and is counted back to `q_current` in the hand-over's weight: by the triangle
        inequality at least w + min(|q_start - q_current|, transfer + regrasp) + transfer. The taker is counted
        from `q_current` and then goes on to its goal (at least |q_goal - q_current|), a table regrasp or another
        hand-over: at least handover_cost + transfer + min(|q_goal - q_current|, regrasp, handover_cost).
        """
        q_current = np.asarray(q_current, float)

        def gap(rg: RegraspGraph, layer: Layer) -> float:
            if not len(layer.grasp_ids):
                return float("inf")
            return float(np.min(np.linalg.norm(layer.q[:, rg.idx] - q_current[rg.idx], axis=1)))

        give, take = {}, {}
        for arm, rg in graphs.items():
            start, goal = rg.layers["start"], rg.layers["goal"]
            picks = [w + min(float(np.linalg.norm(start.q[start.row(v[1])][rg.idx] - q_current[rg.idx])),
                             rg.transfer_cost + rg.regrasp_cost)
                     for _, v, w in rg.graph.out_edges(SOURCE, data="weight")]
            give[arm] = min(picks, default=float("inf")) + rg.transfer_cost
            take[arm] = handover_cost + rg.transfer_cost + min(gap(rg, goal), rg.regrasp_cost, handover_cost)
        return min((give[g] + take[t] for g in graphs for t in graphs if g != t), default=float("inf"))

    def connected(self) -> bool:
        """Whether any path joins the source to the sink (no motion checked)."""
        return self.graph.has_node(SOURCE) and self.graph.has_node(SINK) and nx.has_path(self.graph, SOURCE, SINK)

    def remove_edge(self, a: tuple, b: tuple) -> None:
        if self.graph.has_edge(a, b):
            self.graph.remove_edge(a, b)

    def remove_node(self, node: tuple) -> None:
        if self.graph.has_node(node):
            self.graph.remove_node(node)

    @property
    def size(self) -> dict[str, int]:
        kinds = list(nx.get_edge_attributes(self.graph, "kind").values())
        return {"nodes": self.graph.number_of_nodes(), "edges": self.graph.number_of_edges(),
                "handover": sum(k == HANDOVER_EDGE for k in kinds), "layers": len(self.layers)}
