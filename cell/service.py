"""The cell's remote-control service: teach, plan, run, stop and status over zenoh (docs/protocol.md §4).

One job at a time. The work runs in a worker process (`cell.service_worker`) so OMPL and perception, which hold
the GIL, never stall this process's zenoh callbacks: every queryable here answers in milliseconds. A spare worker
is started ahead of time (imports and the cell's models take ~3 s), so a command starts at once.

Stop always wins: it is accepted in any state, asks the worker's executor to stop (nothing else starts), and sends
the bridge's safe stop (ruckig) directly as well. A teach or plan that is stopped — nothing moves then — is ended
by terminating its worker after a short grace period.
"""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import threading
import uuid
from dataclasses import dataclass, field
from datetime import datetime
from multiprocessing.connection import Connection
from pathlib import Path

import zenoh

from cell import control as c
from cell import worker_messages as wm
from cell.build import Cell
from cell.processes import end_process
from cell.errors import CellError
from drivers import messages as robot_msgs
from drivers.keys import RobotKeys
from drivers.zenoh_config import open_session, session_config, teardown

log = logging.getLogger(__name__)
JSON = zenoh.Encoding.APPLICATION_JSON


@dataclass
class _Worker:
    """A worker process (`python -m cell.service_worker`) and the service's end of its socket."""

    process: subprocess.Popen
    conn: Connection
    lock: threading.Lock = field(default_factory=threading.Lock)

    def send(self, msg: wm.JobOrder | wm.StopOrder) -> None:
        """Send one message to the worker (lost if it has died: its reader reports that)."""
        with self.lock:
            try:
                self.conn.send_bytes(wm.encode(msg))
            except OSError:
                pass


@dataclass
class _Job:
    """The job in progress."""

    job_id: str
    command: str
    request: dict
    run_log: Path
    worker: _Worker
    since_ns: int = field(default_factory=c.now_ns)
    stage: str = ""
    stopping: bool = False
    stop_reason: str = ""

    def running(self) -> c.RunningJob:
        return c.RunningJob(command=self.command, job_id=self.job_id, since_ns=self.since_ns, stage=self.stage,
                            stopping=self.stopping)


