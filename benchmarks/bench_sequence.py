"""The N-part sequence search: planning time against the number of parts, orders tried and steps planned.

Cases, interleaved in one process, each planned with a fresh `PlannerSession` (grasps come from the disk cache,
so grasp planning is not timed):
  - the two-part demo through the two-part search (`plan_assembly`) and through the sequence search;
  - the three-part demo (plate, spacer, pin);
  - the four-part case (bar, spacer, pin, peg), and the same with the first order's first or last step failed
    after it was planned (an injected failure, standing in for a motion failure found there): the search rolls
    back and plans the next orders, so the orders tried and steps planned grow with real planning work (a step
    shared with a failed order is not planned again).
The claim: time per planned step stays flat, i.e. planning time grows no worse than linearly in the steps tried.
The machine is shared: compare the columns within one run, and read the load printed before and after.
Run: .venv/bin/python benchmarks/bench_sequence.py [--runs 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cell.build import Cell  # noqa: E402
from cell.planning import build_problem, build_sequence_problem, planner_options  # noqa: E402
from planner.disassembly import assembly_sequences  # noqa: E402
from planner.integrated import PlannerSession, plan_assembly  # noqa: E402
from planner.sequence import StepOutcome, plan_step, search_orders, sequence_settings  # noqa: E402

ASSETS = REPO / "cell" / "assets"


def run_sequence(cell: Cell, fail_step: int | None = None) -> dict:
    """Plan a cell with the sequence search; with `fail_step` (0 = first, -1 = last) that step of the first order
    fails after it was planned."""
    t0 = time.perf_counter()
    problem, options = build_sequence_problem(cell), planner_options(cell, time_limit_s=600)
    level = assembly_sequences(problem.parts, problem.assembled_poses, problem.world, sequence_settings(options),
                               initial_poses=problem.initial_poses)
    t_level = time.perf_counter() - t0
    session, deadline = PlannerSession(), t0 + options.time_limit_s
    first = level.candidates[0]
    doomed = None if fail_step is None else (first.rank, range(len(first.steps))[fail_step])
    step_times = []

    def step(cand, k):
        out = plan_step(problem, options, session, deadline, cand, k)
        step_times.append(out.time_s)
        if (cand.rank, k) == doomed and out.ok:
            return StepOutcome(False, "injected failure", time_s=out.time_s)
        return out

    found = search_orders(level.candidates, step, deadline)
    assert found.solved is not None, [t["reason"] for t in found.tried]
    return {"parts": len(cell.part_names), "orders_tried": len(found.tried), "steps": found.steps_planned,
            "time_s": time.perf_counter() - t0, "level_s": t_level, "step_s": step_times,
            "order": " ".join(found.solved.order)}


def run_two_part(cell: Cell) -> dict:
    t0 = time.perf_counter()
    plan = plan_assembly(build_problem(cell), planner_options(cell), PlannerSession())
    assert plan.solved, plan.reason
    dt = time.perf_counter() - t0
    return {"parts": 2, "orders_tried": 1, "steps": 1, "time_s": dt, "level_s": plan.timings_s["assembly_level"],
            "step_s": [dt], "order": plan.base + " first"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--cases", type=int, default=None, help="the first N cases only")
    args = ap.parse_args()
    cells = {n: Cell.load(ASSETS / f) for n, f in (("2", "demo_cell.yaml"), ("3", "demo_cell_3parts.yaml"),
                                                    ("4", "demo_cell_4parts.yaml"))}
    cases = [("two-part search", lambda: run_two_part(cells["2"])),
             ("sequence, 2 parts", lambda: run_sequence(cells["2"])),
             ("sequence, 3 parts", lambda: run_sequence(cells["3"])),
             ("sequence, 4 parts", lambda: run_sequence(cells["4"])),
             ("4 parts, 1st fails step 1", lambda: run_sequence(cells["4"], 0)),
             ("4 parts, 1st fails step 3", lambda: run_sequence(cells["4"], -1))]
    for cell in cells.values():   # grasps into the disk cache outside the timed runs
        build_sequence_problem(cell) if len(cell.part_names) > 2 else build_problem(cell)
    print(f"load before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1/5/15 min), "
          f"{os.cpu_count()} cores")
    rows = []
    for _ in range(args.runs):
        for name, fn in cases[:args.cases]:
            rows.append((name, fn()))
    print(f"{'case':<26} {'parts':>5} {'orders tried':>12} {'steps':>6} {'planning s':>11} {'s/step':>7} "
          f"{'level s':>8}  step times s; order")
    for name, r in rows:
        steps = " ".join(f"{t:.1f}" for t in r["step_s"])
        print(f"{name:<26} {r['parts']:>5} {r['orders_tried']:>12} {r['steps']:>6} {r['time_s']:>11.2f} "
              f"{r['time_s'] / r['steps']:>7.2f} {r['level_s']:>8.2f}  [{steps}]; {r['order']}")
    print(f"load after: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")


if __name__ == "__main__":
    main()
