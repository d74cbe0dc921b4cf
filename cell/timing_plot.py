"""`cell plan --plot FILE`: the timed plan's joint positions, velocities and accelerations against their limits.

One column per arm, three rows (q in rad, qd in rad/s, qdd in rad/s^2) on the plan clock (s). The limits are the
ones the timing used (URDF position limits, the cell file's velocity and acceleration caps, clipped to the URDF's
hard maxima), drawn as dashed lines; gripper actions are marked by vertical lines and labelled.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cell.build import Cell
from cell.errors import CellError

JOINT_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
GRIPPER_COLOURS = {"close": "#222222", "open": "#888888"}


def timing_plot(cell: Cell, plan, path: str | Path, timed=None) -> Path:
    """Write the timing plot PNG of a solved plan (timed here if `timed` is None and the plan has none)."""
    from cell.planning import timing_caps
    from planner.plan_timing import robot_limits
    from planner.trajectory import TimedPlan

    if not plan.solved:
        raise CellError(f"timing plot: the plan is {plan.status.value} ({plan.reason}); nothing to plot")
    if timed is None:
        if plan.timed is None:
            from cell.planning import time_and_check

            timed, _ = time_and_check(cell, plan)
        else:
            timed = TimedPlan.from_dict(plan.timed)
    robot = cell.robot
    limits = robot_limits(robot, timing_caps(cell))
    arms = list(robot.arms)
    fig = Figure(figsize=(7.5 * len(arms), 9.0), dpi=100, facecolor="white")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, len(arms), sharex=True, squeeze=False)
    rows = [("position (rad)", "q", limits.lower, limits.upper), ("velocity (rad/s)", "qd", -limits.velocity,
                                                                   limits.velocity),
            ("acceleration (rad/s²)", "qdd", -limits.acceleration, limits.acceleration)]
    for col, arm in enumerate(arms):
        joints = [robot.joint_names[j] for j in robot.arm_indices[arm]]
        for row, (label, key, lo, hi) in enumerate(rows):
            ax = axes[row][col]
            labelled: set[str] = set()
            for m in timed.motions:
                traj = m.trajectory
                for k, name in enumerate(joints):
                    if name not in traj.joint_names:
                        continue
                    c = traj.joint_names.index(name)
                    ax.plot(m.t_start_s + traj.t, getattr(traj, key)[:, c], color=JOINT_COLOURS[k % 6], lw=1.0,
                            label=None if name in labelled else name)
                    labelled.add(name)
            for k, name in enumerate(joints):
                j = robot.joint_names.index(name)
                for bound in (lo[j], hi[j]):
                    ax.axhline(bound, color=JOINT_COLOURS[k % 6], lw=0.7, ls="--", alpha=0.6)
            for g in timed.gripper_events:
                if g.arm == arm.value:
                    ax.axvline(g.t_start_s, color=GRIPPER_COLOURS[g.command.value], lw=1.0, ls=":")
                    if row == 0:
                        ax.text(g.t_start_s, 1.01, g.command.value, transform=ax.get_xaxis_transform(),
                                fontsize=7, ha="center", va="bottom", color=GRIPPER_COLOURS[g.command.value])
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{arm.value} arm (dashed: limits; dotted: gripper actions)", fontsize=10, pad=14)
                ax.legend(fontsize=7, loc="upper right", ncol=3)
        axes[-1][col].set_xlabel("time on the plan clock (s)")
    fig.suptitle(f"timed plan: cycle time {timed.cycle_time_s:.1f} s, {len(timed.motions)} motions, "
                 f"{len(timed.gripper_events)} gripper actions", fontsize=12)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", facecolor="white")
    return path
