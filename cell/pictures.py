"""Pictures of a plan and of the assembly candidates, from planner results (drawing lives in storyboard)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cell.build import Cell
from cell.storyboard import VERDICT_COLOURS, KeyFrame, render_candidates, render_storyboard
from planner.plan import PlanResult


def plan_keyframes(plan: PlanResult, robot) -> list[KeyFrame]:
    """One frame per key moment: the start, every grasp (gripper closes; a hand-over's take, the part in the other
    hand), every release, and the end."""
    poses = {k: np.asarray(v) for k, v in plan.initial_poses.items()}
    frames = [KeyFrame("start", np.asarray(plan.q_start), dict(poses))]
    for seg in plan.segments:
        if seg.gripper_after is None:
            continue
        q = np.asarray(seg.path[-1])
        if seg.gripper_after == "close":
            if seg.X_GP is not None:   # where the part is as the hand closes (in the other hand at a hand-over)
                poses[seg.part] = robot.fk_tcp(seg.arm, q) @ np.asarray(seg.X_GP)
            frames.append(KeyFrame(seg.label or f"grasp {seg.part}", q, dict(poses), held={seg.part: seg.arm}))
        else:
            poses[seg.part] = robot.fk_tcp(seg.arm, q) @ np.asarray(seg.X_GP)
            frames.append(KeyFrame(seg.label or f"release {seg.part}", q, dict(poses)))
    frames.append(KeyFrame("assembled", np.asarray(plan.segments[-1].path[-1]) if plan.segments else
                           np.asarray(plan.q_start), dict(poses)))
    return frames


def plan_storyboard(cell: Cell, plan: PlanResult, path: str | Path) -> Path:
    """A storyboard PNG of a solved plan (like the paper's Fig. 9)."""
    return render_storyboard(plan_keyframes(plan, cell.robot), cell.robot,
                             {n: p.mesh for n, p in cell.parts.items()}, cell.table, path)


def candidates_picture(cell: Cell, level, path: str | Path) -> Path:
    """One column per candidate: the base and the attached part, the attached part coloured by verdict."""
    columns = []
    for c in level.candidates:
        reason = c.reason.value
        key = ("table_collision" if reason == "collides_with_table" else
               "no_grasp" if reason.startswith("no_grasp") else reason)
        colour = VERDICT_COLOURS[key]
        columns.append((f"{c.index}: {c.base} pl. {c.placement_id}\n{c.reason.value}",
                        {c.base: (cell.parts[c.base].mesh, c.X_WA, "#d9c36a"),
                         c.other: (cell.parts[c.other].mesh, c.X_WB, colour)}))
    return render_candidates(columns, path)
