"""A per-arm roadmap of the static cell, searched lazily: joint-space motions without a tree grown per query.

`build_roadmap` samples configurations of one arm (seeded, deterministic) that are collision-free in the static
cell — table, torso, obstacles, the other joints as given (the other arm at rest), no parts, jaws fully open —
and links each to its k nearest neighbours. Edges are not checked when built. `search` answers a query in the
scene as it is now (parts placed or held, jaw openings): it joins the start and goal to their nearest nodes,
runs Dijkstra, checks the nodes and edges of the best path at a coarse step (the states of an edge in bisection
order, so a blocked edge fails after a few checks), drops the edges that fail and searches again, then pulls the
path tight with straight shortcuts (also tested at the coarse step first) and checks only the segments kept at the
full step. Every state on the answer was checked in the current scene at the query's clearance and step, so the
answer needs no other check; a roadmap that finds nothing lets the caller fall back.

Roadmaps are plain arrays (`arrays` / `from_arrays`), so a cache can keep them on disk without pickle.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from planner.collision import CollisionWorkspace
from planner.errors import PlannerError
from planner.robot import Arm

ROADMAP_VERSION = 1
COARSE = 8.0        # the coarse pass checks states this many full steps apart


@dataclass(frozen=True)
class RoadmapSettings:
    """Size and reach of a roadmap (angles rad, lengths m)."""

    nodes: int = 1500
    neighbours: int = 12              # k nearest nodes linked to each node
    connect: int = 12                 # nearest nodes tried for the query's start and goal
    clearance_m: float = 0.015        # margin of the node test (the query checks again at its own margin)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.nodes < 2 or self.neighbours < 1 or self.connect < 1:
            raise PlannerError(f"RoadmapSettings: nodes = {self.nodes} must be >= 2, neighbours = {self.neighbours} "
                               f"and connect = {self.connect} >= 1")
        if not (np.isfinite(self.clearance_m) and self.clearance_m >= 0):
            raise PlannerError(f"RoadmapSettings.clearance_m = {self.clearance_m!r}: must be finite and >= 0")


@dataclass
class Roadmap:
    """Nodes (N, 6) of one arm's joints and each node's k nearest neighbours (N, k); `q_fixed` is the full
    configuration whose other joints the nodes were tested with."""

    arm: Arm
    q_fixed: np.ndarray
    nodes: np.ndarray
    neighbours: np.ndarray
    _tree: cKDTree | None = field(default=None, repr=False)
    _edges: tuple | None = field(default=None, repr=False)
    _layout: tuple | None = field(default=None, repr=False)

    def applies_to(self, robot, q: np.ndarray) -> bool:
        """Whether configuration q has the other joints the roadmap was built with."""
        others = np.setdiff1d(np.arange(robot.nq), robot.arm_indices[self.arm])
        return bool(np.all(np.abs(q[others] - self.q_fixed[others]) <= 1e-9))

    @property
    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.nodes)
        return self._tree

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Undirected node-node edges (u < v) with their joint-space lengths, each pair once."""
        if self._edges is None:
            n, k = self.neighbours.shape
            rows, cols = np.repeat(np.arange(n), k), self.neighbours.reshape(-1)
            pair = np.unique(np.minimum(rows, cols) * n + np.maximum(rows, cols))
            u, v = pair // n, pair % n
            self._edges = (u, v, np.linalg.norm(self.nodes[u] - self.nodes[v], axis=1) + 1e-9)
        return self._edges

    @property
    def layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """CSR layout of a query's directed graph over the nodes plus start S = n and goal G = n + 1: both
        directions of every edge, and a slot from every node to S and G and back. Returns indptr, indices, the
        edge index of each entry (-1 for a start/goal slot) and the entry of each slot (node→S, node→G, S→node,
        G→node: 4n), so a query fills in its own start and goal links without building a graph."""
        if self._layout is None:
            n = len(self.nodes)
            u, v, _ = self.edges
            e = np.arange(len(u))
            nodes, S, G = np.arange(n), np.full(n, n), np.full(n, n + 1)
            rows = np.concatenate([u, v, nodes, nodes, S, G])
            cols = np.concatenate([v, u, S, G, nodes, nodes])
            edge = np.concatenate([e, e, np.full(4 * n, -1)])
            order = np.lexsort((cols, rows))
            rank = np.empty(len(order), np.int64)          # the entry each unsorted row went to
            rank[order] = np.arange(len(order))
            slot_entry = rank[2 * len(u):]
            indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n + 2))]).astype(np.int32)
            self._layout = (indptr, cols[order].astype(np.int32), edge[order], slot_entry)
        return self._layout

    def arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (for `np.savez`)."""
        return {"version": np.array(ROADMAP_VERSION), "arm": np.array(self.arm.value), "q_fixed": self.q_fixed,
                "nodes": self.nodes, "neighbours": self.neighbours}

    @classmethod
    def from_arrays(cls, arrays) -> "Roadmap":
        """Inverse of `arrays`; PlannerError on a wrong version, missing keys or inconsistent shapes."""
        try:
            if int(arrays["version"]) != ROADMAP_VERSION:
                raise PlannerError(f"roadmap version {int(arrays['version'])}, expected {ROADMAP_VERSION}")
            rm = cls(Arm(str(arrays["arm"])), np.array(arrays["q_fixed"], float), np.array(arrays["nodes"], float),
                     np.array(arrays["neighbours"], np.int64))
        except (KeyError, ValueError) as exc:
            raise PlannerError(f"not a roadmap: {exc}") from None
        n = len(rm.nodes)
        if (rm.nodes.ndim != 2 or rm.nodes.shape[1] != 6 or rm.neighbours.shape[0] != n or rm.neighbours.ndim != 2
                or (n and (rm.neighbours.min() < 0 or rm.neighbours.max() >= n)) or not np.all(np.isfinite(rm.nodes))):
            raise PlannerError("roadmap arrays have inconsistent shapes or values")
        return rm


def build_roadmap(workspace: CollisionWorkspace, arm: Arm, q_fixed: np.ndarray,
                  settings: RoadmapSettings = RoadmapSettings()) -> Roadmap:
    """Sample `settings.nodes` free configurations of `arm` in the workspace as it is (it should hold the static
    cell only) with the other joints at q_fixed, and link each to its nearest neighbours."""
    robot = workspace.robot
    arm = Arm.parse(arm)
    q_fixed = np.asarray(q_fixed, float)
    if q_fixed.shape != (robot.nq,) or not np.all(np.isfinite(q_fixed)):
        raise PlannerError(f"q_fixed must be a finite ({robot.nq},) configuration; got shape {q_fixed.shape}")
    idx = robot.arm_indices[arm]
    lo, hi = robot.lower[idx], robot.upper[idx]
    rng = np.random.default_rng(settings.seed)
    caller = workspace.clearance_m
    from planner.motion import set_motion_clearance

    set_motion_clearance(workspace, arm, settings.clearance_m)
    try:
        nodes, q = [], q_fixed.copy()
        for _ in range(50):    # batches until enough free samples (bounded: a cell with no free space fails)
            batch = rng.uniform(lo, hi, (settings.nodes, len(idx)))
            for row in batch:
                q[idx] = row
                if not workspace.in_collision(q):
                    nodes.append(row)
                    if len(nodes) == settings.nodes:
                        break
            if len(nodes) == settings.nodes:
                break
    finally:
        workspace.set_clearance(caller)
    if len(nodes) < 2:
        raise PlannerError(f"roadmap of the {arm.value} arm: fewer than 2 free configurations in "
                           f"{50 * settings.nodes} samples")
    nodes = np.array(nodes)
    k = min(settings.neighbours, len(nodes) - 1)
    _, nbr = cKDTree(nodes).query(nodes, k=k + 1)
    return Roadmap(arm, q_fixed.copy(), nodes, np.asarray(nbr[:, 1:], np.int64))


def bisection_order(n: int) -> np.ndarray:
    """Indices 0..n-1 in coarse-to-fine order (middle first, then the quarter points, ...); read-only."""
    return _bisection_order(int(n))


@functools.lru_cache(maxsize=4096)
def _bisection_order(n: int) -> np.ndarray:
    order, seen, step = [], set(), n
    while step >= 1:
        for i in range(step // 2, n, max(step, 1)):
            if i not in seen:
                seen.add(i)
                order.append(i)
        step //= 2
    order += [i for i in range(n) if i not in seen]
    out = np.array(order, dtype=np.int64)
    out.flags.writeable = False
    return out


class _EdgeChecker:
    """Checks straight joint segments of one arm in the workspace as it is, at ≤ step per joint; counts calls."""

    def __init__(self, workspace: CollisionWorkspace, q_base: np.ndarray, idx: np.ndarray, step: float):
        self.ws, self.q, self.idx, self.step = workspace, q_base.copy(), idx, step
        self.calls = 0

    def free(self, a: np.ndarray, b: np.ndarray, ends: bool = False, coarse: float = 1.0) -> bool:
        """Whether the segment a → b (arm joints) is free at the step (`ends` also checks a and b); `coarse` > 1
        checks only the states of a `coarse` times larger step (a quick test before the full one)."""
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / (self.step * coarse))))
        s = np.arange(0 if ends else 1, n + 1 if ends else n) / n
        Q = np.repeat(self.q[None], len(s), axis=0)      # every state at once, in bisection order
        Q[:, self.idx] = a + s[bisection_order(len(s)), None] * (b - a)
        in_collision = self.ws.in_collision
        for k, q in enumerate(Q):
            if in_collision(q):
                self.calls += k + 1
                return False
        self.calls += len(Q)
        return True


def search(roadmap: Roadmap, workspace: CollisionWorkspace, qs: np.ndarray, qg: np.ndarray, step_rad: float,
           deadline: float, max_rounds: int = 60) -> tuple[np.ndarray | None, int]:
    """Full-configuration path qs → qg through the roadmap, free in the workspace as it is (its clearance, parts,
    openings) at ≤ step_rad per joint, or None; plus the number of collision checks made."""
    robot = workspace.robot
    idx = robot.arm_indices[roadmap.arm]
    nodes, n = roadmap.nodes, len(roadmap.nodes)
    check = _EdgeChecker(workspace, qs, idx, step_rad)
    a, b = qs[idx], qg[idx]
    S, G = n, n + 1
    k = min(n, roadmap.neighbours.shape[1])
    _, near_s = roadmap.tree.query(a, k=k)
    _, near_g = roadmap.tree.query(b, k=k)
    near_s, near_g = np.atleast_1d(near_s), np.atleast_1d(near_g)
    _, _, w0 = roadmap.edges
    E = len(w0)
    # edges 0..E-1 of the roadmap, E..E+k-1 from the start, E+k..E+2k-1 to the goal, E+2k a blocked sentinel
    pts = np.vstack([nodes, a, b])
    w = np.concatenate([w0, np.linalg.norm(nodes[near_s] - a, axis=1) + 1e-9,
                        np.linalg.norm(nodes[near_g] - b, axis=1) + 1e-9, [np.inf]])
    # one directed graph with both directions of every edge (the roadmap's fixed layout); a blocked edge and an
    # unused start/goal slot get an infinite weight
    indptr, indices, layout_edge, slot_entry = roadmap.layout
    entry_edge = np.where(layout_edge >= 0, layout_edge, E + 2 * k)
    links = np.arange(E, E + k)
    entry_edge[slot_entry[near_s]] = links                  # node → S
    entry_edge[slot_entry[2 * n + near_s]] = links          # S → node
    entry_edge[slot_entry[n + near_g]] = links + k          # node → G
    entry_edge[slot_entry[3 * n + near_g]] = links + k      # G → node
    entry_w = w[entry_edge]
    graph = csr_matrix((entry_w.copy(), indices, indptr), shape=(n + 2, n + 2))
    status = np.zeros(len(w), np.int8)           # 0 unknown, 1 free, -1 blocked (in this scene)
    status[-1] = -1
    coarse_ok = np.zeros(len(w), bool)           # passed the coarse pass
    node_ok = np.zeros(n + 2, np.int8)
    node_ok[[S, G]] = 1

    def edge_of(i: int, j: int) -> int:
        row = slice(indptr[i], indptr[i + 1])
        return int(entry_edge[row][np.searchsorted(indices[row], j)])

    def block_node(node: int) -> None:
        status[entry_edge[indptr[node]:indptr[node + 1]]] = -1

    straight = float(np.linalg.norm(b - a)) + 1e-9
    limit = 2.0 * straight
    for _ in range(max_rounds):
        if time.perf_counter() > deadline:
            return None, check.calls
        graph.data = np.where(status[entry_edge] >= 0, entry_w, np.inf)
        # Dijkstra stopped at a bound on the distance to the goal (the last round's, which blocking only
        # lengthens), raised until the goal is reached or no bound is left: the same path as without a bound
        while True:
            dist, pred = dijkstra(graph, directed=True, indices=S, return_predecessors=True, limit=limit)
            if np.isfinite(dist[G]) or not np.isfinite(limit):
                break
            limit = 2.0 * limit if limit < 64.0 * straight else np.inf
        if not np.isfinite(dist[G]):
            return None, check.calls
        limit = 1.25 * dist[G]
        path = [G]
        while path[-1] != S:
            path.append(int(pred[path[-1]]))
        path.reverse()
        edges = [(i, j, edge_of(i, j)) for i, j in zip(path[:-1], path[1:])]
        blocked = False
        # coarse to fine: the path's nodes, its unknown edges at a coarse step, then the full step on the segments of
        # the answer only (pulled tight first: edges a shortcut replaces are never checked finely)
        for i, j, e in edges:
            for node in (i, j):
                if node_ok[node] == 0:
                    check.q[idx] = pts[node]
                    check.calls += 1
                    node_ok[node] = -1 if workspace.in_collision(check.q) else 1
                if node_ok[node] < 0:
                    block_node(node)
                    blocked = True
            if blocked:
                break
        for i, j, e in edges:
            if blocked:
                break
            if status[e] == 0 and not coarse_ok[e]:
                if check.free(pts[i], pts[j], ends=False, coarse=COARSE):
                    coarse_ok[e] = True
                else:
                    status[e] = -1
                    blocked = True
        if blocked:
            continue
        keep = _pull_tight(pts[path], [e for _, _, e in edges], status, check)
        if keep is not None:
            full = np.broadcast_to(qs, (len(keep), robot.nq)).copy()
            full[:, idx] = pts[np.asarray(path)[keep]]
            full[0], full[-1] = qs, qg
            return full, check.calls
    return None, check.calls


def _pull_tight(P: np.ndarray, edges: list[int], status: np.ndarray, check: _EdgeChecker) -> list[int] | None:
    """Greedy string pulling of the path P (its edges passed the coarse step): from each kept point, jump to the
    farthest later point whose shortcut passes the coarse step; then check the kept segments at the full step. A
    shortcut failing there is dropped and the pulling redone; an edge of P failing there is marked blocked in
    `status` and None returned. Returns the indices of P kept."""
    coarse: dict[tuple[int, int], bool] = {}
    bad: set[tuple[int, int]] = set()
    while True:    # ends: each pass returns or adds a shortcut to `bad`
        keep, i = [0], 0
        while i < len(P) - 1:
            for j in range(len(P) - 1, i, -1):
                if j == i + 1:
                    break
                if (i, j) in bad:
                    continue
                if (i, j) not in coarse:
                    coarse[(i, j)] = check.free(P[i], P[j], ends=False, coarse=COARSE)
                if coarse[(i, j)]:
                    break
            keep.append(j)
            i = j
        for i, j in zip(keep[:-1], keep[1:]):
            if j == i + 1:
                e = edges[i]
                if status[e] == 0:
                    status[e] = 1 if check.free(P[i], P[j], ends=False) else -1
                if status[e] < 0:
                    return None
            elif not check.free(P[i], P[j], ends=False):
                bad.add((i, j))
                break
        else:
            return keep
