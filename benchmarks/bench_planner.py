"""The integrated planner on the demo cells: cold (fresh process, empty grasp cache) and warm (same process and
planner session, second call), per-phase breakdown, motion queries and peak RSS.

Each run is a fresh child process with `XDG_CACHE_HOME` pointing at an empty temporary directory, so the cold
number includes grasp planning, the assembly level and every accessibility test; the warm number is a second
`plan_assembly` call in the same process with the same `PlannerSession`. Cold also excludes the Python imports and
the cell loading (URDF, meshes, collision world), reported separately.
The cells' runs are interleaved (run 1 of every cell, then run 2, ..., the order turned round every run) so that
load changes hit them alike. The warm comparison is like-for-like in one more fresh process that holds every cell
and its own session: each cell is planned once (filling its session), then `--rounds` rounds re-plan every cell once
(the order turned round every round); the hand-over variant's cold and warm times are printed as ratios to the
demo's (target < 2), the load (`os.getloadavg`) before and after.
Run: .venv/bin/python benchmarks/bench_planner.py [--runs 3] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CELLS = {"demo": REPO / "cell" / "assets" / "demo_cell.yaml",
         "demo_peg_first": REPO / "cell" / "assets" / "demo_cell_peg_first.yaml",
         "demo_handover": REPO / "cell" / "assets" / "demo_cell_handover.yaml"}
TARGETS = {"cold_s": 3.0, "warm_s": 0.5, "motion_median_ms": 20.0, "peak_rss_mb": 1024.0}
HANDOVER_RATIO_TARGET = 2.0    # the hand-over variant's planning time / the demo's, cold and warm


def child(cell_path: str) -> dict:
    """One cold + one warm plan in this (fresh) process; returns the measurements."""
    import resource
    import time
    t0 = time.perf_counter()
    sys.path.insert(0, str(REPO))
    from cell.build import Cell
    from cell.info import grasp_cache, grasp_settings
    from cell.planning import planner_options
    from planner.cache import cached_grasps
    from planner.integrated import AssemblyProblem, PlannerSession, plan_assembly
    cell = Cell.load(cell_path)
    cell.world  # noqa: B018  (build robot, parts and collision world before the clock starts)
    t_load = time.perf_counter() - t0

    t = time.perf_counter()
    grasps = {n: cached_grasps(p, cell.gripper, grasp_settings(cell), cache=grasp_cache(cell))
              for n, p in cell.parts.items()}
    t_grasps = time.perf_counter() - t
    problem = AssemblyProblem(cell.robot, cell.world, cell.parts, grasps, cell.relative_pose(),
                              cell.initial_poses(), cell.q_rest, cell.config.table.height_m)
    options, session = planner_options(cell), PlannerSession()
    cold = plan_assembly(problem, options, session)
    t_cold = time.perf_counter() - t
    t = time.perf_counter()
    warm = plan_assembly(problem, options, session)
    t_warm = time.perf_counter() - t
    times = lambda r: r.stats.get("motion_times_s", [])  # noqa: E731
    return {"status": cold.status.value, "warm_status": warm.status.value, "base": cold.base,
            "regrasps": {k: p.regrasps for k, p in cold.parts.items()},
            "handovers": sum(p.handovers for p in cold.parts.values()),
            "load_s": t_load, "grasps_s": t_grasps, "cold_s": t_cold, "warm_s": t_warm,
            "cold_phases": cold.timings_s, "warm_phases": warm.timings_s,
            "motion_queries": cold.stats["motion_queries"], "motion_median_s": cold.stats["motion_median_s"],
            "motion_p95_s": cold.stats["motion_p95_s"], "motion_times_s": times(cold),
            "warm_motion_queries": warm.stats["motion_queries"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def warm_child(rounds: int) -> dict:
    """Every cell in this one process: a first plan fills its session, then `rounds` interleaved warm re-plans."""
    import time
    sys.path.insert(0, str(REPO))
    from cell.build import Cell
    from cell.planning import build_problem, planner_options
    from planner.integrated import PlannerSession, plan_assembly
    setups = {}
    for name, path in CELLS.items():
        cell = Cell.load(path)
        setups[name] = (build_problem(cell), planner_options(cell), PlannerSession())
        plan_assembly(*setups[name])
    out = {name: [] for name in CELLS}
    plans = {name: [] for name in CELLS}
    for k in range(rounds):
        for name in (list(CELLS) if k % 2 == 0 else list(CELLS)[::-1]):
            t = time.perf_counter()
            r = plan_assembly(*setups[name])
            out[name].append(time.perf_counter() - t)
            plans[name].append((r.status.value, r.stats["motion_queries"], r.timings_s.get("handover_layers", 0.0)))
    return {"warm_s": out, "plans": plans}


def run_fresh(cell_path: Path | None, rounds: int = 0) -> dict:
    """One fresh child process with an empty cache: one cell (cold + warm), or every cell's warm rounds."""
    args = ["--child", str(cell_path)] if cell_path is not None else ["--warm-child", str(rounds)]
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "XDG_CACHE_HOME": cache}
        out = subprocess.run([sys.executable, __file__, *args], env=env, cwd=REPO,
                             capture_output=True, text=True, timeout=900)
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--child")
    ap.add_argument("--warm-child", type=int)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    if args.warm_child is not None:
        print(json.dumps(warm_child(args.warm_child)))
        return
    load_before = os.getloadavg()
    print(f"integrated planner, {args.runs} fresh processes per cell (median over runs; motion stats over all "
          f"cold queries)\n")
    header = ("| cell | status | base | regrasps | hand-overs | load s | grasps s | cold s | warm s | assembly s "
              "| start layers s | interm. layers s | hand-over s | search+motion s | motion s | queries | median ms "
              "| p95 ms | peak RSS MB |")
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    summary = {}
    all_runs = {name: [] for name in CELLS}
    for k in range(args.runs):
        for name in (list(CELLS) if k % 2 == 0 else list(CELLS)[::-1]):
            all_runs[name].append(run_fresh(CELLS[name]))
    for name in CELLS:
        runs = all_runs[name]
        med = lambda key: float(np.median([r[key] for r in runs]))  # noqa: E731
        phase = lambda key: float(np.median([r["cold_phases"].get(key, 0.0) for r in runs]))  # noqa: E731
        times = np.concatenate([r["motion_times_s"] for r in runs]) * 1e3
        if not len(times):   # no motion query ran (the plan ended first, e.g. timed out): nan in those columns
            times = np.array([np.nan])
        r0 = runs[0]
        row = {"cold_s": med("cold_s"), "warm_s": med("warm_s"), "motion_median_ms": float(np.median(times)),
               "peak_rss_mb": max(r["peak_rss_mb"] for r in runs)}
        summary[name] = row
        regrasps = ", ".join(f"{k} {v}" for k, v in r0["regrasps"].items())
        print(f"| {name} | {r0['status']} | {r0['base']} | {regrasps} | {r0['handovers']} | {med('load_s'):.2f} "
              f"| {med('grasps_s'):.2f} | {row['cold_s']:.2f} | {row['warm_s']:.3f} | {phase('assembly_level'):.2f} "
              f"| {phase('start_layers'):.2f} | {phase('intermediate_layers'):.2f} | {phase('handover_search'):.2f} "
              f"| {phase('search_and_motion'):.2f} | {phase('motion'):.2f} | {r0['motion_queries']} "
              f"| {row['motion_median_ms']:.1f} | {np.percentile(times, 95):.1f} | {row['peak_rss_mb']:.0f} |")
        warm = r0["warm_phases"]
        print(f"|   warm phases ({name}) | {r0['warm_status']} | | | | | | | | {warm['assembly_level']:.3f} "
              f"| {warm['start_layers']:.3f} | {warm['intermediate_layers']:.3f} "
              f"| {warm.get('handover_search', 0.0):.3f} | {warm['search_and_motion']:.3f} "
              f"| {warm['motion']:.3f} | {r0['warm_motion_queries']} | | | |")
    print("\ntargets (demo): " + ", ".join(
        f"{k} < {v:g}: {'ok' if summary['demo'][k] < v else 'MISSED'} ({summary['demo'][k]:.3g})"
        for k, v in TARGETS.items()))
    # per-run ratios of interleaved runs (run i of both cells ran back to back), then their median
    ratios = {key: float(np.median([h[key] / d[key] for h, d in zip(all_runs["demo_handover"], all_runs["demo"])]))
              for key in ("cold_s", "warm_s")}
    warm = run_fresh(None, args.rounds)
    print(f"\nwarm, like-for-like: one process, every cell's session filled, {args.rounds} interleaved rounds\n")
    print("| cell | warm median s | warm min s | warm max s | motion queries | hand-over layers s (max) |")
    print("|---|---|---|---|---|---|")
    for name in CELLS:
        w, p = warm["warm_s"][name], warm["plans"][name]
        print(f"| {name} | {np.median(w):.2f} | {min(w):.2f} | {max(w):.2f} | {p[0][1]} "
              f"| {max(x[2] for x in p):.3f} |")
    ratios["warm_interleaved_s"] = float(np.median([h / d for h, d in zip(warm["warm_s"]["demo_handover"],
                                                                          warm["warm_s"]["demo"])]))
    print("\nhand-over variant / demo (median of per-run / per-round ratios): " + ", ".join(
        f"{k} {v:.2f} ({'ok' if v < HANDOVER_RATIO_TARGET else 'MISSED'}, target < {HANDOVER_RATIO_TARGET:g})"
        for k, v in ratios.items()))
    load_after = os.getloadavg()
    print(f"load average (1, 5, 15 min): before {', '.join(f'{x:.1f}' for x in load_before)}; "
          f"after {', '.join(f'{x:.1f}' for x in load_after)}; {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
