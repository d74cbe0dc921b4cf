"""The control service's worker process: loads the cell once, waits for one job, runs it, reports over a socket.

`python -m cell.service_worker CELL FD` — FD is this process's end of a socketpair made by the service, used as
a `multiprocessing.connection.Connection` (pickled tuples). It is a separate process because perception and OMPL
planning hold the GIL for seconds, which would stall the service's zenoh callbacks (technotes §3.4); it is a plain
subprocess rather than a multiprocessing child so that no caller needs a `__main__` guard. One job per process: a
stopped teach or plan is ended by terminating the process (nothing moves then), and the next job starts clean.
To the service: ("ready",), ("event", kind, stage, message, data), ("result", dict).
From the service: the job dict, then ("stop", reason) at any time; end of file (the service died) also stops.
"""

from __future__ import annotations

import logging
import re
import sys
import threading
import time
import traceback
from pathlib import Path

_STEP = re.compile(r"^step (\d+)/(\d+)")


class _Reporter:
    """Thread-safe sender of events and the result to the service."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.lock = threading.Lock()

    def send(self, *msg) -> None:
        with self.lock:
            try:
                self.conn.send(msg)
            except OSError:                 # the service is gone (the stop watcher then stops the job)
                pass

    def workflow_event(self, stage: str, message: str, data: dict) -> None:
        """A run_cell event: steps of the executor become progress events, the rest stage events."""
        m = _STEP.match(message)
        kind = "progress" if m and stage in ("execute", "gripper") else "stage"
        extra = {"step": int(m.group(1)), "steps": int(m.group(2))} if kind == "progress" else {}
        self.send("event", kind, stage, message, {**_plain(data), **extra})


class _WarningForwarder(logging.Handler):
    """Forwards WARNING and above log records of the worker as warning events."""

    def __init__(self, reporter: _Reporter) -> None:
        super().__init__(logging.WARNING)
        self.reporter = reporter

    def emit(self, record: logging.LogRecord) -> None:
        self.reporter.send("event", "warning", record.name, record.getMessage()[:2000], {})


def _plain(data: dict) -> dict:
    """JSON-safe copy of an event's data (numpy → lists)."""
    from cell.runlog import to_jsonable

    return to_jsonable(data or {})


def _stop_watcher(conn, executor_box: list, done: threading.Event) -> None:
    """When the service asks to stop (or dies), stop every executor of this job (also one made after the request)."""
    try:
        while conn.recv()[0] != "stop":
            pass
    except (EOFError, OSError):
        pass
    stopped: set[int] = set()
    while not done.is_set():
        for ex in list(executor_box):
            if id(ex) not in stopped:
                stopped.add(id(ex))
                ex.stop()
        done.wait(0.01)


def _teach(cell, job: dict, log, reporter: _Reporter) -> dict:
    from cell.runlog import TEACH_TOPIC
    from cell.vision import open_source, teach

    req = job["request"]
    reporter.send("event", "stage", "teach", f"teaching X_AB from {req.get('source') or 'the cell file source'}", {})
    source = req.get("source")
    if source and Path(source).suffix.lower() == ".mcap":
        log.reference("/recordings/teach", source)
    src = open_source(cell, source, scene="teach")
    t = time.perf_counter()
    if len(cell.part_names) > 2:
        return _teach_parts(cell, src, req, source, log, t)
    res = teach(cell, src, max_frames=req.get("max_frames", 60), source_name=str(source or "cell file source"))
    log.json(TEACH_TOPIC, {"X_AB": res.X_AB, "info": res.info, "path": str(res.path)})
    msg = (f"taught X_AB from {res.n_used} of {res.n_frames} frames: translation "
           f"{[round(float(1000 * v), 2) for v in res.X_AB[:3, 3]]} mm")
    log.event("teach", msg, **res.info)
    return {"status": "done", "stage": "teach", "message": msg, "teach_file": str(res.path),
            "summary": {"X_AB": res.X_AB.tolist(), **res.info}, "timings_s": {"teach": time.perf_counter() - t}}


