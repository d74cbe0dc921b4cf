"""The regrasp graph's edges and weights against a brute-force construction from the layers."""

from __future__ import annotations

import numpy as np

from planner.regrasp import SINK, SOURCE, EdgeKind, Layer, LayerKind, RegraspGraph
from planner.robot import Arm


def _layer(rng, key, kind, holds, nq=15):
    return Layer(key, kind, np.eye(4), np.asarray(holds, np.int64), rng.normal(size=(len(holds), nq)),
                 rng.normal(size=(len(holds), nq)))


def test_transfer_edges_and_weights_match_a_brute_force_construction():
    rng = np.random.default_rng(0)
    idx = np.arange(3, 9)
    start = _layer(rng, "start", LayerKind.START, [0, 3, 4, 9])
    goal = _layer(rng, "goal", LayerKind.GOAL, [3, 9, 12])
    mids = [_layer(rng, f"int{k}", LayerKind.INTERMEDIATE, sorted(rng.choice(14, 6, replace=False)))
            for k in range(3)]
    q0 = rng.normal(size=15)
    g = RegraspGraph("peg", Arm.RIGHT, idx, start, goal, mids, q0)
    layers = [start, goal, *mids]
    expected = []
    holds = list(dict.fromkeys(int(h) for L in layers for h in L.hold_ids))
    for h in holds:
        have = [L for L in layers if h in L.hold_ids]
        for a in have:
            for b in have:
                if a is b or a.kind is LayerKind.GOAL or b.kind is LayerKind.START:
                    continue
                qa, qb = a.q[list(a.hold_ids).index(h)][idx], b.q[list(b.hold_ids).index(h)][idx]
                expected.append(((a.key, h), (b.key, h), EdgeKind.TRANSFER, float(np.linalg.norm(qa - qb)) + 0.5))
    # networkx lists edges by source node (nodes in insertion order), each node's in the order they were added
    order = {n: i for i, n in enumerate(dict.fromkeys((L.key, int(h)) for L in layers for h in L.hold_ids))}
    expected.sort(key=lambda e: order[e[0]])          # a stable sort keeps each node's insertion order
    got = [e for e in g.edges() if e[2] is EdgeKind.TRANSFER]
    assert got == expected       # same order, bit-identical weights
    hubs = [e for e in g.edges() if e[2] in (EdgeKind.RELEASE, EdgeKind.REGRASP)]
    assert len(hubs) == 2 * sum(len(m.hold_ids) for m in mids) and all(e[3] == 2.5 for e in hubs)
    picks = {v: w for u, v, k, w in g.edges() if u == SOURCE}
    assert picks == {("start", int(h)): float(np.linalg.norm(start.q_approach[i][idx] - q0[idx]))
                     for i, h in enumerate(start.hold_ids)}
    assert {u for u, v, k, w in g.edges() if v == SINK} == {("goal", int(h)) for h in goal.hold_ids}


def test_a_layer_row_is_the_first_row_of_the_hold():
    layer = Layer("int0", LayerKind.INTERMEDIATE, np.eye(4), np.array([4, 7, 4]), np.zeros((3, 2)), None)
    assert layer.row(4) == 0 and layer.row(7) == 1