class CellService:
    """Serves cell/<id>/control/* for `cell`; listens on `listen` (default: the cell's service_endpoint)."""

    def __init__(self, cell: Cell, *, listen: str | None = None, bridge: str | None = None,
                 log_dir: str | Path | None = None, time_factor: float | None = None, stop_grace_s: float = 0.5,
                 hard_stop_timeout_s: float = 10.0, data_dirs: tuple[str | Path, ...] = ()) -> None:
        z = cell.config.driver.zenoh
        self.cell = cell
        self.keys = c.ControlKeys(cell.config.cell_id)
        self.robot_keys = RobotKeys(cell.config.cell_id)
        self.listen = listen or z.service_endpoint
        self.bridge = bridge or z.bridge_endpoint
        self.log_dir = Path(log_dir or cell.path.parent / "runs").resolve()
        self.time_factor = time_factor  # None: the bridge's time factor is unknown, so steps wait for its events
        self.stop_grace_s, self.hard_stop_timeout_s = stop_grace_s, hard_stop_timeout_s
        # requests may name files only under these folders (plus the cell file's camera source)
        self.data_dirs = tuple(Path(d).resolve() for d in (cell.path.parent, self.log_dir, *data_dirs))
        self._lock = threading.RLock()
        self._session: zenoh.Session | None = None
        self._entities: list = []
        self._token = None                        # the liveliness token, declared last and withdrawn first
        self._pub = None
        self._seq = 0
        self._job: _Job | None = None
        self._spare: _Worker | None = None
        self._last_result: c.JobResult | None = None
        self._bridge_alive = threading.Event()
        self._closing = False
        self.idle = threading.Event()             # set whenever no job runs (tests wait on it)
        self.idle.set()

    # -- lifecycle ------------------------------------------------------------------------------------------------
    def connect(self) -> "CellService":
        """Open the zenoh session, declare the keys, start a spare worker, then declare the liveliness token.

        If any step fails, everything opened so far is released before the error propagates.
        """
        if self._session is not None:
            return self
        z = self.cell.config.driver.zenoh
        self._closing = False
        conf = session_config([self.listen], [self.bridge], z.lease_ms, z.client_config_file)
        self._session = s = open_session(conf, require_loopback=z.client_config_file is None)
        k = self.keys
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self._pub = s.declare_publisher(k.events)
            self._entities = [
                self._pub,
                s.liveliness().declare_subscriber(self.robot_keys.alive, self._on_bridge_liveliness, history=True),
                s.declare_queryable(k.command("status"), self._on_status),
                s.declare_queryable(k.command("stop"), self._on_stop),
                *(s.declare_queryable(k.command(name), lambda q, n=name: self._on_command(q, n))
                  for name in c.COMMANDS),
            ]
            with self._lock:
                self._spare = self._spawn()
            self._token = s.liveliness().declare_token(k.alive)
        except BaseException:
            self.close()          # __exit__ does not run when __enter__ raises: release what was opened
            raise
        return self

    def close(self, timeout_s: float = 10.0) -> None:
        """Withdraw the token, stop a running job (safe stop), end every worker, close the session."""
        if self._session is None:
            return
        self._closing = True
        try:
            if self._token is not None:           # the token first: clients see the service going
                teardown(None, [self._token])
                self._token = None
            with self._lock:
                job, spare, self._spare = self._job, self._spare, None
            if job is not None:
                self._stop(job, "the control service is shutting down")
                _wait(job.worker.process, timeout_s)
                self.idle.wait(2.0)               # let the reader publish the result
                _end_process(job.worker)
            if spare is not None:
                _end_process(spare)
        finally:
            teardown(self._session, self._entities)
            self._entities, self._session, self._pub = [], None, None

    def __enter__(self) -> "CellService":
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def bridge_alive(self) -> bool:
        return self._bridge_alive.is_set()

    # -- queryables (zenoh threads: answer at once, never block on the work) ------------------------------------
    def _on_status(self, q: zenoh.Query) -> None:
        key = self.keys.command("status")
        try:
            with self._lock:
                job, last = self._job, self._last_result
                reply = c.StatusReply(cell_id=self.keys.cell_id, state="idle" if job is None else "busy",
                                      running=None if job is None else job.running(), last_result=last,
                                      bridge_alive=self.bridge_alive, log_dir=str(self.log_dir), stamp_ns=c.now_ns())
            q.reply(key, c.encode(reply), encoding=JSON)
        except Exception:  # noqa: BLE001 - a status query must not leave a traceback in zenoh's thread
            log.exception("status reply failed")

    def _on_command(self, q: zenoh.Query, command: str) -> None:
        key = self.keys.command(command)
        try:
            payload, why = _command_payload(q, key)
            reply = (self.submit(command, payload) if payload is not None else
                     c.CommandReply(status="rejected", command=command, message=why))
        except Exception as exc:  # noqa: BLE001 - every request gets a reply, never a traceback
            log.exception("%s request failed", command)
            reply = c.CommandReply(status="rejected", command=command, message=f"service error: {exc}"[:500])
        _reply(q, key, reply)

    def _on_stop(self, q: zenoh.Query) -> None:
        key = self.keys.command("stop")
        payload, why = _command_payload(q, key)
        try:
            if payload is None:
                raise CellError(why)
            reason = c.decode(c.StopRequest, payload).reason
        except CellError as exc:
            _reply(q, key, c.StopReply(ok=False, message=f"not a stop request, nothing stopped: {exc}"))
            return
        with self._lock:
            job = self._job
        sent = self._stop(job, reason or "stop requested over zenoh")
        what = f"stopping {job.command} job {job.job_id}" if job is not None else "idle: no job running"
        reply = c.StopReply(ok=True, stopped=None if job is None else job.running(), robot_stop_sent=sent,
                            message=what + ("" if sent else "; robot bridge did not answer the stop"))
        _reply(q, key, reply)

    def _on_bridge_liveliness(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._bridge_alive.set()
        else:
            self._bridge_alive.clear()

    # -- jobs -----------------------------------------------------------------------------------------------------
    def submit(self, command: str, payload: bytes | None) -> c.CommandReply:
        """Start a teach/plan/run job unless one is running (busy) or the request is invalid (rejected)."""
        try:
            request = c.decode(c.REQUESTS[command], payload)
            self._check_sources(request)
        except CellError as exc:
            return c.CommandReply(status="rejected", command=command, message=str(exc))
        with self._lock:
            if self._closing:
                return c.CommandReply(status="rejected", command=command, message="the service is shutting down")
            if self._job is not None:
                j = self._job
                return c.CommandReply(status="busy", command=command, running=j.running(),
                                      message=f"busy: {j.command} job {j.job_id} is running (stage "
                                              f"{j.stage or 'starting'}{', stopping' if j.stopping else ''}); "
                                              f"try again when it has ended, or stop it")
            job_id = uuid.uuid4().hex[:12]
            run_log = self.log_dir / f"{datetime.now():%Y%m%d-%H%M%S}-{command}-{job_id}.mcap"
            worker, self._spare = self._spare or self._spawn(), None
            job = _Job(job_id, command, request.model_dump(exclude={"version"}), run_log, worker)
            self._job = job
            self.idle.clear()
            worker.send(wm.JobOrder(job_id=job_id, command=command, request=job.request, run_log=str(run_log),
                                    time_factor=self.time_factor))
            self._publish(job, "started", command, f"{command} job {job_id} started", data={"request": job.request})
        threading.Thread(target=self._read_worker, args=(job,), name=f"job-{job_id}", daemon=True).start()
        return c.CommandReply(status="accepted", command=command, job_id=job_id, run_log=str(run_log),
                              message=f"{command} job {job_id} started; follow {self.keys.events}")

    def _check_sources(self, request: c._Msg) -> None:
        """Refuse a request naming a source or file the cell does not allow (before looking at the file system)."""
        cam = self.cell.config.perception.source if self.cell.config.perception else None
        cell_sources = {str(x) for x in (cam.path, cam.device) if x is not None} if cam else set()
        for name in ("scene", "source", "plan"):
            value = getattr(request, name, None)
            if value is None or (name != "plan" and (value in ("synthetic", "sim") or value in cell_sources)):
                continue
            path = Path(value)
            allowed = path.is_absolute() and "://" not in value and any(
                path.resolve().is_relative_to(d) for d in self.data_dirs)
            if not allowed:
                raise CellError(f"{name} {value[:200]!r} is not allowed: a request may name the cell file's camera "
                                f"source, 'synthetic', 'sim', or an absolute path under "
                                f"{', '.join(str(d) for d in self.data_dirs)}")
            if (name == "plan" or value.lower().endswith(".mcap")) and not path.is_file():
                raise CellError(f"{name} file {value} does not exist on the service's machine; give a path there")

    def _spawn(self) -> _Worker:
        parent, child = socket.socketpair()
        try:
            proc = subprocess.Popen([sys.executable, "-m", "cell.service_worker", str(self.cell.path),
                                     str(child.fileno())], pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"})
        finally:
            child.close()                         # the worker holds its end; EOF here means it is gone
        return _Worker(proc, Connection(parent.detach()))

    def _read_worker(self, job: _Job) -> None:
        """Relay the worker's events until its result (or its death), then finish the job."""
        result = None
        while result is None:
            try:
                msg = wm.decode_from_worker(job.worker.conn.recv_bytes())
            except (EOFError, OSError):
                break
            except CellError as exc:              # not a worker message: a bug in the worker; end the job
                log.error("%s job %s: %s", job.command, job.job_id, exc)
                result = wm.WorkerResult(status="error", stage=job.stage or job.command, message=str(exc)[:500])
                break
            if isinstance(msg, wm.WorkerEvent):
                if msg.kind in ("stage", "progress") and msg.stage:
                    job.stage = msg.stage
                self._publish(job, msg.kind, msg.stage, msg.message, step=msg.step, steps=msg.steps, data=msg.data)
            elif isinstance(msg, wm.WorkerResult):
                result = msg
        _wait(job.worker.process, 5.0)
        if result is None:
            code = job.worker.process.returncode
            stage = job.stage or job.command
            result = (wm.WorkerResult(status="stopped", stage=stage,
                                      message=f"stopped during {stage}: {job.stop_reason}") if job.stopping else
                      wm.WorkerResult(status="error", stage=stage, message=f"the worker process ended (exit code "
                                                                           f"{code}) before reporting a result"))
        self._finish(job, result)

    def _finish(self, job: _Job, result: wm.WorkerResult) -> None:
        _end_process(job.worker)
        res = c.JobResult(job_id=job.job_id, command=job.command, run_log=str(job.run_log), started_ns=job.since_ns,
                          finished_ns=c.now_ns(), **result.model_dump(exclude={"type"}))
        if job.stopping and res.status == "stopped" and job.stop_reason not in res.message:
            res.message += f" (stop: {job.stop_reason})"
        with self._lock:
            self._last_result = res
            self._publish(job, "result", res.stage, f"{job.command} {res.status}: {res.message}", result=res)
            self._job = None
            if self._spare is None and not self._closing:
                self._spare = self._spawn()
        self.idle.set()

    def _publish(self, job: _Job, kind: str, stage: str, message: str, **fields) -> None:
        with self._lock:
            self._seq += 1
            ev = c.ControlEvent(seq=self._seq, job_id=job.job_id, command=job.command, kind=kind, stage=stage or "",
                                message=message, stamp_ns=c.now_ns(), **fields)
            if self._pub is not None:
                self._pub.put(c.encode(ev), encoding=JSON)

    # -- stop -----------------------------------------------------------------------------------------------------
    def _stop(self, job: _Job | None, reason: str) -> bool:
        """Stop `job` (if any) and send the robot's safe stop; True if the bridge acknowledged it."""
        if job is not None:
            job.stopping, job.stop_reason = True, reason
        sent = self._robot_stop(reason)           # first: the shortest way to the robot, and it names the reason
        if job is not None:
            job.worker.send(wm.StopOrder(reason=reason))  # the worker's executor stops and starts nothing more
            threading.Thread(target=self._end_unless_moving, args=(job,), daemon=True).start()
        return sent

    def _robot_stop(self, reason: str) -> bool:
        """The bridge's safe stop (ruckig), sent directly so it also works when the worker is stuck."""
        if self._session is None:
            return False
        try:
            replies = list(self._session.get(self.robot_keys.stop, payload=robot_msgs.encode(
                robot_msgs.StopMsg(reason=reason)), encoding=JSON, timeout=0.5, priority=zenoh.Priority.REAL_TIME,
                express=True))
        except Exception as exc:  # noqa: BLE001 - a zenoh error must not keep the stop reply from going out
            log.warning("robot stop: %s", exc)
            return False
        return any(r.ok is not None for r in replies)

    def _end_unless_moving(self, job: _Job) -> None:
        """After the grace period end a worker that is not executing; a moving one gets the hard timeout."""
        p = job.worker.process
        if not _wait(p, self.stop_grace_s) and job.stage in wm.EXECUTOR_STAGES:   # moving: never cut it short
            _wait(p, self.hard_stop_timeout_s)
        if p.poll() is None:
            log.warning("ending worker of %s job %s (stage %s) after stop", job.command, job.job_id, job.stage)
            p.terminate()
            self._robot_stop(f"{job.stop_reason} (worker ended)")  # in case it had just started a motion


MAX_REQUEST_BYTES = 64 * 1024          # a control request is a few hundred bytes


def _command_payload(q: zenoh.Query, key: str) -> tuple[bytes | None, str]:
    """The payload of a command query, or None with the reason it must not act (wrong key, none, too big)."""
    if str(q.key_expr) != key:
        return None, f"commands act only on a query for exactly {key} (this one was for {q.key_expr})"
    if q.payload is None or len(q.payload) == 0:
        return None, f"{key} needs a JSON request payload, at least {{\"version\": 1}} (see docs/protocol.md §4)"
    if len(q.payload) > MAX_REQUEST_BYTES:
        return None, f"request of {len(q.payload)} bytes is over the limit of {MAX_REQUEST_BYTES} bytes"
    return q.payload.to_bytes(), ""


def _reply(q: zenoh.Query, key: str, msg) -> None:
    try:
        q.reply(key, c.encode(msg), encoding=JSON)
    except Exception as exc:  # noqa: BLE001 - the session may be closing
        log.warning("reply on %s not sent: %s", key, exc)


def _wait(p: subprocess.Popen, timeout_s: float) -> bool:
    """Wait up to timeout_s for p to exit; True if it has."""
    try:
        p.wait(timeout_s)
        return True
    except subprocess.TimeoutExpired:
        return False


def _end_process(w: _Worker) -> None:
    """Terminate a worker process if still running and release its socket."""
    end_process(w.process)
    try:
        w.conn.close()
    except OSError:
        pass
