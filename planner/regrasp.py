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