def _teach_parts(cell, src, req: dict, source, log, t: float) -> dict:
    """The teach job on a cell of three or more parts: every part's pose relative to the first."""
    from cell.runlog import TEACH_TOPIC
    from cell.teach_parts import teach_parts

    res = teach_parts(cell, src, max_frames=req.get("max_frames", 60), source_name=str(source or "cell file source"))
    poses = {n: X.tolist() for n, X in res.poses.items()}
    log.json(TEACH_TOPIC, {"poses": poses, "info": res.info, "path": str(res.path)})
    msg = f"taught the assembled poses of {len(poses)} parts from {res.n_used} of {res.n_frames} frames"
    log.event("teach", msg, **res.info)
    return {"status": "done", "stage": "teach", "message": msg, "teach_file": str(res.path),
            "summary": {"poses": poses, **res.info}, "timings_s": {"teach": time.perf_counter() - t}}


def _plan_or_run(cell, job: dict, log, reporter: _Reporter, executor_box: list) -> dict:
    from cell.closed_loop import loop_camera
    from cell.robot_link import connect_driver
    from cell.vision import open_source
    from cell.workflow import run_cell

    req, command = job["request"], job["command"]
    dry_run = command == "plan" or req.get("dry_run", False)
    scene = req.get("scene")
    if scene and Path(scene).suffix.lower() == ".mcap":
        log.reference("/recordings/scene", scene)
    source = open_source(cell, scene) if scene else None
    kwargs = dict(runlog=log, scene=source, plan_file=req.get("plan"), dry_run=dry_run,
                  on_event=reporter.workflow_event, executor_box=executor_box, time_factor=job["time_factor"],
                  time_limit_s=req.get("time_limit_s"), look=None if dry_run else loop_camera(cell, scene or None))
    if dry_run:
        outcome = run_cell(cell, None, **kwargs)
    else:
        reporter.send("event", "stage", "connect", "connecting to the robot bridge", {})
        with connect_driver(cell) as driver:
            outcome = run_cell(cell, driver, **kwargs)
    out = outcome.to_dict()
    if outcome.plan is not None and outcome.plan.solved and req.get("plan") is None:
        plan_file = Path(job["run_log"]).with_suffix(".plan.json")
        outcome.plan.save(plan_file)
        out["plan_file"] = str(plan_file)
    elif req.get("plan"):
        out["plan_file"] = req["plan"]
    return out


def worker_main(cell_path: str, conn) -> None:
    """Entry point of the worker process (see the module docstring for the messages)."""
    from cell.build import Cell
    from cell.runlog import RunLog

    reporter = _Reporter(conn)
    logging.captureWarnings(True)
    root = logging.getLogger()
    root.setLevel(logging.WARNING)
    root.addHandler(_WarningForwarder(reporter))
    cell = Cell.load(cell_path)
    cell.robot, cell.world, cell.parts      # warm the expensive pieces while idle  # noqa: B018
    reporter.send("ready")
    try:
        job = conn.recv()
    except EOFError:                        # the service closed without giving us work
        return
    executor_box: list = []
    done = threading.Event()
    threading.Thread(target=_stop_watcher, args=(conn, executor_box, done), daemon=True).start()
    try:
        with RunLog(job["run_log"], {"cell": str(cell.path), "job_id": job["job_id"], "command": job["command"],
                                     "request": str(job["request"])}) as log:
            log.event("start", f"{job['command']} job {job['job_id']} from the control service")
            try:
                if job["command"] == "teach":
                    result = _teach(cell, job, log, reporter)
                else:
                    result = _plan_or_run(cell, job, log, reporter, executor_box)
            except Exception as exc:  # noqa: BLE001 - every failure becomes the job's result, with its type
                result = _failure(job, exc)
                log.event("abort", result["message"], traceback=traceback.format_exc()[-4000:])
    except Exception as exc:  # noqa: BLE001 - the run log itself could not be written
        result = _failure(job, exc)
    finally:
        done.set()
    reporter.send("result", result)


def _failure(job: dict, exc: Exception) -> dict:
    """A job result for an exception: `failed` for our typed errors (bad input, cannot plan), else `error`."""
    typed = type(exc).__name__.endswith("Error") and type(exc).__module__.split(".")[0] in {
        "cell", "planner", "perception", "drivers", "calibration"}
    return {"status": "failed" if typed else "error", "stage": job["command"],
            "message": f"{type(exc).__name__}: {exc}"}


if __name__ == "__main__":
    from multiprocessing.connection import Connection

    worker_main(sys.argv[1], Connection(int(sys.argv[2])))
