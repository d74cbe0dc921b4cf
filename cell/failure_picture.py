"""A picture of why a plan failed: the blocking part at the pose that blocked it, with its rejected grasps.

Two panels (top view x–y and side view x–z, W frame): the table, both parts' outlines at their start poses, the
blocking part highlighted with the TCP of every grasp it offers there (crosses), each arm's shoulder and the
sphere of its reach, and the planner's one-line reason as the title. Offscreen (Agg), no window.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle
from scipy.spatial import ConvexHull

from cell.build import Cell
from planner.plan import PlanResult


def _outline(points: np.ndarray) -> np.ndarray:
    """Convex outline (K, 2) of projected points."""
    try:
        return points[ConvexHull(points).vertices]
    except Exception:       # degenerate (a line): draw the points' bounding box
        lo, hi = points.min(axis=0), points.max(axis=0)
        return np.array([lo, [hi[0], lo[1]], hi, [lo[0], hi[1]]])


def render_failure(cell: Cell, plan: PlanResult, path: str | Path, grasps: dict | None = None) -> Path:
    """Draw the blocking situation of a failed plan to a PNG; `grasps` (part -> GraspSet) adds the TCP crosses."""
    from planner.feasibility import arm_reach

    path = Path(path)
    blocker = plan.blocker or {}
    part = blocker.get("part")
    poses = {k: np.asarray(v, float) for k, v in plan.initial_poses.items()}
    if part in poses and blocker.get("X_WP") is not None:
        poses[part] = np.asarray(blocker["X_WP"], float)
    fig = Figure(figsize=(11, 5.5), dpi=100)
    FigureCanvasAgg(fig)
    top, side = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    t = cell.config.table
    top.add_patch(Rectangle((t.x_range_m[0], t.y_range_m[0]), t.x_range_m[1] - t.x_range_m[0],
                            t.y_range_m[1] - t.y_range_m[0], color="0.9", zorder=0))
    side.add_patch(Rectangle((t.x_range_m[0], t.height_m - t.thickness_m), t.x_range_m[1] - t.x_range_m[0],
                             t.thickness_m, color="0.85", zorder=0))
    for name, X in poses.items():
        mesh = cell.parts[name].mesh
        P = mesh.vertices @ X[:3, :3].T + X[:3, 3]
        colour = "tab:red" if name == part else "tab:blue"
        for ax, cols in ((top, [0, 1]), (side, [0, 2])):
            ax.add_patch(Polygon(_outline(P[:, cols]), closed=True, alpha=0.5, color=colour, zorder=2))
            ax.annotate(name, P[:, cols].mean(axis=0), ha="center", fontsize=8, zorder=4)
        drawn = grasps is not None and name == part and len(grasps.get(name, ())) > 0
        if drawn:
            tcp = (X @ grasps[name].X_PG)[:, :3, 3]
            for ax, cols in ((top, [0, 1]), (side, [0, 2])):
                ax.scatter(tcp[:, cols[0]], tcp[:, cols[1]], marker="x", s=10, color="darkred", linewidths=0.6,
                           zorder=3, label="rejected grasps (TCP)" if ax is top else None)
    crosses = grasps is not None and part in (grasps or {}) and len(grasps[part]) > 0
    for arm, (shoulder, reach) in arm_reach(cell.robot).items():
        for ax, cols in ((top, [0, 1]), (side, [0, 2])):
            ax.add_patch(Circle(shoulder[cols], reach, fill=False, ls="--", lw=0.8, color="tab:green", zorder=1))
            ax.plot(*shoulder[cols], "o", color="tab:green", ms=4)
            ax.annotate(f"{arm.value} shoulder", shoulder[cols], fontsize=7, color="tab:green")
    for ax, (xl, yl) in ((top, ("x (m)", "y (m)")), (side, ("x (m)", "z (m)"))):
        ax.set_aspect("equal")
        ax.set_xlim(-0.2, 1.0)
        ax.set_ylim(-0.7, 0.7) if ax is top else ax.set_ylim(-0.3, 0.6)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
    top.set_title("top view (W)", fontsize=9)
    side.set_title("side view (W)", fontsize=9)
    if crosses:
        top.legend(loc="lower left", fontsize=7)
    what = f"{plan.status.value}: {plan.reason}"
    fig.suptitle("\n".join(textwrap.wrap(what, 150)[:4]), fontsize=8)
    fig.savefig(path)
    return path
