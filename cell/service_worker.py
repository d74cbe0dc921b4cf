"""The control service's worker process: loads the cell once, waits for one job, runs it, reports over a socket.

`python -m cell.service_worker CELL FD` — FD is this process's end of a socketpair made by the service, used as
a `multiprocessing.connection.Connection` that carries the JSON messages of `cell.worker_messages` (never pickles).
It is a separate process because perception and OMPL planning hold the GIL for seconds (OMPL's solve never
releases it), which would stall the service's zenoh callbacks; it is a plain subprocess rather than a
multiprocessing child so that no caller needs a `__main__` guard. One job per process: a stopped teach or plan is
ended by terminating the process (nothing moves then), and the next job starts clean.
To the service: WorkerReady, WorkerEvent..., WorkerResult. From the service: a JobOrder, then a StopOrder at any
time; end of file (the service died) also stops.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from pathlib import Path

from cell import worker_messages as wm
from cell.errors import CellError, user_errors



class _Reporter:
    """Thread-safe sender of events and the result to the service."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.lock = threading.Lock()

    def send(self, msg) -> None:
        with self.lock:
            try:
                self.conn.send_bytes(wm.encode(msg))
            except OSError:                 # the service is gone (the stop watcher then stops the job)
                pass

    def stage(self, stage: str, message: str) -> None:
        """A stage event."""
        self.send(wm.WorkerEvent(kind="stage", stage=stage, message=message))

    def workflow_event(self, stage: str, message: str, data: dict) -> None:
        """A run_cell event: executor steps (data `step`, 0-based, of `steps`) become progress events, the rest
        stage events."""
        data = dict(data or {})
        if stage in wm.EXECUTOR_STAGES and "steps" in data:
            step, steps = int(data.pop("step")) + 1, int(data.pop("steps"))
            self.send(wm.WorkerEvent(kind="progress", stage=stage, message=message, step=step, steps=steps,
                                     data=_plain(data)))
        else:
            self.send(wm.WorkerEvent(kind="stage", stage=stage, message=message, data=_plain(data)))


class _WarningForwarder(logging.Handler):
    """Forwards WARNING and above log records of the worker as warning events."""

    def __init__(self, reporter: _Reporter) -> None:
        super().__init__(logging.WARNING)
        self.reporter = reporter

    def emit(self, record: logging.LogRecord) -> None:
        self.reporter.send(wm.WorkerEvent(kind="warning", stage=record.name, message=record.getMessage()[:2000]))


def _plain(data: dict) -> dict:
    """JSON-safe copy of an event's data (numpy → lists)."""
    from cell.runlog import to_jsonable

    return to_jsonable(data or {})


def _stop_watcher(conn, executor_box: list, done: threading.Event) -> None:
    """When the service asks to stop (or dies), stop every executor of this job (also one made after the request)."""
    try:
        while not isinstance(_receive(conn), wm.StopOrder):
            pass
    except (EOFError, OSError, CellError):
        pass
    stopped: set[int] = set()
    while not done.is_set():
        for ex in list(executor_box):
            if id(ex) not in stopped:
                stopped.add(id(ex))
                ex.stop()
        done.wait(0.01)


def _receive(conn) -> wm.JobOrder | wm.StopOrder:
    return wm.decode_to_worker(conn.recv_bytes())


def _teach(cell, job: wm.JobOrder, log, reporter: _Reporter) -> wm.WorkerResult:
    from cell.provenance import PROVENANCE_TOPIC, provenance
    from cell.runlog import TEACH_TOPIC
    from cell.vision import open_source, teach

    log.json(PROVENANCE_TOPIC, provenance(cell))
    req = job.request
    reporter.stage("teach", f"teaching X_AB from {req.get('source') or 'the cell file source'}")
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
    return wm.WorkerResult(status="done", stage="teach", message=msg, teach_file=str(res.path),
                           summary=_plain({"X_AB": res.X_AB.tolist(), **res.info}),
                           timings_s={"teach": time.perf_counter() - t})


