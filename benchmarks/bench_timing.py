"""Benchmark of planner.timing: toppra per segment, a 12-segment demo-like plan, safe stops, cycle time vs bound.

Run: .venv/bin/python benchmarks/bench_timing.py
Cartesian segments are built on the real Nextage model (cell/assets/nextage_open.urdf, pinocchio) by
differential IK along straight TCP lines, so their TCP positions are real FK. Limits: the demo cell's planning caps
(1.0 rad/s, 1.5 rad/s², 15 rad/s³) and the URDF position limits.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from planner.gripper import GripperSpec
from planner.robot import NEXTAGE_GO_INITIAL_DEG, Arm, RobotModel
from planner.timing import (
    GripperAction, Segment, TimingOptions, min_time_velocity_only, stop_duration, safe_stop, time_segment,
    time_segments,
)
from planner.trajectory import GripperCommand, JointLimits, PathKind
from planner.validate import validate_plan

URDF = Path(__file__).resolve().parents[1] / "cell" / "assets" / "nextage_open.urdf"
GRIPPER_S = 0.5


def robot_limits(robot: RobotModel) -> JointLimits:
    """All joints with the URDF position limits and the cell's planning caps."""
    n = robot.nq
    return JointLimits(tuple(robot.joint_names), robot.lower, robot.upper, np.full(n, 1.0), np.full(n, 1.5),
                       np.full(n, 15.0))


