"""The motions along a two-arm regrasp path: single-arm stretches joined by hand-overs in the air.

A path of a `DualRegraspGraph` is cut at its `handover` edges into stretches of one arm each; every stretch is
planned by `PathRealizer.realize` (picks, table regrasps, carries), the giving stretch ending with the part held
at the hand-over pose. A hand-over then runs, one arm moving at a time:
  1. the taker goes to its pre-grasp and approaches along its approach axis while the giver holds still
     (TRANSIT, TAKE; the part rides in the giver's hand, the giver is an obstacle where it stands);
  2. the taker closes, then the giver opens (gripper events in that order: the part is never free);
  3. the giver backs off along its own approach axis (GIVE) and goes back to rest, the part now in the taker's hand;
  4. the taker's stretch carries the part on (to the goal or a table layer) and the taker goes back to rest.
Every motion is planned with both arms' links, both grippers and the held part in the collision world. A failed
motion raises `MotionFailed` naming the two-arm graph's edge or node to remove.
"""

from __future__ import annotations

import numpy as np

from planner.grasps import GraspSet
from planner.plan import MotionSegment, PartPlan, SegmentKind
from planner.realize import MotionFailed, PathRealizer, grasp_of, grasp_row
from planner.regrasp import DualRegraspGraph, EdgeKind, Layer, LayerKind, RemoveEdge, arm_node, dual_node
from planner.robot import Arm


def stretches(dual: DualRegraspGraph, path: list[tuple]) -> list[tuple[Arm, list[tuple]]]:
    """The path cut at its hand-over edges: (arm, that arm's (layer key, hold) nodes) per stretch."""
    out: list[tuple[Arm, list[tuple]]] = []
    prev = None
    for node in path:
        arm, local = arm_node(node)
        if prev is None or dual.edge_kind(prev, node) is EdgeKind.HANDOVER:
            out.append((arm, []))
        out[-1][1].append(local)
        prev = node
    return out


def realize_dual(r: PathRealizer, part: str, grasps: GraspSet, dual: DualRegraspGraph, path: list[tuple],
                 others: dict[str, np.ndarray], q0: np.ndarray, q_rest: np.ndarray, insertion: bool,
                 jaws: dict[Arm, float]) -> tuple[list[MotionSegment], PartPlan, np.ndarray]:
    """Plan every motion along a two-arm path (module docstring); returns (segments, PartPlan, final X_WP).

    `q0` is where the robot starts, `q_rest` the configuration each arm goes back to, `jaws` every arm's opening.
    """
    robot = r.robot
    runs = stretches(dual, path)
    q, jaws = np.asarray(q0, float).copy(), dict(jaws)
    segments: list[MotionSegment] = []
    grasp_ids, arms, placements = [], [], []
    held_start = None
    X_final = None
    for i, (arm, nodes) in enumerate(runs):
        last = i == len(runs) - 1
        q_home = robot.with_arm_q(arm, q, robot.arm_q(arm, q_rest))
        try:
            segs, plan, X_final = r.realize(part, grasps, arm, dual.arm_view(arm), nodes, others, q,
                                            insertion and last, jaws, held_start=held_start, q_home=q_home,
                                            home=last)
        except MotionFailed as fail:
            raise MotionFailed(fail.remove.lifted(arm), fail.reason) from None
        segments += segs
        q = np.asarray(segs[-1].path[-1], float).copy()
        grasp_ids += plan.grasp_ids
        arms += [arm] * len(plan.grasp_ids)
        placements += [_placement_name(dual.layers[(arm, key)]) for key in plan.placements]
        if last:
            break
        taker, take_nodes = runs[i + 1]
        ho, q, held_start, jaws = _handover(r, part, grasps, dual, arm, nodes[-1], taker, take_nodes[0], q, others,
                                            jaws, q_rest, np.asarray(segs[-1].X_GP, float))
        segments += ho
        grasp_ids.append(int(grasp_of(held_start[1])))
        arms.append(taker)
    return segments, PartPlan(part, arms[-1], grasp_ids, placements, arms), X_final


