"""The regrasp graph of one part and one arm (paper Figs. 5–6), searched with Dijkstra.

Layers (`LayerKind`): the part's start pose (top), its goal pose (bottom) and intermediate placements on the
table (middle), each with the holds accessible there. A node is (layer key, hold id), hold id = 2·grasp id + 1 if
the hand holds the grasp turned by pi about its approach axis (the fingers swapped), else 2·grasp id. Edges
(`EdgeKind`):
  PICK     — from a virtual source to every start node; weight = distance from the arm's current configuration
             to the pre-grasp;
  TRANSFER — same hold, different layers: the hand carries the part; weight = joint-space distance between the
             two grasp configurations + `transfer_cost`;
  RELEASE, REGRASP — within an intermediate layer, into and out of the layer's hub node (layer key, -1): put the
             part down, move, grasp it again; weight = `regrasp_cost` / 2 each (so the search prefers few
             regrasps, then short motions);
  DONE     — from every goal node to a virtual sink.
Edges are checked lazily by the caller, which removes an edge or node that fails motion planning (`RemoveEdge`,
`RemoveNode`) and searches again. The networkx graph stays inside this module: callers ask the graph object.

`DualRegraspGraph` joins the two arms' graphs of one part into one graph over (arm, layer key, hold) nodes through
hand-over layers (`planner.handover`): CARRY edges take the part to a hand-over pose, HANDOVER edges pass it from
one hand to the other there.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from planner.robot import Arm

SOURCE, SINK = ("source", -1), ("sink", -1)


class LayerKind(enum.Enum):
    """Where a layer's placement sits in the search."""

    START = "start"                 # the part's initial pose
    GOAL = "goal"                   # its goal (the assembled pose for the second part)
    INTERMEDIATE = "intermediate"   # a placement on the table where the hand can regrasp
    GIVE = "give"                   # a hand-over pose, reached by the giving arm
    TAKE = "take"                   # the same hand-over pose, left by the taking arm


class EdgeKind(enum.Enum):
    """What the hand does along an edge (module docstring)."""

    PICK = "pick"
    TRANSFER = "transfer"
    RELEASE = "release"
    REGRASP = "regrasp"
    DONE = "done"
    CARRY = "carry"          # a transfer into a hand-over layer: the hand carries the part there, holding on
    HANDOVER = "handover"    # the giving arm's hold -> the taking arm's hold at one hand-over pose


@dataclass(frozen=True)
class RemoveEdge:
    """A graph edge whose motion failed."""

    a: tuple
    b: tuple

    def lifted(self, arm: Arm) -> RemoveEdge:
        """The same edge of one arm's graph as an edge of the part's two-arm graph."""
        return RemoveEdge(dual_node(arm, self.a), dual_node(arm, self.b))


@dataclass(frozen=True)
class RemoveNode:
    """A graph node whose motion failed."""

    node: tuple

    def lifted(self, arm: Arm) -> RemoveNode:
        """The same node of one arm's graph as a node of the part's two-arm graph."""
        return RemoveNode(dual_node(arm, self.node))


@dataclass
class Layer:
    """One placement of the part with the holds (of one arm) accessible there."""

    key: str                        # the placement's name in plans: "start", "goal", "int<k>", "give<k>", "take<k>"
    kind: LayerKind
    X_WP: np.ndarray                # the part's pose when resting here (goal: assembled pose for the second part)
    hold_ids: np.ndarray            # (M,) hold ids (2·grasp id + turned)
    q: np.ndarray                   # (M, nq) configuration at the grasp
    q_approach: np.ndarray | None   # (M, nq) at the pre-grasp pose, if known
    placement_id: int | None = None
    yaw_rad: float | None = None
    extra: dict = field(default_factory=dict)   # e.g. the insertion paths of the goal layer
    _rows: dict | None = field(default=None, init=False, repr=False, compare=False)   # hold id -> first row

    def row(self, hold: int) -> int:
        """The row of a hold id in this layer's arrays (hold_ids must not change after the first call)."""
        if self._rows is None:
            self._rows = {}
            for i, h in enumerate(self.hold_ids.tolist()):
                self._rows.setdefault(int(h), i)
        try:
            return self._rows[int(hold)]
        except KeyError:
            raise IndexError(f"hold {hold} is not in layer {self.key!r}") from None


