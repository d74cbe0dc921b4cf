"""Every headline figure of the project with its target, in one table: where the project stands in one command.

Each row is measured here (start-up and `cell plan` processes, the integrated planner, warm re-plans, collision
checks, batched IK, perception, timing, storyboard) or by a benchmark's own `measure`-style function; the peer
rows need pybullet and a pybullet-planning checkout (see bench_peers.py) and say "skipped" without them.
Timings depend on the machine's load, printed first. Run: .venv/bin/python benchmarks/run_all.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "benchmarks"
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(BENCH))
DEMO = REPO / "cell" / "assets" / "demo_cell.yaml"
ROWS: list[tuple[str, str, str, str]] = []     # figure, measured, target, status


def row(name: str, value: float | None, target: float, unit: str, below: bool = True, fmt: str = "{:.3g}",
        note: str = "") -> None:
    """Add a row; `below` = the target is an upper bound."""
    if value is None:
        ROWS.append((name, "skipped" + (f" ({note})" if note else ""), f"{'<' if below else '≥'} {target:g} {unit}",
                     "-"))
        return
    ok = value < target if below else value >= target
    ROWS.append((name, fmt.format(value) + f" {unit}" + (f" ({note})" if note else ""),
                 f"{'<' if below else '≥'} {target:g} {unit}", "ok" if ok else "MISSED"))


def _process_s(args: list[str], env: dict, repeats: int) -> tuple[float, str]:
    """Median process wall time and a note naming any non-zero exit (e.g. a plan not solved in its time limit)."""
    times, codes = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        out = subprocess.run([sys.executable, *args], env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
        times.append(time.perf_counter() - t)
        if out.returncode:
            codes.append(f"exit {out.returncode}: {(out.stderr.strip().splitlines() or [''])[0][:80]}")
    return statistics.median(times), "; ".join(codes)


def startup(repeats: int) -> None:
    """`cell --help`, the imports of `cell plan`, and `cell plan` on the demo with an empty and a warm cache."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    wall, note = _process_s(["-m", "cell.cli", "--help"], env, repeats)
    row("`cell --help` process wall", wall, 0.3, "s", note=note)
    code = ("import time; t = time.perf_counter(); import cell.cli, cell.build, cell.planning, planner.plan_timing, "
            "planner.validate; print(time.perf_counter() - t)")
    out = [float(subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True,
                                timeout=300, check=True).stdout) for _ in range(repeats)]
    row("imports of `cell plan`", statistics.median(out), 1.0, "s")
    with tempfile.TemporaryDirectory() as cache:
        env_c = {**env, "XDG_CACHE_HOME": cache}
        wall, note = _process_s(["-m", "cell.cli", "plan", str(DEMO)], env_c, 1)
        row("`cell plan` demo, empty cache, process wall", wall, 4.0, "s", note=note)
        wall, note = _process_s(["-m", "cell.cli", "plan", str(DEMO)], env_c, repeats)
        row("`cell plan` demo, warm disk cache, process wall", wall, 2.0, "s", note=note)


def planner_rows() -> None:
    import bench_planner

    r = bench_planner.run_fresh(bench_planner.CELLS["demo"])
    t = bench_planner.TARGETS
    row("integrated planner, demo, cold in-process", r["cold_s"], t["cold_s"], "s")
    row("integrated planner, demo, warm (same inputs, same session)", r["warm_s"], t["warm_s"], "s")
    row("motion query median in the demo plan", 1e3 * float(np.median(r["motion_times_s"])), t["motion_median_ms"],
        "ms")
    row("planner peak RSS", r["peak_rss_mb"], t["peak_rss_mb"], "MB")


def replan_rows(queries: int) -> None:
    import bench_replan

    r = bench_replan.measure(queries)
    times = [x["planner_s"] for x in r["rows"]]
    solved = sum(x["status"] == "solved" for x in r["rows"])
    row("warm re-plan after a part moved (median)", float(np.median(times)), bench_replan.TARGET_MEDIAN_S, "s",
        note=f"{solved}/{len(times)} solved")


def foundation_rows() -> None:
    """Collision check of the full robot + table + two parts, and batched IK throughput."""
    from cell.build import Cell
    from planner.ik import BatchIK
    from planner.robot import Arm

    cell = Cell.load(DEMO)
    robot, ws = cell.robot, cell.world.workspace()
    for name, X in cell.initial_poses().items():
        ws.place_part(name, X)
    rng = np.random.default_rng(0)
    Q = np.tile(cell.q_rest, (2000, 1))
    for arm in Arm:
        idx = robot.arm_indices[arm]
        Q[:, idx] = np.clip(cell.q_rest[idx] + rng.normal(0, 0.3, (2000, 6)), robot.lower[idx], robot.upper[idx])
    per = []
    for chunk in np.array_split(Q, 20):
        t = time.perf_counter()
        for q in chunk:
            ws.in_collision(q)
        per.append((time.perf_counter() - t) / len(chunk))
    row("collision check, robot + table + two parts (median of 20 batches)", 1e6 * statistics.median(per), 10.0, "µs")
    ik = BatchIK(robot, Arm.RIGHT)
    idx = robot.arm_indices[Arm.RIGHT]
    q = np.tile(cell.q_rest, (1000, 1))
    q[:, idx] = rng.uniform(robot.lower[idx], robot.upper[idx], (1000, 6))
    X = np.stack([robot.fk_tcp(Arm.RIGHT, qi) for qi in q])
    ik.solve(X[:10], q_base=cell.q_rest)
    times = []
    for _ in range(3):     # the median of three: the first large batch also pays for fresh memory
        t = time.perf_counter()
        ik.solve(X, q_base=cell.q_rest)
        times.append(time.perf_counter() - t)
    row("batched IK, 1000 random targets, right arm (median of 3)", 1000 / statistics.median(times), 20000,
        "targets/s", below=False, fmt="{:,.0f}")