def _placement_name(layer: Layer) -> str:
    """A layer's name in plans: a hand-over pose is "handover<k>", every other layer its key."""
    return f"handover{layer.extra['handover']}" if layer.kind is LayerKind.GIVE else layer.key


def _handover(r: PathRealizer, part: str, grasps: GraspSet, dual: DualRegraspGraph, giver: Arm, give_node: tuple,
              taker: Arm, take_node: tuple, q: np.ndarray, others: dict[str, np.ndarray], jaws: dict[Arm, float],
              q_rest: np.ndarray, X_GP_giver: np.ndarray):
    """Steps 1–3 of the module docstring from `q` (the giver holding the part at the hand-over pose).

    Returns (segments, q after them, (X_GP, hold) of the taker's grasp, every arm's jaw opening).
    """
    robot, o, gripper = r.robot, r.o, r.robot.gripper
    hold_g, (take_key, hold_t) = give_node[1], take_node
    edge = RemoveEdge(dual_node(giver, give_node), dual_node(taker, take_node))
    width = lambda h: min(float(grasps.widths[grasp_row(grasps, h)]), gripper.max_opening_m)  # noqa: E731
    opened = lambda h: min(width(h) + gripper.open_margin_m, gripper.max_opening_m)  # noqa: E731
    X_WP = robot.fk_tcp(giver, q) @ X_GP_giver
    take = dual.layers[(taker, take_key)]
    q_fine = r.refine(taker, take.q[take.row(hold_t)], X_WP @ r.X_PG(grasps, hold_t))
    q_grasp = robot.with_arm_q(taker, q, robot.arm_q(taker, q_fine))
    X_GP_taker = np.linalg.inv(robot.fk_tcp(taker, q_grasp)) @ X_WP
    # 1. the taker comes over; the giver holds the part closed on it
    r.scene(others, part, taker, {**jaws, giver: width(hold_g)}, opened(hold_t), held=(giver, X_GP_giver))
    z = robot.fk_tcp(taker, q_grasp)[:3, 2]
    back = r.linear(taker, q_grasp, -o.approach_distance_m * z, edge, "hand-over approach")
    transit = r.joint(taker, q, back[-1], edge, "to the hand-over pre-grasp")
    segments = [
        MotionSegment(taker, SegmentKind.TRANSIT, transit, part, False, opening_m=opened(hold_t),
                      label=f"to the hand-over pre-grasp of {part}"),
        MotionSegment(taker, SegmentKind.TAKE, back[::-1], part, False, X_GP_taker, opened(hold_t),
                      gripper_after="close",
                      label=f"hand-over: take {part} ({grasp_of(hold_t)}) from the {giver.value} hand"),
    ]
    # 2.-3. the taker holds; the giver opens, backs off along its approach axis and goes back to rest
    q = back[0].copy()
    r.scene(others, part, giver, {**jaws, taker: width(hold_t)}, opened(hold_g), held=(taker, X_GP_taker))
    z = robot.fk_tcp(giver, q)[:3, 2]
    retract = r.linear(giver, q, -o.approach_distance_m * z, edge, "hand-over release")
    home = r.joint(giver, retract[-1], robot.with_arm_q(giver, retract[-1], robot.arm_q(giver, q_rest)), edge,
                   "giver back to rest")
    segments += [
        MotionSegment(giver, SegmentKind.GIVE, retract, part, False, None, opened(hold_g), gripper_before="open",
                      label=f"hand-over: give {part} to the {taker.value} hand, back off"),
        MotionSegment(giver, SegmentKind.TRANSIT, home, None, False, opening_m=opened(hold_g), label="back to rest"),
    ]
    return segments, home[-1].copy(), (X_GP_taker, hold_t), {**jaws, giver: opened(hold_g), taker: width(hold_t)}
