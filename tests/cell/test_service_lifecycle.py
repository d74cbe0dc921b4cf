"""The control service releases its zenoh session whatever fails while it connects or closes."""

from __future__ import annotations

import pytest

from cell import service as service_mod
from cell.build import Cell
from cell.demo import free_port, write_demo_cell
from cell.service import CellService
from drivers.zenoh_config import loopback_config, open_session


def _port_is_free(endpoint: str) -> bool:
    """True when a new session can listen on `endpoint` (nobody holds it)."""
    try:
        s = open_session(loopback_config([endpoint]))
    except Exception:  # noqa: BLE001 - DriverError: the port is taken
        return False
    s.close()
    return True


@pytest.fixture()
def cell(tmp_path):
    return Cell.load(write_demo_cell(tmp_path, free_port()))


@pytest.mark.slow
def test_a_failed_worker_spawn_releases_the_session(cell, tmp_path, monkeypatch):
    ep = f"tcp/127.0.0.1:{free_port()}"

    def no_worker(self):
        raise OSError("cannot start the worker process")

    monkeypatch.setattr(CellService, "_spawn", no_worker)
    service = CellService(cell, listen=ep, log_dir=tmp_path / "runs")
    with pytest.raises(OSError, match="cannot start the worker"):
        service.connect()
    assert _port_is_free(ep), "the service still holds its listen port after a failed connect"
    service.close()                               # nothing left to close: a no-op


@pytest.mark.slow
def test_close_releases_the_session_when_ending_a_worker_fails(cell, tmp_path, monkeypatch):
    ep = f"tcp/127.0.0.1:{free_port()}"
    service = CellService(cell, listen=ep, log_dir=tmp_path / "runs").connect()
    real_end = service_mod._end_process
    spare = service._spare

    def failing_end(worker):
        real_end(worker)
        raise OSError("socket already gone")

    monkeypatch.setattr(service_mod, "_end_process", failing_end)
    with pytest.raises(OSError, match="socket already gone"):
        service.close()
    assert spare.process.poll() is not None
    assert _port_is_free(ep), "the service kept its session after a failure while closing"