def straight_line(robot: RobotModel, arm: Arm, q: np.ndarray, delta_p: np.ndarray,
                  step_m: float = 0.0025) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arm joint waypoints moving the TCP by delta_p (m, W) at fixed orientation; returns (W_arm, P_tcp, q_end)."""
    idx, data = robot.arm_indices[arm], robot.new_data()
    n = max(2, int(np.ceil(np.linalg.norm(delta_p) / step_m)) + 1)
    p0 = robot.fk_tcp(arm, q, data)[:3, 3]
    qs, ps = [q[idx].copy()], [p0]
    for k in range(1, n):
        target = p0 + delta_p * k / (n - 1)
        for _ in range(3):  # Newton steps on position, zero angular velocity keeps the orientation
            err = np.r_[target - robot.fk_tcp(arm, q, data)[:3, 3], np.zeros(3)]
            J = robot.tcp_jacobian(arm, q, data)[:, idx]
            q = q.copy()
            q[idx] += np.linalg.lstsq(J, err, rcond=None)[0]
        qs.append(q[idx].copy())
        ps.append(robot.fk_tcp(arm, q, data)[:3, 3])
    return np.array(qs), np.array(ps), q


def demo_like_items(robot: RobotModel, seed: int = 0) -> list:
    """Per arm: free, approach, [close], lift, carry, insert, [open], retract: 12 segments, 4 gripper actions."""
    rng = np.random.default_rng(seed)
    q = robot.q_from_named({k: np.radians(v) for k, v in NEXTAGE_GO_INITIAL_DEG.items()})
    items: list = []
    for arm in (Arm.RIGHT, Arm.LEFT):
        names = robot.arms[arm].joint_names
        idx = robot.arm_indices[arm]

        def cart(name, delta, v):
            nonlocal q
            W, P, q = straight_line(robot, arm, q, np.asarray(delta, dtype=float))
            items.append(Segment(f"{arm.value}_{name}", names, W, PathKind.CARTESIAN, P, v))

        def free(name, n_via):
            nonlocal q
            W = [q[idx].copy()]
            for _ in range(n_via):
                W.append(np.clip(W[-1] + rng.uniform(-0.25, 0.25, 6), robot.lower[idx] + 0.1, robot.upper[idx] - 0.1))
            q = robot.with_arm_q(arm, q, W[-1])
            items.append(Segment(f"{arm.value}_{name}", names, np.array(W)))

        free("free", 3)
        cart("approach", [0, 0, -0.06], 0.10)
        items.append(GripperAction(arm.value, GripperCommand.CLOSE, GRIPPER_S))
        cart("lift", [0, 0, 0.08], 0.10)
        free("carry", 4)
        cart("insert", [0, 0, -0.025], 0.05)
        items.append(GripperAction(arm.value, GripperCommand.OPEN, GRIPPER_S))
        cart("retract", [0, 0, 0.05], 0.10)
    return items


def median_ms(fn, repeats: int) -> float:
    """Median wall time of fn() in ms."""
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(samples)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per measurement (median reported)")
    repeats = max(1, ap.parse_args().repeats)
    robot = RobotModel(URDF, GripperSpec())
    limits = robot_limits(robot)
    items = demo_like_items(robot)
    segments = [s for s in items if isinstance(s, Segment)]

    print("toppra per segment (6 DOF, Nextage arm, auto grid + 0.97 margin); limit ratios from 2 kHz samples, TCP "
          "speed from FK of those samples")
    print(f"{'segment':<16}{'kind':<10}{'N wp':>5}{'time ms':>9}{'dur s':>8}{'lb s':>7}{'max v/vl':>9}{'max a/al':>9}"
          f"{'tcp/cap':>8}")
    dense = TimingOptions(control_rate_hz=2000.0)
    per_segment = []
    for seg in segments:
        ms = median_ms(lambda: time_segment(seg, limits), repeats)
        per_segment.append(ms)
        traj = time_segment(seg, limits, dense)  # 2 kHz samples for the overshoot columns
        sub = limits.subset(seg.joint_names)
        tcp = "-"
        if seg.kind is PathKind.CARTESIAN:
            arm = next(a for a, spec in robot.arms.items() if spec.joint_names == seg.joint_names)
            p = np.array([robot.fk_tcp(arm, robot.with_arm_q(arm, np.zeros(robot.nq), qa))[:3, 3] for qa in traj.q])
            tcp = f"{(np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(traj.t)).max() / seg.max_tcp_speed_mps:.4f}"
        print(f"{seg.name:<16}{seg.kind.value:<10}{seg.path.shape[0]:>5}{ms:>9.2f}{traj.duration:>8.3f}"
              f"{min_time_velocity_only(seg, limits):>7.3f}{(np.abs(traj.qd) / sub.velocity).max():>9.4f}"
              f"{(np.abs(traj.qdd) / sub.acceleration).max():>9.4f}{tcp:>8}")
    print(f"per segment: median {statistics.median(per_segment):.2f} ms, max {max(per_segment):.2f} ms "
          f"(target < 10 ms)\n")

    plan_ms = median_ms(lambda: time_segments(items, limits), repeats)
    plan = time_segments(items, limits)
    check_ms = median_ms(lambda: validate_plan(plan, limits), repeats)
    report = validate_plan(plan, limits)
    print(f"whole plan: {len(segments)} segments + {len(items) - len(segments)} gripper actions timed in "
          f"{plan_ms:.1f} ms (target < 100 ms); validate_plan {check_ms:.1f} ms, ok = {report.ok}")
    bound = sum(min_time_velocity_only(s, limits) for s in segments) + GRIPPER_S * (len(items) - len(segments))
    print(f"cycle time {plan.cycle_time_s:.2f} s vs lower bound {bound:.2f} s (velocity caps alone + gripper "
          f"time), ratio {plan.cycle_time_s / bound:.2f}\n")

    print("safe stop from random in-limit states (ruckig, velocity interface, phase sync)")
    print(f"{'DOF':>4}{'calculate µs':>14}{'+ sample 200 Hz µs':>20}{'mean stop s':>13}")
    rng = np.random.default_rng(1)
    for dof in (6, 7, 15):
        lim = JointLimits(tuple(f"j{i}" for i in range(dof)), np.full(dof, -3.0), np.full(dof, 3.0),
                          np.full(dof, 1.0), np.full(dof, 1.5), np.full(dof, 15.0))
        states = [(rng.uniform(-1, 1, dof), rng.uniform(-0.9, 0.9, dof), rng.uniform(-1, 1, dof)) for _ in range(500)]
        t0 = time.perf_counter()
        durations = [stop_duration(q, qd, qdd, lim) for q, qd, qdd in states]
        calc_us = 1e6 * (time.perf_counter() - t0) / len(states)
        t0 = time.perf_counter()
        for q, qd, qdd in states[:100]:
            safe_stop(q, qd, qdd, lim)
        full_us = 1e6 * (time.perf_counter() - t0) / 100
        print(f"{dof:>4}{calc_us:>14.1f}{full_us:>20.0f}{np.mean(durations):>13.3f}")
    print("(target < 50 µs for the calculation)")


if __name__ == "__main__":
    main()
