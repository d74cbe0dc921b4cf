"""Motion queries on the demo cell: transit/carry between random grasp-like configurations over the table.

Prints median/p95 planning time, success rate and validity calls, for free transits (no obstacle) and for the
same queries with a pillar on the table, and for 6 cm linear approaches.
Run: .venv/bin/python benchmarks/bench_motion.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.cartesian import approach_axis, plan_linear_motion  # noqa: E402
from planner.collision import BoxObstacle, CollisionWorld, TableSpec  # noqa: E402
from planner.gripper import GripperSpec  # noqa: E402
from planner.ik import solve_ik  # noqa: E402
from planner.motion import MotionOptions, check_path, configure_ompl, plan_joint_motion  # noqa: E402
from planner.parts import load_part  # noqa: E402
from planner.robot import NEXTAGE_GO_INITIAL_DEG, Arm, RobotModel  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

ASSETS = Path(__file__).resolve().parents[1] / "cell" / "assets"
N_QUERIES = 60


def grasp_like(robot, ws, q0, arm, rng, n):
    """n collision-free IK solutions, TCP 8–15 cm over the arm's half of the table, pointing down, yaw ±0.5 rad."""
    out = []
    sign = -1 if arm is Arm.RIGHT else 1
    for _ in range(20 * n):
        if len(out) == n:
            break
        X = robot.fk_tcp(arm, q0)
        X[:3, :3] = Rotation.from_euler("z", rng.uniform(-0.5, 0.5)).as_matrix() @ X[:3, :3]
        X[:3, 3] = [rng.uniform(0.3, 0.5), sign * rng.uniform(0.0, 0.3), rng.uniform(-0.07, 0.0)]
        r = solve_ik(robot, arm, X, q0)
        if r.success[0] and not ws.in_collision(r.q[0]):
            out.append(r.q[0])
    return out


def row(name, times, ok, calls):
    t = np.array(times) * 1000
    print(f"| {name:<32} | {len(t):3d} | {np.mean(ok) * 100:5.1f} % | {np.median(t):7.1f} "
          f"| {np.percentile(t, 95):7.1f} | {np.median(calls):7.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=N_QUERIES, help="queries per query set")
    n_queries = max(1, ap.parse_args().queries)
    configure_ompl(1)
    robot = RobotModel(ASSETS / "nextage_open.urdf", GripperSpec())
    q0 = robot.q_from_named({k: np.deg2rad(v) for k, v in NEXTAGE_GO_INITIAL_DEG.items()})
    parts = {n: load_part(ASSETS / "parts" / f"{n}.stl", scale=0.001).mesh for n in ("block", "peg")}
    X_WO = np.eye(4)
    X_WO[:3, 3] = [0.45, -0.15, 0.0]
    worlds = {"free": CollisionWorld(robot, TableSpec(-0.15), parts, q_rest=q0),
              "pillar": CollisionWorld(robot, TableSpec(-0.15), parts,
                                       (BoxObstacle("pillar", (0.05, 0.05, 0.3), X_WO),), q_rest=q0)}
    print("| query set                        |   N | success | median ms | p95 ms | val. calls |")
    print("|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for wname, world in worlds.items():
        ws = world.workspace()
        for arm in Arm:
            qs = grasp_like(robot, ws, q0, arm, rng, n_queries + 1)
            times, ok, calls, methods = [], [], [], []
            for a, b in zip(qs[:-1], qs[1:]):
                r = plan_joint_motion(ws, arm, a, b, MotionOptions(time_limit_s=1.0, seed=1))
                good = r.ok and check_path(world.workspace(), r.path, 0.005) is None
                times.append(r.planning_time_s)
                ok.append(good)
                calls.append(r.validity_calls)
                methods.append(r.method)
            row(f"transit {wname} {arm.value} (straight {methods.count('straight')})", times, ok, calls)
        qs = grasp_like(robot, ws, q0, Arm.RIGHT, rng, n_queries)
        times, ok, calls = [], [], []
        for q in qs:
            r = plan_linear_motion(robot, ws, Arm.RIGHT, q, 0.06 * approach_axis(robot.fk_tcp(Arm.RIGHT, q)))
            times.append(r.planning_time_s)
            ok.append(r.ok)
            calls.append(r.validity_calls)
        row(f"linear 6 cm approach {wname}", times, ok, calls)


if __name__ == "__main__":
    main()
