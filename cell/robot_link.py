"""The cell's link to its robot: start the bridge process, connect the zenoh driver, name the joints.

All zenoh traffic goes through `drivers.zenoh_config` (loopback, multicast scouting and gossip off); a deployment's
own zenoh config files (one for the bridge, one for the clients) are merged onto those defaults.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cell.build import Cell
from cell.errors import CellError
from cell.processes import end_process
from drivers.client import ZenohRobotDriver
from drivers.limits import CONTROLLER_ORDER



def rest_in_controller_order(cell: Cell) -> np.ndarray:
    """The cell's rest pose as the controller orders the joints (what the bridge's --initial takes)."""
    return np.array([cell.q_rest[cell.robot.q_index(n)] for n in CONTROLLER_ORDER])


def sim_world_file(cell: Cell) -> Path:
    """Write the cell's sim world file (into the sim cache folder) and return its path."""
    import hashlib

    from cell.sim_cell import sim_world
    from drivers.backends.sim.decompose import cache_dir

    text = sim_world(cell, friction=cell.config.driver.sim_friction).model_dump_json(indent=1)
    path = cache_dir() / f"world-{cell.config.cell_id}-{hashlib.sha256(text.encode()).hexdigest()[:16]}.json"
    if not path.is_file():          # named by content: the same cell reuses its file, nothing piles up
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return path


def bridge_argv(cell: Cell, backend: str | None = None, time_factor: float | None = None,
                faults: tuple[str, ...] = (), enable_fault_key: bool = False, parts: bool = False,
                listen: str | None = None, zenoh_config: str | None = None) -> list[str]:
    """Arguments of `python -m drivers.bridge` for this cell (sim: writes its world file; as fast as possible
    unless time_factor is given; mock with `parts`: kinematic parts from the same world file; listen/zenoh_config
    override the cell file's)."""
    d = cell.config.driver
    z = d.zenoh
    backend = backend or d.backend
    if time_factor is None:
        time_factor = 0.0 if backend == "sim" else d.time_factor
    argv = ["--cell-id", cell.config.cell_id, "--limits", str(cell.config.robot.urdf),
            "--acceleration", str(d.hard_acceleration_rad_s2), "--backend", backend,
            "--time-factor", str(time_factor), "--gripper-time", str(cell.config.gripper.close_time_s),
            "--gripper-open-time", str(cell.config.gripper.open_time_s),
            "--lease-ms", str(z.lease_ms), "--nextage-robot", d.nextage_robot, "--nextage-url", d.nextage_url,
            "--initial", ",".join(f"{v:.9f}" for v in rest_in_controller_order(cell))]
    argv += ["--listen", listen or z.bridge_endpoint]
    zenoh_config = zenoh_config or z.bridge_config_file
    argv += ["--zenoh-config", str(zenoh_config)] if zenoh_config else []
    src = cell.config.perception.source if cell.config.perception is not None else None
    if backend == "sim" or parts or (src is not None and src.type == "sim"):   # the sim camera needs the parts
        argv += ["--sim-world", str(sim_world_file(cell))]
    for f in faults:
        argv += ["--fault", f]
    if enable_fault_key:
        argv.append("--enable-fault-key")
    return argv


@contextlib.contextmanager
def bridge_process(cell: Cell, backend: str = "mock", time_factor: float | None = None, log_path: Path | None = None,
                   faults: tuple[str, ...] = (), enable_fault_key: bool = False, parts: bool = False):
    """Run the robot bridge as a separate process for the duration of the block; it is always ended after."""
    cmd = [sys.executable, "-m", "drivers.bridge",
           *bridge_argv(cell, backend, time_factor, faults, enable_fault_key, parts),
           "--parent-pid", str(os.getpid())]          # it exits when we die, however we die
    with contextlib.ExitStack() as stack:
        out = stack.enter_context(open(log_path, "w")) if log_path else subprocess.DEVNULL
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            yield proc
        finally:
            end_process(proc)


def make_driver(cell: Cell) -> ZenohRobotDriver:
    """The zenoh robot driver for this cell (not yet connected)."""
    z = cell.config.driver.zenoh
    return ZenohRobotDriver(cell.config.cell_id, connect=[z.bridge_endpoint],
                            zenoh_config_file=str(z.client_config_file) if z.client_config_file else None,
                            lease_ms=z.lease_ms)


def connect_driver(cell: Cell, timeout_s: float = 10.0, proc: subprocess.Popen | None = None) -> ZenohRobotDriver:
    """Connect to the cell's bridge, retrying until it is up (or its process died)."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise CellError(f"the robot bridge process exited with code {proc.returncode} before it was reachable")
        driver = make_driver(cell)
        try:
            driver.connect(timeout_s=min(2.0, max(0.1, deadline - time.monotonic())))
            return driver
        except Exception as exc:  # noqa: BLE001 - DriverError or a zenoh error while the bridge starts
            last = exc
            time.sleep(0.1)
    raise CellError(f"cannot reach the robot bridge of cell {cell.config.cell_id!r} at "
                    f"{cell.config.driver.zenoh.bridge_endpoint}: {last}")