class _Graph:
    """The search and repair operations both graphs share; `_g` is the networkx graph."""

    _g: nx.DiGraph

    def shortest_path(self) -> list[tuple] | None:
        """The cheapest node sequence from a start layer to a goal layer, or None if disconnected."""
        try:
            path = nx.dijkstra_path(self._g, SOURCE, SINK, weight="weight")
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            return None
        return path[1:-1]

    def edge_kind(self, a: tuple, b: tuple) -> EdgeKind:
        """The kind of the edge a -> b."""
        return self._g.edges[a, b]["kind"]

    def path_cost(self, path: list[tuple]) -> float:
        """The summed edge weights of a path from the source through `path` to the sink."""
        nodes = [SOURCE, *path, SINK]
        return float(sum(self._g.edges[a, b]["weight"] for a, b in zip(nodes, nodes[1:])))

    def remove(self, item: RemoveEdge | RemoveNode) -> None:
        """Drop an edge or node whose motion failed (nothing if it is already gone)."""
        if isinstance(item, RemoveEdge):
            if self._g.has_edge(item.a, item.b):
                self._g.remove_edge(item.a, item.b)
        elif self._g.has_node(item.node):
            self._g.remove_node(item.node)

    def connected(self, without: EdgeKind | None = None) -> bool:
        """Whether any path joins the source to the sink (no motion checked), optionally with no `without` edge."""
        g = self._g
        if without is not None:
            g = g.copy()
            g.remove_edges_from([(u, v) for u, v, k in self._g.edges(data="kind") if k is without])
        return g.has_node(SOURCE) and g.has_node(SINK) and nx.has_path(g, SOURCE, SINK)

    def _count(self, kind: EdgeKind) -> int:
        return sum(k is kind for k in nx.get_edge_attributes(self._g, "kind").values())


