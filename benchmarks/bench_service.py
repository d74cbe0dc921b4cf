"""Remote-control latencies: status round trip (idle and while planning) and stop → stopped, over zenoh.

Starts the mock bridge as a process and the cell service in-process on a demo cell copy (free loopback ports),
talks to it with a plain zenoh session, and prints a table. Every wait is bounded.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from cell.build import Cell
from cell.demo import RECORDINGS, free_port, write_demo_cell
from cell.robot_link import bridge_process
from cell.service import CellService
from drivers.zenoh_config import exit_process, loopback_config, open_session, teardown

SCENE = str(RECORDINGS / "scene_regrasp.mcap")
WAIT_S = 60.0
EXIT_BUDGET_S = 60.0     # after an error the cleanup gets this long; then every thread's stack is printed and it exits


class NoReply(RuntimeError):
    """A control query got no answer in time."""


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 idle status round trips instead of 200")
    ap.add_argument("--ask-timeout", type=float, default=3.0, help="s a control query waits for its reply")
    a = ap.parse_args()
    if not a.ask_timeout > 0:
        ap.error(f"--ask-timeout must be > 0 s, got {a.ask_timeout}")
    try:
        rows = run(20 if a.quick else 200, a.ask_timeout)
    except (NoReply, TimeoutError) as exc:
        print(f"bench_service: error: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        faulthandler.cancel_dump_traceback_later()
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    return 0


def run(n_idle: int, ask_timeout_s: float) -> list[tuple[str, str]]:
    """Start the bridge and the service, measure; the table's rows. After an error the cleanup is bounded."""
    out = Path(tempfile.mkdtemp())
    cell = Cell.load(write_demo_cell(out))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rows: list[tuple[str, str]] = []
    with bridge_process(cell, "mock", time_factor=10.0) as _, \
            CellService(cell, listen=endpoint, log_dir=out / "runs", time_factor=10, data_dirs=(RECORDINGS,)) as svc:
        session = open_session(loopback_config([], [endpoint, cell.config.driver.zenoh.bridge_endpoint]))
        try:
            measure(session, svc, cell.config.cell_id, n_idle, ask_timeout_s, rows)
        except BaseException:
            # a job may still run and a peer may not answer: never wait forever in the exits below; closing the
            # session also ends zenoh's callback threads, which would otherwise keep the interpreter from exiting
            faulthandler.dump_traceback_later(EXIT_BUDGET_S, exit=True)
            raise
        finally:
            teardown(session)
    return rows


def measure(session, svc: CellService, cid: str, n_idle: int, ask_timeout_s: float, rows: list[tuple[str, str]]
            ) -> None:
    """Status round trips (idle, while planning), then a run stopped mid-execution; appends to rows."""
    events, robot_events = [], []
    session.declare_subscriber(f"cell/{cid}/control/events",
                               lambda s: events.append((time.perf_counter(), json.loads(s.payload.to_bytes()))))
    session.declare_subscriber(f"cell/{cid}/robot/events",
                               lambda s: robot_events.append(
                                   (time.perf_counter(), json.loads(s.payload.to_bytes()))))

    def ask(name: str, body: dict | None = None) -> dict:
        key = f"cell/{cid}/control/{name}"
        replies = list(session.get(key, payload=json.dumps(body or {"version": 1}).encode(), timeout=ask_timeout_s))
        ok = [r.ok for r in replies if r.ok is not None]
        if not ok:
            errors = [r.err.payload.to_string()[:200] for r in replies if r.err is not None]
            raise NoReply(f"no reply on {key} within {ask_timeout_s:g} s"
                          + (f" (error replies: {errors})" if errors else " (is the cell service up and free?)"))
        return json.loads(ok[0].payload.to_bytes())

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
    if result_of(job) is None:
        raise TimeoutError(f"plan job {job} gave no result within {WAIT_S:.0f} s")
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


if __name__ == "__main__":
    sys.exit(exit_process(main()))
