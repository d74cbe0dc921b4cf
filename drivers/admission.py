"""Trajectory admission in a child process: parse and check a trajectory message away from the bridge's GIL.

Parsing a few MB of JSON holds the interpreter lock for tens of milliseconds; in the bridge process that would
delay a stop or the state stream. The bridge hands the raw payload and the robot's state to this worker over a
pipe and gets back either the violations or the checked arrays (raw float64), which cost it nothing to read.

Wire between the two (private): a request is an 8-byte big-endian header length, a JSON header, then the payload;
an answer is an 8-byte length, a JSON header, then the arrays' bytes. The worker exits on EOF (its bridge died).
"""

from __future__ import annotations

import json
import logging
import struct
import subprocess
import sys
import threading
from dataclasses import asdict
from typing import BinaryIO

import numpy as np
from pydantic import ValidationError

from drivers import messages as m
from drivers.base import JointTrajectory
from drivers.errors import DriverError
from drivers.limits import RobotLimits
from drivers.validation import Tolerances, trajectory_violations

log = logging.getLogger(__name__)
CHECK_TIMEOUT_S = 10.0          # a check taking longer than this ends the worker (it is restarted)


def _send(f: BinaryIO, header: dict, body: bytes = b"") -> None:
    head = json.dumps(header).encode()
    f.write(struct.pack(">QQ", len(head), len(body)) + head)
    f.write(body)
    f.flush()


def _recv(f: BinaryIO) -> tuple[dict, bytes] | None:
    sizes = f.read(16)
    if len(sizes) < 16:
        return None
    n_head, n_body = struct.unpack(">QQ", sizes)
    head, body = f.read(n_head), f.read(n_body)
    if len(head) < n_head or len(body) < n_body:
        return None
    return json.loads(head), body


def check(payload: bytes, limits: RobotLimits, q: np.ndarray, v: np.ndarray,
          tol: Tolerances) -> tuple[dict, list[m.Violation], bytes]:
    """Parse and check one trajectory payload: (id/client_token/joint_names, violations, arrays if admitted)."""
    try:
        msg = m.TrajectoryMsg.model_validate_json(payload)
    except ValidationError as exc:
        return ({"id": None, "client_token": None, "schema_errors": exc.error_count()},
                m.schema_violations(exc), b"")
    meta = {"id": msg.id, "client_token": msg.client_token, "joint_names": msg.joint_names}
    violations = trajectory_violations(msg, limits, q, v, tol)
    if violations:
        return meta, violations, b""
    arrays = [np.asarray(x, dtype=np.float64) for x in (msg.times, msg.positions, msg.velocities, msg.accelerations)]
    return meta, [], b"".join(a.tobytes() for a in arrays)


def _serve(stdin: BinaryIO, stdout: BinaryIO) -> None:
    setup = _recv(stdin)
    if setup is None:
        return
    limits, tol = RobotLimits.from_dict(setup[0]["limits"]), Tolerances(**setup[0]["tolerances"])
    _send(stdout, {"ready": True})
    while (req := _recv(stdin)) is not None:
        head, payload = req
        meta, violations, body = check(payload, limits, np.array(head["q"]), np.array(head["v"]), tol)
        _send(stdout, {**meta, "violations": [x.model_dump() for x in violations]}, body)


class AdmissionWorker:
    """The bridge's handle on its admission process; one check at a time, restarted if it dies or hangs."""

    def __init__(self, limits: RobotLimits, tol: Tolerances) -> None:
        self.limits, self.tol = limits, tol
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()

    def _start(self) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-m", "drivers.admission"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE)
        _send(proc.stdin, {"limits": self.limits.to_dict(), "tolerances": asdict(self.tol)})
        if _recv(proc.stdout) is None:          # ready once its imports are done
            raise DriverError(f"the trajectory check process did not start (exit code {proc.poll()})")
        return proc

    def open(self) -> None:
        """Start the worker process now (imports take a while) instead of at the first check."""
        with self._lock:
            if self._proc is None:
                self._proc = self._start()

    def close(self) -> None:
        """End the worker process."""
        with self._lock:
            self._end()

    def _end(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        for f in (proc.stdin, proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        try:
            proc.wait(1.0)                     # it exits on EOF of its stdin
        except subprocess.TimeoutExpired:
            proc.kill()
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:  # a loaded machine; the kill is certain, reaping can wait
                log.warning("trajectory check process %d not reaped yet after SIGKILL", proc.pid)

    def check(self, payload: bytes, q: np.ndarray, v: np.ndarray) -> tuple[dict, list[m.Violation],
                                                                            JointTrajectory | None]:
        """(id/client_token, violations, the trajectory when it has none); DriverError if the worker failed."""
        with self._lock:
            if self._proc is None or self._proc.poll() is not None:
                self._proc = self._start()
            proc = self._proc
            answer: list = []
            t = threading.Thread(target=lambda: answer.append(self._ask(proc, payload, q, v)), daemon=True)
            t.start()
            t.join(CHECK_TIMEOUT_S)
            if not answer or answer[0] is None:
                self._end()
                raise DriverError("the trajectory check did not finish (its worker was restarted)")
        head, body = answer[0]
        violations = [m.Violation(**x) for x in head.pop("violations")]
        if violations:
            return head, violations, None
        names = head["joint_names"]
        flat = np.frombuffer(body, dtype=np.float64)
        n = len(flat) // (1 + 3 * len(names))
        t_s, rest = flat[:n], flat[n:].reshape(3, n, len(names))
        return head, [], JointTrajectory(tuple(names), t_s, rest[0], rest[1], rest[2])

    @staticmethod
    def _ask(proc: subprocess.Popen, payload: bytes, q: np.ndarray, v: np.ndarray):
        try:
            _send(proc.stdin, {"q": np.asarray(q).tolist(), "v": np.asarray(v).tolist()}, payload)
            return _recv(proc.stdout)
        except (OSError, ValueError):
            return None


if __name__ == "__main__":
    try:
        _serve(sys.stdin.buffer, sys.stdout.buffer)
    except (BrokenPipeError, ConnectionResetError):   # the bridge ended us (restart or shutdown)
        pass
