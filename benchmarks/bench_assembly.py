"""Benchmark: the whole assembly level for the demo pair (phases 1 and 2, both bases, both arms), cold and warm.

Run: `.venv/bin/python benchmarks/bench_assembly.py [--repeats N]`.
cold  = grasp planning for both parts (empty cache) + new IK solvers + phases 1 and 2;
warm  = grasps loaded from the on-disk cache + new IK solvers + phases 1 and 2;
warm+ = grasps from the cache and the `GraspAccessibility` (IK seed libraries) reused from an earlier call;
cached = grasps and the whole assembly level from the on-disk caches (`planner.level_cache`), as a second
        `cell plan` of the same cell does.
Targets on the 2-core project machine: < 1.5 s cold, < 0.2 s warm.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.accessible import GraspAccessibility
from planner.assembly import AssemblySettings, phase_one, plan_assembly_level
from planner.assembly_report import format_table
from planner.cache import GraspCache, cached_grasps
from planner.level_cache import AssemblyLevelCache
from planner.collision import CollisionWorld, TableSpec
from planner.gripper import GripperSpec
from planner.parts import load_part
from planner.robot import NEXTAGE_GO_INITIAL_DEG, RobotModel

ASSETS = Path(__file__).resolve().parents[1] / "cell" / "assets"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per measurement (median reported)")
    ap.add_argument("--table", action="store_true", help="also print the candidate report")
    args = ap.parse_args()
    robot = RobotModel(ASSETS / "nextage_open.urdf", GripperSpec())
    q_rest = robot.q_from_named({k: np.deg2rad(v) for k, v in NEXTAGE_GO_INITIAL_DEG.items()})
    parts = {n: load_part(ASSETS / "parts" / f"{n}.stl") for n in ("block", "peg")}
    world = CollisionWorld(robot, TableSpec(-0.15), {n: p.mesh for n, p in parts.items()}, q_rest=q_rest)
    X_AB = np.eye(4)
    X_AB[2, 3] = 0.025
    settings = AssemblySettings(q_rest=q_rest)
    times: dict[str, list[float]] = {"cold": [], "warm": [], "warm+": [], "cached": [], "phase 1 only": []}
    reused = GraspAccessibility(robot, world, q_rest, settings.access)
    result = None
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            cache = GraspCache(tmp)
            for label in ("cold", "warm"):
                t = time.perf_counter()
                grasps = {n: cached_grasps(p, robot.gripper, cache=cache) for n, p in parts.items()}
                result = plan_assembly_level(parts, X_AB, robot, world, grasps, settings)
                times[label].append(time.perf_counter() - t)
            t = time.perf_counter()
            grasps = {n: cached_grasps(p, robot.gripper, cache=cache) for n, p in parts.items()}
            plan_assembly_level(parts, X_AB, robot, world, grasps, settings, access=reused)
            times["warm+"].append(time.perf_counter() - t)
            level_cache = AssemblyLevelCache(tmp)
            plan_assembly_level(parts, X_AB, robot, world, grasps, settings, access=reused, cache=level_cache)
            t = time.perf_counter()
            grasps = {n: cached_grasps(p, robot.gripper, cache=cache) for n, p in parts.items()}
            plan_assembly_level(parts, X_AB, robot, world, grasps, settings, cache=level_cache)
            times["cached"].append(time.perf_counter() - t)
            t = time.perf_counter()
            phase_one(parts["block"], parts["peg"], X_AB, world, settings)
            phase_one(parts["peg"], parts["block"], np.linalg.inv(X_AB), world, settings)
            times["phase 1 only"].append(time.perf_counter() - t)
    summary = result.report["summary"]
    print(f"{'run':<13} {'median s':>9} {'min s':>7}  candidates / accepted / by reason")
    for label, ts in times.items():
        print(f"{label:<13} {np.median(ts):>9.3f} {np.min(ts):>7.3f}  {summary['total']} / {summary['accepted']} / "
              + ", ".join(f"{k}={v}" for k, v in summary["by_reason"].items()))
    print("grasps: " + ", ".join(f"{n} {len(g)}" for n, g in grasps.items()) + f"; median of {args.repeats}")
    if args.table:
        print(format_table(result.report))


if __name__ == "__main__":
    main()
