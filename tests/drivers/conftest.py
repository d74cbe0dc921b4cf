"""Shared fixtures: free loopback ports, Nextage limits, bridge processes that are always cleaned up, trajectories."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cell.processes import end_process
from drivers.base import JointTrajectory
from drivers.client import ZenohRobotDriver
from drivers.limits import JointBounds, RobotLimits

REPO = Path(__file__).resolve().parents[2]
URDF = REPO / "cell" / "assets" / "nextage_open.urdf"
NAMES = ("CHEST_JOINT0", "HEAD_JOINT0", "HEAD_JOINT1", *(f"RARM_JOINT{i}" for i in range(6)),
         *(f"LARM_JOINT{i}" for i in range(6)))
# goInitial() pose of the NXO (rad), controller order
INIT_Q = np.array([0, 0, 0, -0.010472, 0, -1.745329, 0.26529, 0.164061, 0.055851,
                   0.010472, 0, -1.745329, -0.26529, 0.164061, -0.055851])


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def nextage_limits() -> RobotLimits:
    """Limits from the project URDF, or the NXO numbers written out when the URDF is not there."""
    if URDF.is_file():
        return RobotLimits.from_urdf(URDF, joint_names=NAMES)
    deg = np.radians
    rows = [(-163, 163, 1.92), (-70, 70, 2.62), (-20, 70, 4.36)]
    for side in (1, -1):
        j3 = (-165, 105) if side == 1 else (-105, 165)
        rows += [(-88, 88, 3.0), (-140, 60, 2.32), (-158, 0, 3.75), (*j3, 4.6), (-100, 100, 3.9), (-163, 163, 5.2)]
    return RobotLimits(tuple(JointBounds(n, float(deg(lo)), float(deg(hi)), v) for n, (lo, hi, v) in zip(NAMES, rows)))


def min_jerk(q0: np.ndarray, q1: np.ndarray, duration_s: float, names=NAMES, rate_hz: float = 200.0) -> JointTrajectory:
    """Minimum-jerk rest-to-rest trajectory from q0 to q1 sampled at rate_hz (peak |a| = 5.77 |dq| / T^2)."""
    t = np.linspace(0.0, duration_s, int(round(duration_s * rate_hz)) + 1)
    s = t / duration_s
    d = np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float)
    pos = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
    acc = (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2
    return JointTrajectory(tuple(names), t, q0 + pos[:, None] * d, vel[:, None] * d, acc[:, None] * d)


@pytest.fixture(scope="session")
def limits() -> RobotLimits:
    return nextage_limits()


@pytest.fixture(scope="session")
def limits_file(tmp_path_factory, limits) -> Path:
    p = tmp_path_factory.mktemp("limits") / "nextage_limits.json"
    limits.save(p)
    return p


class BridgeProc:
    """A `python -m drivers.bridge` child process on a free loopback port."""

    def __init__(self, limits_file: Path, cell_id: str, extra: list[str]) -> None:
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.cell_id = cell_id
        cmd = [sys.executable, "-m", "drivers.bridge", "--cell-id", cell_id, "--listen", self.endpoint,
               "--limits", str(limits_file), "--initial", ",".join(str(x) for x in INIT_Q),
               "--log-level", "WARNING", "--parent-pid", str(os.getpid()), *extra]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     env={**os.environ, "PYTHONPATH": str(REPO)})

    def client(self, **kw) -> ZenohRobotDriver:
        return ZenohRobotDriver(self.cell_id, connect=[self.endpoint], **kw)

    def wait_ready(self, timeout_s: float = 10.0) -> None:
        """Until a client sees the bridge's liveliness token (bounded)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"bridge exited with {self.proc.returncode}: {self.proc.stderr.read().decode()}")
            drv = self.client()
            try:
                drv.connect(timeout_s=0.5)
                return
            except Exception:
                time.sleep(0.05)
            finally:
                drv.disconnect()
        raise RuntimeError("bridge did not come up")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)

    def cleanup(self) -> None:
        end_process(self.proc)
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()


@pytest.fixture
def start_bridge(limits_file):
    """Factory: start_bridge(*extra_args) -> a ready BridgeProc; every one is terminated at teardown."""
    procs: list[BridgeProc] = []

    def start(*extra: str, cell_id: str = "t") -> BridgeProc:
        b = BridgeProc(limits_file, cell_id, list(extra))
        procs.append(b)
        b.wait_ready()
        return b

    try:
        yield start
    finally:
        for b in procs:
            b.cleanup()


@pytest.fixture(scope="module")
def shared_bridge(limits_file):
    """One mock bridge (time factor 1) shared by a module's read-mostly tests."""
    b = BridgeProc(limits_file, "shared", ["--enable-fault-key"])
    try:
        b.wait_ready()
        yield b
    finally:
        b.cleanup()


def record(into: list, cap: int = 100000):
    """A zenoh callback appending (monotonic time, decoded JSON payload) to `into`, bounded in size."""
    def cb(sample) -> None:
        if len(into) < cap:
            into.append((time.monotonic(), json.loads(sample.payload.to_bytes())))
    return cb


def wait_until(pred, timeout_s: float, step_s: float = 0.005) -> bool:
    """Poll pred() until true or timeout (bounded)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return bool(pred())


@pytest.fixture(scope="session")
def h():
    """The helpers of this conftest (tests run in importlib mode and cannot import it by name)."""
    return SimpleNamespace(free_port=free_port, min_jerk=min_jerk, record=record, wait_until=wait_until,
                           INIT_Q=INIT_Q, NAMES=NAMES, URDF=URDF, REPO=REPO, nextage_limits=nextage_limits)