def perception_rows() -> None:
    import bench_perception
    import make_test_data as mtd

    cpu: list[float] = []
    times, _, _, _ = bench_perception.run(1280, 720, 1000.0, 0.6, mtd.load_demo(), np.random.default_rng(0),
                                          cpu_times=cpu)
    row("perception, 1280x720 frame, demo scenes (median)", 1e3 * float(np.median(times)), 10.0, "ms",
        note=f"CPU {1e3 * float(np.median(cpu)):.3g} ms")


def timing_rows() -> None:
    import bench_timing
    from planner.gripper import GripperSpec
    from planner.robot import RobotModel
    from planner.timing import Segment, time_segment, time_segments

    robot = RobotModel(bench_timing.URDF, GripperSpec())
    limits = bench_timing.robot_limits(robot)
    items = bench_timing.demo_like_items(robot)
    per = [bench_timing.median_ms(lambda s=s: time_segment(s, limits), 3) for s in items if isinstance(s, Segment)]
    row("toppra per segment (median)", statistics.median(per), 10.0, "ms")
    row("timing a whole demo-like plan", bench_timing.median_ms(lambda: time_segments(items, limits), 3), 100.0, "ms")


def storyboard_rows() -> None:
    import bench_runlog_storyboard

    with tempfile.TemporaryDirectory() as tmp:
        rows = bench_runlog_storyboard.bench_storyboard(Path(tmp), 1)
    name, value = next((n, v) for n, v in rows if "storyboard" in n.lower())
    row(f"storyboard ({name.strip()})", value, 3.0, "s")


def sim_rows() -> None:
    """`cell demo --backend sim` (teach, closed-loop run in MuJoCo): the physics' real-time factor while the robot
    moves, the X_AB error measured in the physics, and the demo's wall time."""
    from cell.demo import write_demo_cell
    from cell.demo_sim import SIM_LEASE_MS, sim_demo

    with tempfile.TemporaryDirectory(prefix="run-all-sim-") as tmp:
        out = Path(tmp)
        t = time.perf_counter()
        s = sim_demo(out, quiet=True, cell_path=write_demo_cell(out, lease_ms=SIM_LEASE_MS))
        wall = time.perf_counter() - t
    row("sim demo: physics real-time factor while moving", s["sim_real_time_factor"], 5.0, "x", below=False,
        note=f"{s['status']}, {wall:.0f} s demo wall")
    row("sim demo: X_AB error in the physics", s["physics_relative_pose_error_mm"], 2.0, "mm",
        note=f"{s['physics_relative_pose_error_deg']} deg")


def sim_catalogue_rows() -> None:
    """Cold sim model generation (demo and catalogue cells) and the catalogue executed in physics (minutes)."""
    import bench_sim

    gen = bench_sim.generation_rows(None, True, True)
    worst = max(gen, key=lambda r: float(r[1]))
    row("sim model generation, cold, slowest cell", float(worst[1]), 10.0, "s", note=worst[0])
    _, solved, assembled, _ = bench_sim.catalogue_rows(None)
    row("solved catalogue plans assembled in physics (2 mm / 2°)", 100.0 * assembled / max(solved, 1), 95.0, "%",
        below=False, fmt="{:.0f}", note=f"{assembled} of {solved}")


def peer_rows(queries: int, ik_targets: int) -> None:
    import bench_peers

    peer_dir = Path(os.environ.get("PYBULLET_PLANNING_DIR", "/tmp/peers/pybullet-planning"))
    try:
        r = bench_peers.measure(peer_dir, queries, ik_targets)
    except ImportError as exc:
        for name, target in (("motion vs pybullet-planning", 30.0), ("IK vs pybullet", 8.0)):
            row(name, None, target, "x", below=False, note=str(exc).split(":")[0])
        return
    for r_ in bench_peers.summary_rows(r):
        row(r_["name"], r_["value"], r_["target"], "x", below=False, fmt="{:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and peer queries (a few minutes less)")
    ap.add_argument("--skip", default="", help="comma-separated groups to skip: startup,planner,replan,"
                                               "foundation,perception,timing,storyboard,sim,sim_catalogue,peers")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    load0 = os.getloadavg()[0]
    groups = {"startup": lambda: startup(1 if args.quick else 3), "planner": planner_rows,
              "replan": lambda: replan_rows(6 if args.quick else 12), "foundation": foundation_rows,
              "perception": perception_rows, "timing": timing_rows, "storyboard": storyboard_rows, "sim": sim_rows,
              "sim_catalogue": sim_catalogue_rows,
              "peers": lambda: peer_rows(10 if args.quick else 30, 200 if args.quick else 1000)}
    for name, fn in groups.items():
        if name in skip:
            continue
        t = time.perf_counter()
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - one failing group must not hide the others
            ROWS.append((f"{name}: failed", f"{type(exc).__name__}: {exc}"[:120], "", "ERROR"))
        print(f"[{name}: {time.perf_counter() - t:.0f} s]", file=sys.stderr, flush=True)
    print(f"load: {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end (1-min average), "
          f"{os.cpu_count()} cores\n")
    w = max(len(r[0]) for r in ROWS)
    print(f"| {'figure':<{w}} | measured | target | status |\n|{'-' * (w + 2)}|---|---|---|")
    for name, value, target, status in ROWS:
        print(f"| {name:<{w}} | {value} | {target} | {status} |")


if __name__ == "__main__":
    main()