class RegraspGraph(_Graph):
    """Nodes (layer key, hold id); see the module docstring for the edges and weights."""

    def __init__(self, part: str, arm: Arm, robot_arm_indices: np.ndarray, start: Layer, goal: Layer,
                 intermediates: list[Layer] = (), q_current: np.ndarray | None = None,
                 transfer_cost: float = 0.5, regrasp_cost: float = 5.0):
        self.part, self.arm = part, arm
        self.idx = np.asarray(robot_arm_indices)
        self.layers: dict[str, Layer] = {layer.key: layer for layer in (start, goal, *intermediates)}
        self.transfer_cost, self.regrasp_cost = transfer_cost, regrasp_cost
        self._q_arm = {key: np.asarray(layer.q)[:, self.idx] for key, layer in self.layers.items()}
        g = nx.DiGraph()
        g.add_nodes_from((layer.key, int(h)) for layer in self.layers.values() for h in layer.hold_ids)
        # transfer edges: same hold between layers (start -> int -> ... -> goal)
        by_hold: dict[int, list[Layer]] = {}
        for layer in self.layers.values():
            for h in layer.hold_ids.tolist():
                by_hold.setdefault(int(h), []).append(layer)
        edges = []
        for h, layers in by_hold.items():
            distance: dict[tuple[str, str], float] = {}    # |qa - qb| = |qb - qa| exactly: each pair once
            for a in layers:
                for b in layers:
                    if a is b or a.kind is LayerKind.GOAL or b.kind is LayerKind.START:
                        continue
                    pair = (a.key, b.key) if a.key <= b.key else (b.key, a.key)
                    if pair not in distance:
                        distance[pair] = self._distance(a.key, b.key, h)
                    edges.append(((a.key, h), (b.key, h),
                                  {"kind": EdgeKind.TRANSFER, "weight": distance[pair] + self.transfer_cost}))
        # release and regrasp edges through each intermediate layer's hub
        for layer in self.layers.values():
            if layer.kind is LayerKind.INTERMEDIATE:
                hub, half = (layer.key, -1), self.regrasp_cost / 2
                for h in layer.hold_ids.tolist():
                    edges.append(((layer.key, int(h)), hub, {"kind": EdgeKind.RELEASE, "weight": half}))
                    edges.append((hub, (layer.key, int(h)), {"kind": EdgeKind.REGRASP, "weight": half}))
        g.add_edges_from(edges)
        q0 = None if q_current is None else np.asarray(q_current)[self.idx]
        for h in start.hold_ids:
            q = start.q_approach[start.row(int(h))] if start.q_approach is not None else start.q[start.row(int(h))]
            w = 0.0 if q0 is None else float(np.linalg.norm(q[self.idx] - q0))
            g.add_edge(SOURCE, (start.key, int(h)), kind=EdgeKind.PICK, weight=w)
        for h in goal.hold_ids:
            g.add_edge((goal.key, int(h)), SINK, kind=EdgeKind.DONE, weight=0.0)
        self._g = g

    def _distance(self, a: str, b: str, hold: int) -> float:
        """Joint-space distance of the arm between the hold's grasp configurations in layers a and b (exactly
        np.linalg.norm of the difference: the square root of its dot product)."""
        d = self._q_arm[a][self.layers[a].row(hold)] - self._q_arm[b][self.layers[b].row(hold)]
        return math.sqrt(float(d.dot(d)))

    def edges(self) -> list[tuple[tuple, tuple, EdgeKind, float]]:
        """Every edge as (from, to, kind, weight), in insertion order."""
        return [(u, v, d["kind"], d["weight"]) for u, v, d in self._g.edges(data=True)]

    @property
    def size(self) -> dict[str, int]:
        return {"nodes": self._g.number_of_nodes(), "edges": self._g.number_of_edges(),
                "transfer": self._count(EdgeKind.TRANSFER), "layers": len(self.layers)}


def dual_node(arm: Arm, node: tuple) -> tuple:
    """A node of one arm's graph as a node of the part's two-arm graph: (arm value, layer key, hold id)."""
    return node if node in (SOURCE, SINK) else (arm.value, *node)


def arm_node(node: tuple) -> tuple[Arm | None, tuple]:
    """The inverse of `dual_node`: (arm, (layer key, hold id)); (None, node) for the source and the sink."""
    return (None, node) if node in (SOURCE, SINK) else (Arm(node[0]), tuple(node[1:]))


