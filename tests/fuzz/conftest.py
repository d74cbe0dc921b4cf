"""Fixtures of the fuzz suite: the oracles (built once) and a live bridge process for the over-the-wire cases."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))        # mutations.py (shared with benchmarks/fuzz_robot_side.py)

from mutations import REPO, Oracles, new_workdir  # noqa: E402

from cell.processes import end_process  # noqa: E402
from drivers.client import ZenohRobotDriver  # noqa: E402


@pytest.fixture(scope="session")
def oracles() -> Oracles:
    return Oracles(new_workdir())


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    """A mock bridge process on a free loopback port; yields (endpoint, process)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen([sys.executable, "-m", "drivers.bridge", "--cell-id", "fuzz", "--listen", endpoint,
                             "--limits", str(REPO / "cell/assets/nextage_open.urdf"), "--log-level", "ERROR",
                             "--enable-fault-key", "--parent-pid", str(os.getpid())],
                            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + 20
        while True:
            drv = ZenohRobotDriver("fuzz", connect=[endpoint])
            try:
                drv.connect(timeout_s=1.0)
                break
            except Exception:  # noqa: BLE001 - not up yet
                assert proc.poll() is None and time.monotonic() < deadline, "bridge did not come up"
            finally:
                drv.disconnect()
        yield endpoint, proc
    finally:
        end_process(proc)
