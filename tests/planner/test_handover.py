"""Hand-over as a regrasp (issue 19): sampled hand-over poses, the two-arm regrasp graph, and the upside-down peg.

Hand-over pairs are re-checked here from first principles: forward kinematics against the grasp poses (both IKs
valid), and python-fcl boxes of both grippers against each other and against the part's mesh in all three states
of a hand-over (the grippers never collide).
"""

from __future__ import annotations

import fcl
import numpy as np
import pytest

from cell.build import Cell
from cell.planning import build_problem
from planner.accessible import AccessSettings, GraspAccessibility
from planner.handover import HandoverSettings, handover_pose, handover_rotations, sample_handover_poses
from planner.regrasp import DualRegraspGraph, EdgeKind, Layer, LayerKind, RegraspGraph, RemoveEdge
from planner.robot import Arm
from tests.conftest import ASSETS

HANDOVER_CELL = ASSETS / "demo_cell_handover.yaml"
TURN = np.diag([-1.0, -1.0, 1.0, 1.0])   # pi about z_G: the same two contacts, fingers swapped


def test_hand_over_orientations_are_the_24_axis_aligned_rotations():
    R = handover_rotations()
    assert R.shape == (24, 3, 3)
    np.testing.assert_allclose(R @ np.transpose(R, (0, 2, 1)), np.tile(np.eye(3), (24, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert np.allclose(np.abs(R).sum(axis=(1, 2)), 3.0)            # entries are 0 or ±1
    assert len({tuple(np.round(r, 6).ravel()) for r in R}) == 24
    # the ones that lay the part's z axis horizontal come first
    assert np.all(np.abs(R[:16, 2, 2]) < 1e-9) and np.all(np.abs(R[16:, 2, 2]) > 0.5)


def test_hand_over_poses_sit_above_the_table_in_front_of_the_robot():
    s = HandoverSettings(positions_xy_m=((0.40, 0.0), (0.35, 0.05)), height_above_table_m=0.2)
    X = sample_handover_poses(-0.15, s)
    assert X.shape == (48, 4, 4)
    np.testing.assert_allclose(X[:, 2, 3], 0.05)
    assert {tuple(p) for p in np.round(X[:, :2, 3], 9)} == {(0.40, 0.0), (0.35, 0.05)}


@pytest.fixture(scope="module")
def cell():
    return Cell.load(HANDOVER_CELL)


@pytest.fixture(scope="module")
def peg_poses(cell):
    """Two hand-over poses of the peg (axis horizontal) with every grasp pair the filter keeps."""
    problem = build_problem(cell)
    access = GraspAccessibility(cell.robot, cell.world, cell.q_rest, AccessSettings(approach_distance_m=0.06))
    X = sample_handover_poses(cell.config.table.height_m)
    poses = [handover_pose(access, cell.world, "peg", problem.grasps["peg"], k, X[k]) for k in (0, 5)]
    return problem, access, poses


def _gripper_objects(gripper, X_WG: np.ndarray, opening: float) -> list[fcl.CollisionObject]:
    out = []
    for _, X_GB, size in gripper.boxes(opening):
        X = X_WG @ X_GB
        out.append(fcl.CollisionObject(fcl.Box(*size), fcl.Transform(X[:3, :3], X[:3, 3])))
    return out


def _hits(a: list, b: list) -> bool:
    return any(fcl.collide(x, y, fcl.CollisionRequest(), fcl.CollisionResult()) for x in a for y in b)


@pytest.mark.slow
def test_hand_over_pairs_have_valid_iks_and_grippers_that_never_collide(cell, peg_poses):
    problem, access, poses = peg_poses
    robot, gripper, grasps = cell.robot, cell.robot.gripper, problem.grasps["peg"]
    mesh = cell.world.part_meshes["peg"]
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    bvh.endModel()
    checked = 0
    for pose in poses:
        assert len(pose.pairs), f"no hand-over pair at pose {pose.id}"
        part = [fcl.CollisionObject(bvh, fcl.Transform(pose.X_WP[:3, :3], pose.X_WP[:3, 3]))]
        for ri, li in pose.pairs:
            state = {}
            for arm, row in ((Arm.RIGHT, ri), (Arm.LEFT, li)):
                hold = int(pose.holds[arm][row])
                g = int(np.flatnonzero(grasps.ids == hold // 2)[0])
                X_WG = pose.X_WP @ grasps.X_PG[g] @ (TURN if hold % 2 else np.eye(4))
                q, q_app = pose.q[arm][row], pose.q_approach[arm][row]
                assert robot.within_limits(q) and robot.within_limits(q_app)
                np.testing.assert_allclose(robot.fk_tcp(arm, q), X_WG, atol=2e-4)           # the IK reaches it
                back = X_WG.copy()
                back[:3, 3] -= 0.06 * X_WG[:3, 2]
                np.testing.assert_allclose(robot.fk_tcp(arm, q_app), back, atol=2e-4)     # and the pre-grasp
                width = min(float(grasps.widths[g]), gripper.max_opening_m)
                opened = min(width + gripper.open_margin_m, gripper.max_opening_m)
                state[arm] = {"grasp_open": _gripper_objects(gripper, X_WG, opened),
                              "grasp_closed": _gripper_objects(gripper, X_WG, width),
                              "back": _gripper_objects(gripper, back, opened)}
            R, L = state[Arm.RIGHT], state[Arm.LEFT]
            assert not _hits(R["grasp_open"], L["grasp_open"]), "grippers collide around the part"
            assert not _hits(R["back"], L["grasp_closed"]), "right pre-grasp hits the left hand"
            assert not _hits(L["back"], R["grasp_closed"]), "left pre-grasp hits the right hand"
            for s in (R, L):   # the open hand clears the part at its grasp and its pre-grasp
                assert not _hits(s["grasp_open"], part) and not _hits(s["back"], part)
            checked += 1
    assert checked >= 20


# -- the two-arm graph, on plain data -------------------------------------------------------------------------
NQ = 15
IDX = {Arm.RIGHT: np.arange(3, 9), Arm.LEFT: np.arange(9, 15)}


def _layer(key: str, holds: list[int], q_value: float = 0.0) -> Layer:
    kind = {"start": LayerKind.START, "goal": LayerKind.GOAL}.get(key, LayerKind.INTERMEDIATE)
    return Layer(key, kind, np.eye(4), np.array(holds, np.int64), np.full((len(holds), NQ), q_value), None)


class _Pose:
    """A hand-over pose as the graph reads it: holds and configurations per arm, and the valid pairs."""

    def __init__(self, right: list[int], left: list[int], pairs: list[tuple[int, int]]):
        self.id, self.X_WP = 0, np.eye(4)
        self.holds = {Arm.RIGHT: np.array(right, np.int64), Arm.LEFT: np.array(left, np.int64)}
        self.q = {a: np.zeros((len(h), NQ)) for a, h in self.holds.items()}
        self.q_approach = self.q
        self.pairs = np.array(pairs, np.int64).reshape(-1, 2)

    def pair_holds(self):
        return np.stack([self.holds[Arm.RIGHT][self.pairs[:, 0]], self.holds[Arm.LEFT][self.pairs[:, 1]]], axis=1)


def _graphs(right_intermediates=()):
    """The right arm reaches the part's start (hold 2) but not its goal; the left arm only the goal (hold 10)."""
    right = RegraspGraph("peg", Arm.RIGHT, IDX[Arm.RIGHT], _layer("start", [2]), _layer("goal", [4]),
                         list(right_intermediates), np.zeros(NQ))
    left = RegraspGraph("peg", Arm.LEFT, IDX[Arm.LEFT], _layer("start", []), _layer("goal", [10]), (), np.zeros(NQ))
    return {Arm.RIGHT: right, Arm.LEFT: left}


def test_a_hand_over_edge_connects_the_two_arms_graphs():
    graphs = _graphs()
    assert all(g.shortest_path() is None for g in graphs.values())     # neither arm alone
    assert DualRegraspGraph("peg", graphs, [_Pose([2], [10], [])], np.zeros(NQ)).shortest_path() is None
    dual = DualRegraspGraph("peg", graphs, [_Pose([2, 6], [10], [(0, 0), (1, 0)])], np.zeros(NQ))
    path = dual.shortest_path()
    assert path == [("right", "start", 2), ("right", "give0", 2), ("left", "take0", 10), ("left", "goal", 10)]
    assert dual.edge_kind(path[1], path[2]) is EdgeKind.HANDOVER
    dual.remove(RemoveEdge(path[1], path[2]))
    assert dual.shortest_path() is None and not dual.connected()


def test_the_cheaper_of_a_table_regrasp_and_a_hand_over_is_chosen():
    # the right arm alone: start (2) -> placement int0 -> regrasp to hold 4 -> goal; or the hand-over to the left
    graphs = _graphs([_layer("int0", [2, 4])])
    pose = _Pose([2], [10], [(0, 0)])
    table = DualRegraspGraph("peg", graphs, [pose], np.zeros(NQ), handover_cost=8.0)   # > regrasp_cost 5
    path = table.shortest_path()
    assert [n[1] for n in path] == ["start", "int0", "int0", "int0", "goal"] and {n[0] for n in path} == {"right"}
    cheap = DualRegraspGraph("peg", graphs, [pose], np.zeros(NQ), handover_cost=1.0)
    path = cheap.shortest_path()
    assert [n[1] for n in path] == ["start", "give0", "take0", "goal"]
    assert cheap.path_cost(path) < cheap.path_cost([("right", "start", 2), ("right", "int0", 2), ("right", "int0", -1),
                                                    ("right", "int0", 4), ("right", "goal", 4)])


def test_the_cheapest_path_with_a_hand_over_and_its_cost_by_hand():
    # right: start (2) -> int0 -> regrasp to 4 -> goal, every joint at 0: 0 + 0.5 + 5 + 0.5 = 6.0
    # hand-over: the left hand takes at q = 1 on each of its 6 joints (distance sqrt 6 from rest), goal at 1 too:
    #   pick 0 + carry 0.5 + (cost + sqrt 6 + 0) + transfer 0.5 = cost + 1 + sqrt 6
    graphs = _graphs([_layer("int0", [2, 4])])
    graphs[Arm.LEFT] = RegraspGraph("peg", Arm.LEFT, IDX[Arm.LEFT], _layer("start", []), _layer("goal", [10], 1.0),
                                    (), np.zeros(NQ))
    pose = _Pose([2], [10], [(0, 0)])
    pose.q[Arm.LEFT][:] = 1.0
    table_path = [("right", "start", 2), ("right", "int0", 2), ("right", "int0", -1), ("right", "int0", 4),
                  ("right", "goal", 4)]
    hand_path = [("right", "start", 2), ("right", "give0", 2), ("left", "take0", 10), ("left", "goal", 10)]
    for cost in (1.0, 8.0):
        dual = DualRegraspGraph("peg", graphs, [pose], np.zeros(NQ), handover_cost=cost)
        assert dual.path_cost(table_path) == pytest.approx(6.0)
        assert dual.shortest_handover_path() == hand_path
        assert dual.path_cost(hand_path) == pytest.approx(cost + 1 + np.sqrt(6))
        assert dual.shortest_path() == (hand_path if cost + 1 + np.sqrt(6) < 6.0 else table_path)
        # the bound known before any hand-over pose: the right hand gives (pick 0, start at rest: 0, carry 0.5),
        # the left takes (cost + 0.5 + min(its goal sqrt 6 from rest, regrasp 5, cost)); the left cannot give
        floor = DualRegraspGraph.handover_floor(graphs, cost, np.zeros(NQ))
        assert floor == pytest.approx(0.5 + cost + 0.5 + min(np.sqrt(6), 5.0, cost))
        assert floor <= dual.path_cost(hand_path) + 1e-12
    assert graphs[Arm.RIGHT].path_cost([n[1:] for n in table_path]) == pytest.approx(6.0)
    assert DualRegraspGraph("peg", graphs, [], np.zeros(NQ)).shortest_handover_path() is None


@pytest.mark.parametrize("bad", [{"handover_cost": -1.0}, {"handover_cost": float("nan")}, {"handover_chunk": 0},
                                 {"handover_height_m": 0.0}, {"handover_positions_xy_m": ()},
                                 {"handover_positions_xy_m": ((0.4, float("inf")),)}])
def test_bad_hand_over_options_fail_early_with_the_key_named(bad):
    from planner.errors import PlannerError
    from planner.problem import PlannerOptions

    with pytest.raises(PlannerError, match="handover|positions_xy_m|height_above_table_m"):
        PlannerOptions(**bad)


def test_removals_lift_to_the_two_arm_graph_and_connectivity_can_ignore_hand_overs():
    from planner.regrasp import RemoveNode

    graphs = _graphs()
    dual = DualRegraspGraph("peg", graphs, [_Pose([2], [10], [(0, 0)])], np.zeros(NQ))
    assert dual.connected() and not dual.connected(without=EdgeKind.HANDOVER)   # only the hand-over links them
    assert RemoveEdge(("start", 2), ("give0", 2)).lifted(Arm.RIGHT) == RemoveEdge(("right", "start", 2),
                                                                                   ("right", "give0", 2))
    dual.remove(RemoveNode(("left", "goal", 10)))
    assert not dual.connected() and dual.shortest_path() is None
    dual.remove(RemoveNode(("left", "goal", 10)))    # already gone: nothing happens
