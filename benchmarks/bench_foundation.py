"""Foundation benchmark: batched IK throughput, single-query IK time, full-robot collision checks.

Prints a table. Targets on the 2-core reference machine: batched IK >= 20,000 targets/s per arm; a collision
check of robot + table + two parts <= 10 us.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cell.build import Cell
from cell.demo import DEMO_CELL
from planner.ik import BatchIK, solve_ik
from planner.robot import Arm


def random_targets(robot, arm, n, seed):
    rng = np.random.default_rng(seed)
    idx = robot.arm_indices[arm]
    Q = np.zeros((n, robot.nq))
    Q[:, idx] = rng.uniform(robot.lower[idx], robot.upper[idx], (n, 6))
    return np.array([robot.fk_tcp(arm, q) for q in Q])


def grasp_like_targets(robot, arm, n, seed, table_z):
    """Hand-down poses over the table in front of the arm: what the planner actually asks."""
    rng = np.random.default_rng(seed)
    side = -1.0 if arm == Arm.RIGHT else 1.0
    X = np.tile(np.eye(4), (n, 1, 1))
    yaw = rng.uniform(-np.pi, np.pi, n)
    X[:, 0, 0], X[:, 0, 1], X[:, 1, 0], X[:, 1, 1] = np.cos(yaw), np.sin(yaw), np.sin(yaw), -np.cos(yaw)
    X[:, 2, 2] = -1.0
    X[:, :3, 3] = np.c_[rng.uniform(0.3, 0.5, n), side * rng.uniform(0.0, 0.3, n), table_z + rng.uniform(0.02, 0.1, n)]
    return X


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a tenth of the targets and collision checks")
    scale = 10 if ap.parse_args().quick else 1
    n_ik, n_single, n_check = 1000 // scale, 50 // scale, 5000 // scale
    cell = Cell.load(DEMO_CELL)
    robot = cell.robot
    rows = []
    for arm in Arm:
        ik = BatchIK(robot, arm)
        ik.solve(random_targets(robot, arm, 10, 0), q_base=cell.q_rest)  # builds the seed library once
        for label, targets in (("random reachable", random_targets(robot, arm, n_ik, 1)),
                               ("hand-down over table",
                                grasp_like_targets(robot, arm, n_ik, 2, cell.config.table.height_m))):
            t, res = timed(lambda: ik.solve(targets, q_base=cell.q_rest), 3)
            rows.append((f"batched IK, {n_ik} {label}, {arm.value}", f"{n_ik / t:,.0f} targets/s",
                         f"solved {res.success.mean() * 100:.1f} %"))
        targets = random_targets(robot, arm, n_single, 3)
        t0 = time.perf_counter()
        ok = sum(solve_ik(robot, arm, X).success[0] for X in targets)
        ms = (time.perf_counter() - t0) / n_single * 1e3
        rows.append((f"single IK (pinocchio), {arm.value}", f"{ms:.2f} ms/solve", f"solved {ok}/{n_single}"))
    ws = cell.world.workspace()
    for name, X in cell.initial_poses().items():
        ws.place_part(name, X)
    rng = np.random.default_rng(0)
    Q = np.tile(cell.q_rest, (n_check, 1))
    for arm in Arm:
        idx = robot.arm_indices[arm]
        Q[:, idx] = np.clip(cell.q_rest[idx] + rng.normal(0, 0.3, (n_check, 6)), robot.lower[idx], robot.upper[idx])
    t0 = time.perf_counter()
    hits = sum(ws.in_collision(q) for q in Q)
    dt = (time.perf_counter() - t0) / len(Q)
    t0 = time.perf_counter()
    for _ in range(n_check):
        ws.in_collision(cell.q_rest)
    dt_free = (time.perf_counter() - t0) / n_check
    active = len(ws.active_pairs())
    rows.append(("collision check, random configs near rest", f"{dt * 1e6:.1f} us/check",
                 f"{hits / len(Q) * 100:.0f} % colliding"))
    rows.append(("collision check, free rest pose (all pairs)", f"{dt_free * 1e6:.1f} us/check",
                 f"{1 / dt_free:,.0f} checks/s, {active} active pairs"))
    width = max(len(r[0]) for r in rows)
    print(f"{'measure':<{width}}  {'value':>22}  note")
    for a, b, c in rows:
        print(f"{a:<{width}}  {b:>22}  {c}")


if __name__ == "__main__":
    main()
