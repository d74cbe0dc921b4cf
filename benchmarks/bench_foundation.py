"""Foundation benchmark: batched IK throughput, single-query IK time, full-robot collision checks.

Prints a table. Targets on the 2-core reference machine: batched IK >= 20,000 targets/s per arm; a collision
check of robot + table + two parts <= 20 us.
"""

from __future__ import annotations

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
    cell = Cell.load(DEMO_CELL)
    robot = cell.robot
    rows = []
    for arm in Arm:
        ik = BatchIK(robot, arm)
        ik.solve(random_targets(robot, arm, 10, 0), q_base=cell.q_rest)  # builds the seed library once
        for label, targets in (("random reachable", random_targets(robot, arm, 1000, 1)),
                               ("hand-down over table",
                                grasp_like_targets(robot, arm, 1000, 2, cell.config.table.height_m))):
            t, res = timed(lambda: ik.solve(targets, q_base=cell.q_rest), 3)
            rows.append((f"batched IK, 1000 {label}, {arm.value}", f"{1000 / t:,.0f} targets/s",
                         f"solved {res.success.mean() * 100:.1f} %"))
        targets = random_targets(robot, arm, 50, 3)
        t0 = time.perf_counter()
        ok = sum(solve_ik(robot, arm, X).success[0] for X in targets)
        rows.append((f"single IK (pinocchio), {arm.value}", f"{(time.perf_counter() - t0) / 50 * 1e3:.2f} ms/solve",
                     f"solved {ok}/50"))
    ws = cell.world.workspace()
    for name, X in cell.initial_poses().items():
        ws.place_part(name, X)
    rng = np.random.default_rng(0)
    Q = np.tile(cell.q_rest, (5000, 1))
    for arm in Arm:
        idx = robot.arm_indices[arm]
        Q[:, idx] = np.clip(cell.q_rest[idx] + rng.normal(0, 0.3, (5000, 6)), robot.lower[idx], robot.upper[idx])
    t0 = time.perf_counter()
    hits = sum(ws.in_collision(q) for q in Q)
    dt = (time.perf_counter() - t0) / len(Q)
    t0 = time.perf_counter()
    for _ in range(5000):
        ws.in_collision(cell.q_rest)
    dt_free = (time.perf_counter() - t0) / 5000
    active = int(sum(ws.gdata.activeCollisionPairs))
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
