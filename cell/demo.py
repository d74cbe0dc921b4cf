"""`cell demo`: the bundled demo cell end to end (grows with the project; the command stays the same)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from cell.build import Cell
from cell.info import cell_info, format_info
from planner.ik import BatchIK
from planner.robot import Arm

DEMO_CELL = Path(__file__).resolve().parent / "assets" / "demo_cell.yaml"


def run_demo(out_dir: Path | None = None, as_json: bool = False) -> int:
    """Load the demo cell, summarise it and solve IK for grasp-height poses over the table."""
    t0 = time.perf_counter()
    cell = Cell.load(DEMO_CELL)
    info = cell_info(cell)
    robot = cell.robot
    h = cell.config.table.height_m
    targets = []
    for x, y in [(0.35, -0.2), (0.45, 0.0), (0.40, 0.25), (0.5, -0.1)]:
        X = np.eye(4)
        X[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach straight down
        X[:3, 3] = [x, y, h + 0.03]
        targets.append(X)
    ik = {arm.value: BatchIK(robot, arm).solve(np.array(targets), q_base=cell.q_rest).success.tolist() for arm in Arm}
    result = {"info": info, "ik_reachable": ik, "wall_time_s": round(time.perf_counter() - t0, 2)}
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print(format_info(info))
        print("  IK, hand down 3 cm above the table at (0.35,-0.2) (0.45,0) (0.40,0.25) (0.5,-0.1):")
        for arm, ok in ik.items():
            print(f"    {arm:<5} " + " ".join("reachable" if o else "out-of-reach" for o in ok))
        print(f"  done in {result['wall_time_s']} s")
    return 0
