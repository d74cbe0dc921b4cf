"""Remote-control latencies: status round trip (idle and while planning) and stop → stopped, over zenoh.

Starts the mock bridge as a process and the cell service in-process on a demo cell copy (free loopback ports),
talks to it with a plain zenoh session, and prints a table. Every wait is bounded.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from cell.build import Cell
from cell.demo import RECORDINGS, free_port, write_demo_cell
from cell.robot_link import bridge_process
from cell.service import CellService
from drivers.zenoh_config import loopback_config, open_session

SCENE = str(RECORDINGS / "scene_regrasp.mcap")
WAIT_S = 60.0


def stats_ms(xs: list[float]) -> str:
    xs = sorted(xs)
    return (f"median {1000 * statistics.median(xs):.2f} ms, p95 {1000 * xs[max(0, int(0.95 * len(xs)) - 1)]:.2f} ms, "
            f"max {1000 * xs[-1]:.2f} ms (n={len(xs)})")


def wait_for(predicate, timeout_s: float = WAIT_S, poll_s: float = 0.001) -> float:
    """Poll until predicate() is true; returns the time it became true. Raises after timeout_s."""
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        if predicate():
            return time.perf_counter()
        time.sleep(poll_s)
    raise TimeoutError("benchmark wait timed out")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 idle status round trips instead of 200")
    n_idle = 20 if ap.parse_args().quick else 200
    out = Path(tempfile.mkdtemp())
    cell = Cell.load(write_demo_cell(out))
    cid = cell.config.cell_id
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rows = []
    with bridge_process(cell, "mock", time_factor=10.0) as _, \
            CellService(cell, listen=endpoint, log_dir=out / "runs", time_factor=10, data_dirs=(RECORDINGS,)) as svc:
        session = open_session(loopback_config([], [endpoint, cell.config.driver.zenoh.bridge_endpoint]))
        events, robot_events = [], []
        session.declare_subscriber(f"cell/{cid}/control/events",
                                   lambda s: events.append((time.perf_counter(), json.loads(s.payload.to_bytes()))))
        session.declare_subscriber(f"cell/{cid}/robot/events",
                                   lambda s: robot_events.append(
                                       (time.perf_counter(), json.loads(s.payload.to_bytes()))))

        def ask(name: str, body: dict | None = None) -> dict:
            replies = list(session.get(f"cell/{cid}/control/{name}",
                                       payload=json.dumps(body or {"version": 1}).encode(), timeout=3.0))
            return json.loads(replies[0].ok.payload.to_bytes())

        def result_of(job: str):
            return next((e for _, e in events if e.get("job_id") == job and e.get("kind") == "result"), None)

        time.sleep(4.0)  # the spare worker finishes its imports
        idle = []
        for _ in range(n_idle):
            t = time.perf_counter()
            ask("status")
            idle.append(time.perf_counter() - t)
        rows.append(("status round trip, idle", stats_ms(idle)))

        job = ask("plan", {"version": 1, "scene": SCENE})["job_id"]
        busy = []
        deadline = time.perf_counter() + WAIT_S
        while result_of(job) is None and time.perf_counter() < deadline:
            t = time.perf_counter()
            ask("status")
            busy.append(time.perf_counter() - t)
            time.sleep(0.01)
        rows.append(("status round trip, while planning", stats_ms(busy)))
        plan = result_of(job)["result"]
        rows.append(("plan job (perceive + plan + time + check)", f"{plan['status']}, {plan.get('timings_s')}"))

        svc.idle.wait(10)
        time.sleep(3.5)  # the next spare worker is ready
        job = ask("run", {"version": 1, "scene": SCENE, "plan": plan["plan_file"]})["job_id"]
        wait_for(lambda: any(e.get("job_id") == job and e.get("kind") == "progress" and e.get("stage") == "execute"
                             and e.get("step", 0) >= 4 for _, e in events))
        time.sleep(0.03)
        n0 = len(robot_events)
        t = time.perf_counter()
        ask("stop", {"version": 1, "reason": "benchmark"})
        t_reply = time.perf_counter() - t
        t_stopped = wait_for(lambda: any(e.get("kind") == "stopped" for _, e in robot_events[n0:])) - t
        t_result = wait_for(lambda: result_of(job) is not None) - t
        rows.append(("stop: reply / robot 'stopped' event / job result",
                     f"{1000 * t_reply:.1f} ms / {1000 * t_stopped:.1f} ms / {1000 * t_result:.0f} ms "
                     f"-> {result_of(job)['result']['status']}"))
        session.close()
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")


if __name__ == "__main__":
    main()