def _teach_parts(cell, src, req: dict, source, log, t: float) -> wm.WorkerResult:
    """The teach job on a cell of three or more parts: every part's pose relative to the first."""
    from cell.runlog import TEACH_TOPIC
    from cell.teach_parts import teach_parts

    res = teach_parts(cell, src, max_frames=req.get("max_frames", 60), source_name=str(source or "cell file source"))
    poses = {n: X.tolist() for n, X in res.poses.items()}
    log.json(TEACH_TOPIC, {"poses": poses, "info": res.info, "path": str(res.path)})
    msg = f"taught the assembled poses of {len(poses)} parts from {res.n_used} of {res.n_frames} frames"
    log.event("teach", msg, **res.info)
    return wm.WorkerResult(status="done", stage="teach", message=msg, teach_file=str(res.path),
                           summary=_plain({"poses": poses, **res.info}), timings_s={"teach": time.perf_counter() - t})


def _plan_or_run(cell, job: wm.JobOrder, log, reporter: _Reporter, executor_box: list) -> wm.WorkerResult:
    from cell.closed_loop import loop_camera
    from cell.provenance import save_plan
    from cell.robot_link import connect_driver
    from cell.vision import open_source
    from cell.workflow import run_cell

    req, command = job.request, job.command
    dry_run = command == "plan" or req.get("dry_run", False)
    scene = req.get("scene")
    if scene and Path(scene).suffix.lower() == ".mcap":
        log.reference("/recordings/scene", scene)
    source = open_source(cell, scene) if scene else None
    kwargs = dict(runlog=log, scene=source, plan_file=req.get("plan"), dry_run=dry_run,
                  on_event=reporter.workflow_event, executor_box=executor_box, time_factor=job.time_factor,
                  time_limit_s=req.get("time_limit_s"), look=None if dry_run else loop_camera(cell, scene or None))
    if dry_run:
        outcome = run_cell(cell, None, **kwargs)
    else:
        reporter.stage("connect", "connecting to the robot bridge")
        with connect_driver(cell) as driver:
            outcome = run_cell(cell, driver, **kwargs)
    out = _plain(outcome.to_dict())
    if outcome.plan is not None and outcome.plan.solved and req.get("plan") is None:
        plan_file = Path(job.run_log).with_suffix(".plan.json")
        save_plan(outcome.plan, plan_file, cell, req.get("time_limit_s"))
        out["plan_file"] = str(plan_file)
    elif req.get("plan"):
        out["plan_file"] = req["plan"]
    return wm.WorkerResult(**out)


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
    reporter.send(wm.WorkerReady())
    try:
        job = _receive(conn)
    except EOFError:                        # the service closed without giving us work
        return
    if not isinstance(job, wm.JobOrder):
        raise CellError(f"the worker expected a job first, got a {job.type} message")
    executor_box: list = []
    done = threading.Event()
    threading.Thread(target=_stop_watcher, args=(conn, executor_box, done), daemon=True).start()
    try:
        with RunLog(job.run_log, {"cell": str(cell.path), "job_id": job.job_id, "command": job.command,
                                  "request": str(job.request)}) as log:
            log.event("start", f"{job.command} job {job.job_id} from the control service")
            try:
                if job.command == "teach":
                    result = _teach(cell, job, log, reporter)
                else:
                    result = _plan_or_run(cell, job, log, reporter, executor_box)
            except Exception as exc:  # noqa: BLE001 - every failure becomes the job's result, with its type
                result = failure(job.command, exc)
                log.event("abort", result.message, traceback=traceback.format_exc()[-4000:])
    except Exception as exc:  # noqa: BLE001 - the run log itself could not be written
        result = failure(job.command, exc)
    finally:
        done.set()
    reporter.send(result)


def failure(command: str, exc: Exception) -> wm.WorkerResult:
    """A job result for an exception: `failed` for the packages' typed errors (bad input, cannot plan), else
    `error` (a bug)."""
    return wm.WorkerResult(status="failed" if isinstance(exc, user_errors()) else "error", stage=command,
                           message=f"{type(exc).__name__}: {exc}")


if __name__ == "__main__":
    from multiprocessing.connection import Connection

    worker_main(sys.argv[1], Connection(int(sys.argv[2])))
