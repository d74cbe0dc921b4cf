"""Warm re-plan after a part moved: one process, one `PlannerSession`, one part moved ≤ 5 cm / turned ≤ 30°.

The first plan of the demo cell fills the session (assembly level, accessible grasps, IK seed libraries); each
following query moves one part (alternating) by a random shift in the table plane and a turn about the world
vertical, and plans again with the same session. The planner time is `PlanResult.timings_s["total"]`.
Run: .venv/bin/python benchmarks/bench_replan.py [--queries 12]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
TARGET_MEDIAN_S = 0.3


def moved_poses(poses: dict[str, np.ndarray], rng: np.random.Generator, k: int) -> tuple[str, dict]:
    """The poses with part k % 2 shifted ≤ 5 cm in x/y and turned ≤ 30° about the world z axis."""
    name = list(poses)[k % 2]
    shift = rng.uniform(-1.0, 1.0, 2)
    shift *= rng.uniform(0.0, 0.05) / max(np.linalg.norm(shift), 1e-9)
    yaw = np.deg2rad(rng.uniform(-30.0, 30.0))
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    X = poses[name].copy()
    X[:3, :3] = Rz @ X[:3, :3]
    X[:2, 3] += shift
    return name, {**poses, name: X}


def measure(queries: int, seed: int = 0) -> dict:
    """First plan and `queries` warm re-plans; planner times and statuses."""
    from cell.build import Cell
    from cell.planning import build_problem, planner_options
    from planner.integrated import PlannerSession, plan_assembly

    cell = Cell.load(REPO / "cell" / "assets" / "demo_cell.yaml")
    problem = build_problem(cell)
    options, session = planner_options(cell), PlannerSession()
    t = time.perf_counter()
    first = plan_assembly(problem, options, session)
    first_s = time.perf_counter() - t
    rng = np.random.default_rng(seed)
    rows = []
    base_poses = dict(problem.initial_poses)
    for k in range(queries):
        name, poses = moved_poses(base_poses, rng, k)
        problem.initial_poses = poses
        t, c = time.perf_counter(), time.process_time()
        plan = plan_assembly(problem, options, session)
        rows.append({"part": name, "status": plan.status.value, "wall_s": time.perf_counter() - t,
                     "cpu_s": time.process_time() - c,
                     "planner_s": plan.timings_s["total"], "start_layers_s": plan.timings_s["start_layers"],
                     "intermediate_layers_s": plan.timings_s["intermediate_layers"],
                     "motion_s": plan.timings_s.get("motion", 0.0), "queries": plan.stats["motion_queries"]})
    return {"first_s": first_s, "first_status": first.status.value, "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=12)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    r = measure(min(max(args.queries, 1), 100))
    print(f"load: {load:.2f} at the start, {os.getloadavg()[0]:.2f} at the end (1-min average), {os.cpu_count()} cores")
    print(f"first plan (fills the session): {r['first_s']:.2f} s, {r['first_status']}\n")
    print("| # | moved | status | planner s | CPU s | start layers s | interm. layers s | motion s | motion queries |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, row in enumerate(r["rows"]):
        print(f"| {i} | {row['part']} | {row['status']} | {row['planner_s']:.3f} | {row['cpu_s']:.3f} "
              f"| {row['start_layers_s']:.3f} "
              f"| {row['intermediate_layers_s']:.3f} | {row['motion_s']:.3f} | {row['queries']} |")
    times = np.array([row["planner_s"] for row in r["rows"]])
    solved = sum(row["status"] == "solved" for row in r["rows"])
    med = float(np.median(times))
    cpu = float(np.median([row["cpu_s"] for row in r["rows"]]))
    print(f"\nwarm re-plan: median {med:.3f} s (CPU {cpu:.3f} s), p95 {np.percentile(times, 95):.3f} s, "
          f"{solved}/{len(times)} solved; "
          f"target median < {TARGET_MEDIAN_S} s: {'ok' if med < TARGET_MEDIAN_S else 'MISSED'}")


if __name__ == "__main__":
    main()
