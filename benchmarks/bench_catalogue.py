"""Plan every catalogue case (scripts/make_catalogue.py) and print a table: outcome, reason, times, regrasps.

    python benchmarks/bench_catalogue.py [CASE ...] [--full-stroke]

Each solved plan is timed and re-checked by the independent checker (tests/planner/plan_checker.py) at the
control rate. Planning time is wall clock on this machine; the load (`uptime`) is printed with the table.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "scripts")]

from make_catalogue import write_catalogue  # noqa: E402


def run_case(case, full_stroke: bool = False) -> dict:
    """Plan one case from its cell file; time and independently check a solved plan."""
    import yaml

    from cell.build import Cell
    from cell.planning import plan_cell, plan_summary, time_and_check, timing_caps
    from tests.planner.plan_checker import PlanChecker

    path = case.cell
    if full_stroke:
        raw = yaml.safe_load(path.read_text())
        raw["gripper"]["opening"] = "full_stroke"
        path = path.with_name("cell_full_stroke.yaml")
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
    cell = Cell.load(path)
    t = time.perf_counter()
    plan = plan_cell(cell)
    wall = time.perf_counter() - t
    row = {"case": case.name, "expected": case.expect, "outcome": plan.status.value, "reason": plan.reason,
           "planning_s": wall, "regrasps": None, "cycle_s": None, "check": "", "plan": plan}
    if plan.solved:
        timed, _ = time_and_check(cell, plan)
        caps = timing_caps(cell)
        checker = PlanChecker(cell.robot, cell.world, tuple(cell.part_names), cell.relative_pose())
        report = checker.check_timed(plan, timed, caps.velocity_rad_s, caps.acceleration_rad_s2, caps.control_rate_hz)
        row.update(regrasps=sum(p.regrasps for p in plan.parts.values()), cycle_s=timed.cycle_time_s,
                   check="ok" if report.ok else report.errors[0], report=report,
                   summary=plan_summary(plan))
        # the same plan timed the old way (spline through the few planner waypoints), checked the same way
        import dataclasses

        from planner.plan_timing import time_plan
        old = time_plan(plan, cell.robot, dataclasses.replace(caps, waypoint_step_rad=1e9))
        old_report = checker.check_timed(plan, old, caps.velocity_rad_s, caps.acceleration_rad_s2,
                                         caps.control_rate_hz)
        row["old_timing"] = "ok" if old_report.ok else f"{len(old_report.errors)} collision(s)"
        row["deviation"] = (_deviation(plan, timed, cell.robot), _deviation(plan, old, cell.robot))
    return row


def _deviation(plan, timed, robot) -> float:
    """Largest distance (rad) of a timed free motion's samples from its planned polyline."""
    import numpy as np

    worst = 0.0
    by_index = {int(m.trajectory.name.split("-")[0]): m.trajectory for m in timed.motions}
    for i, seg in enumerate(plan.segments):
        if seg.kind.linear or i not in by_index:
            continue
        W = np.asarray(seg.path)[:, robot.arm_indices[seg.arm]]
        Q = by_index[i].q
        best = np.full(len(Q), np.inf)
        for a, b in zip(W[:-1], W[1:]):
            d = b - a
            t = np.clip(((Q - a) @ d) / max(d @ d, 1e-18), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(Q - (a + t[:, None] * d), axis=1))
        worst = max(worst, float(best.max()))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="*")
    ap.add_argument("--full-stroke", action="store_true", help="plan with gripper.opening: full_stroke")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cases = [c for c in write_catalogue(tmp) if not args.cases or c.name in args.cases]
        rows = []
        for case in cases:
            row = run_case(case, args.full_stroke)
            rows.append(row)
            print(f"{row['case']:<20} {row['outcome']:<10} {row['planning_s']:6.2f} s  {row['check']}  "
                  f"{row['reason'][:150]}", flush=True)
    print(f"\nload: {os.getloadavg()[0]:.2f} (1-min average), {os.cpu_count()} cores; "
          f"opening {'full_stroke' if args.full_stroke else 'grasp_width'}")
    print("| case | expected | outcome | reason | planning time (s) | regrasps | cycle time (s) | independent check "
          "(timed, 200 Hz) | spline deviation now / old (rad) | old timing checked |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        regrasps = "" if r["regrasps"] is None else str(r["regrasps"])
        cycle = "" if r["cycle_s"] is None else f"{r['cycle_s']:.1f}"
        dev = "" if "deviation" not in r else f"{r['deviation'][0]:.3f} / {r['deviation'][1]:.3f}"
        print(f"| {r['case']} | {r['expected']} | {r['outcome']} | {r['reason'][:200]} | {r['planning_s']:.2f} | "
              f"{regrasps} | {cycle} | {r['check'][:80]} | {dev} | {r.get('old_timing', '')} |")

if __name__ == "__main__":
    main()
