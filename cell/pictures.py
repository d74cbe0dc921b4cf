"""Pictures of a plan and of the assembly candidates, from planner results (drawing lives in storyboard)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cell.build import Cell
from cell.storyboard import VERDICT_COLOURS, VERDICT_WORDS, KeyFrame, render_candidates, render_storyboard
from planner.plan import PlanResult

BASE_COLOUR = "#d9c36a"


def plan_keyframes(plan: PlanResult, robot) -> list[KeyFrame]:
    """One frame per key moment: the start, every grasp (gripper closes; a hand-over's take, the part in the other
    hand), every release, and the end; titled in plain words, with the time on the plan clock and the executor
    step when the plan is timed."""
    from cell.steps import gripper_words

    poses = {k: np.asarray(v) for k, v in plan.initial_poses.items()}
    timed = plan.timed or {}
    n_steps = len(timed.get("motions", [])) + len(timed.get("gripper_events", [])) if timed else 0
    events = sorted(timed.get("gripper_events", []), key=lambda g: g["t_start_s"])
    starts = sorted([m["t_start_s"] for m in timed.get("motions", [])] + [g["t_start_s"] for g in events])

    def caption(k: int | None) -> str:
        if k is None or k >= len(events):
            return f"t = {timed['cycle_time_s']:.1f} s · all {n_steps} steps done" if timed and k is not None else ""
        t = events[k]["t_start_s"]
        return f"t = {t:.1f} s · step {starts.index(t) + 1} of {n_steps}"

    frames = [KeyFrame("start", np.asarray(plan.q_start), dict(poses), caption="t = 0.0 s" if timed else "")]
    k = 0
    for seg in plan.segments:
        if seg.gripper_after is None:
            continue
        q = np.asarray(seg.path[-1])
        X = poses.get(seg.part)
        if seg.gripper_after == "close":
            if seg.X_GP is not None:   # where the part is as the hand closes (in the other hand at a hand-over)
                poses[seg.part] = robot.fk_tcp(seg.arm, q) @ np.asarray(seg.X_GP)
            title = gripper_words("close", seg.part, seg.label, X, plan.base, handover=seg.kind.value == "take")
            frames.append(KeyFrame(title, q, dict(poses), held={seg.part: seg.arm}, moving_arm=seg.arm,
                                   caption=caption(k)))
        else:
            poses[seg.part] = robot.fk_tcp(seg.arm, q) @ np.asarray(seg.X_GP)
            title = gripper_words("open", seg.part, seg.label, poses[seg.part], plan.base)
            frames.append(KeyFrame(title, q, dict(poses), moving_arm=seg.arm, caption=caption(k)))
        k += 1
    frames.append(KeyFrame("assembled", np.asarray(plan.segments[-1].path[-1]) if plan.segments else
                           np.asarray(plan.q_start), dict(poses), caption=caption(len(events)) if timed else ""))
    return frames


def plan_storyboard(cell: Cell, plan: PlanResult, path: str | Path) -> Path:
    """A storyboard PNG of a solved plan (like the paper's Fig. 9)."""
    return render_storyboard(plan_keyframes(plan, cell.robot), cell.robot,
                             {n: p.mesh for n, p in cell.parts.items()}, cell.table, path)


def candidates_picture(cell: Cell, level, path: str | Path) -> Path:
    """A grid, one panel per candidate: the base (tan) and the attached part coloured by its verdict, the verdict
    in words, grasp counts (base at its goal, second part along the insertion) and the candidate the planner
    tries first (the first accepted) framed; a colour legend under the grid."""
    panels, chosen = [], None
    for k, c in enumerate(level.candidates):
        reason = c.reason.value
        key = ("table_collision" if reason == "collides_with_table" else
               "no_grasp" if reason.startswith("no_grasp") else reason)
        if chosen is None and c.accepted:
            chosen = k
        count = lambda g: "-" if g is None else str(len(set(g.grasp_ids.tolist())))  # noqa: E731
        words = VERDICT_WORDS[key] + ("" if key != "no_grasp" else f" ({reason.removeprefix('no_grasp_')})")
        panels.append((f"#{c.index}: base {c.base}, placement {c.placement_id}\n{words}\n"
                       f"grasps: base {count(c.base_goal)}, insertion {count(c.insertion)}",
                       {c.base: (cell.parts[c.base].mesh, c.X_WA, BASE_COLOUR),
                        c.other: (cell.parts[c.other].mesh, c.X_WB, VERDICT_COLOURS[key])}))
    legend = {"base part": BASE_COLOUR, **{VERDICT_WORDS[k]: v for k, v in VERDICT_COLOURS.items()}}
    return render_candidates(panels, path, chosen=chosen, legend=legend)