class DualRegraspGraph(_Graph):
    """One part's regrasp graph over both arms: each arm's `RegraspGraph` plus hand-over layers joining them.

    Nodes are (arm value, layer key, hold id). Each hand-over pose k adds, per arm, a GIVE layer "give<k>" (reached
    by CARRY edges from the arm's start and intermediate layers with the same hold: the hand carries the part there)
    and a TAKE layer "take<k>" (left by TRANSFER edges to the arm's intermediate and goal layers with the same hold).
    A HANDOVER edge joins (giver, give<k>, g) to (taker, take<k>, t) for every valid grasp pair; its weight,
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
            g.add_edges_from((dual_node(arm, u), dual_node(arm, v), {"kind": kind, "weight": weight})
                             for u, v, kind, weight in rg.edges())
        q_current = np.asarray(q_current, float)
        for pose in handovers:
            self._add_handover(g, pose, q_current)
        self._g = g

    def _add_handover(self, g: nx.DiGraph, pose, q_current: np.ndarray) -> None:
        rows_of: dict[Arm, dict[int, int]] = {}
        for arm, rg in self.graphs.items():
            give = Layer(f"give{pose.id}", LayerKind.GIVE, pose.X_WP, pose.holds[arm], pose.q[arm],
                         pose.q_approach[arm],
                         extra={"handover": pose.id})
            take = Layer(f"take{pose.id}", LayerKind.TAKE, pose.X_WP, pose.holds[arm], pose.q[arm],
                         pose.q_approach[arm],
                         extra={"handover": pose.id})
            self.layers[(arm, give.key)], self.layers[(arm, take.key)] = give, take
            rows_of[arm] = {int(h): i for i, h in enumerate(pose.holds[arm])}
            idx = rg.idx
            for layer in rg.layers.values():
                for h in np.intersect1d(layer.hold_ids, pose.holds[arm]):
                    h = int(h)
                    d = float(np.linalg.norm(layer.q[layer.row(h)][idx] - pose.q[arm][rows_of[arm][h]][idx]))
                    if layer.kind is not LayerKind.GOAL:
                        g.add_edge((arm.value, layer.key, h), (arm.value, give.key, h), kind=EdgeKind.CARRY,
                                   weight=d + rg.transfer_cost)
                    if layer.kind is not LayerKind.START:
                        g.add_edge((arm.value, take.key, h), (arm.value, layer.key, h), kind=EdgeKind.TRANSFER,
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
                g.add_edge(u, v, kind=EdgeKind.HANDOVER, weight=w)

    def arm_view(self, arm: Arm) -> ArmView:
        """The part of this graph one arm moves in, asked like a `RegraspGraph` with that arm's nodes."""
        return ArmView(self, arm)

    def shortest_handover_path(self) -> list[tuple] | None:
        """The cheapest path (as `shortest_path`) that passes the part between the hands at least once, or None.

        Its first hand-over edge (u, v) minimises d(source, u) + w(u, v) + d(v, sink); an edge whose two halves
        share a node (a walk, not a path) is skipped. Ties go to the edge first in the graph's edge order.
        """
        g = self._g
        if not (g.has_node(SOURCE) and g.has_node(SINK)):
            return None
        d_from, p_from = nx.single_source_dijkstra(g, SOURCE, weight="weight")
        d_to, p_to = nx.single_source_dijkstra(g.reverse(copy=False), SINK, weight="weight")
        best = None
        for u, v, data in g.edges(data=True):
            if data["kind"] is not EdgeKind.HANDOVER or u not in d_from or v not in d_to:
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
            if not len(layer.hold_ids):
                return float("inf")
            return float(np.min(np.linalg.norm(layer.q[:, rg.idx] - q_current[rg.idx], axis=1)))

        give, take = {}, {}
        for arm, rg in graphs.items():
            start, goal = rg.layers["start"], rg.layers["goal"]
            picks = [w + min(float(np.linalg.norm(start.q[start.row(v[1])][rg.idx] - q_current[rg.idx])),
                             rg.transfer_cost + rg.regrasp_cost)
                     for _, v, w in rg._g.out_edges(SOURCE, data="weight")]
            give[arm] = min(picks, default=float("inf")) + rg.transfer_cost
            take[arm] = handover_cost + rg.transfer_cost + min(gap(rg, goal), rg.regrasp_cost, handover_cost)
        return min((give[g] + take[t] for g in graphs for t in graphs if g != t), default=float("inf"))

    @property
    def size(self) -> dict[str, int]:
        return {"nodes": self._g.number_of_nodes(), "edges": self._g.number_of_edges(),
                "handover": self._count(EdgeKind.HANDOVER), "layers": len(self.layers)}


class ArmView:
    """One arm's layers and edges of a `DualRegraspGraph`, looked up by that arm's (layer key, hold) nodes."""

    def __init__(self, dual: DualRegraspGraph, arm: Arm):
        self.dual, self.arm = dual, arm
        self.layers = {key: layer for (a, key), layer in dual.layers.items() if a == arm}

    def edge_kind(self, a: tuple, b: tuple) -> EdgeKind:
        """The kind of the edge a -> b of this arm."""
        return self.dual.edge_kind(dual_node(self.arm, a), dual_node(self.arm, b))
