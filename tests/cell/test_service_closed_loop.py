"""The control service runs closed loop when the cell says so: a plain zenoh client (docs/protocol.md §4) asks for
a run; the bridge process (the mock with kinematic parts, or the physics) has the block nudged 2 cm before its
pick, and the sim camera renders the parts where the bridge has them. The job's events, its result and its run log
show the look that saw it, the re-plan and its reason, and the outcome. The bridge's sim-only key is the
independent judge of where the parts ended."""

from __future__ import annotations

import time

import numpy as np
import pytest

from cell.demo import free_port
from cell.robot_link import bridge_process
from cell.service import CellService
from cell.sim_cell import observer
from perception.parts import pose_error
from tests.cell.test_service import PlainClient
from tests.sim.test_run_closed_loop import _closed_loop_cell
from tests.sim.test_sim_demo import _closed_loop_records

TIME_FACTOR = 8.0


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mock", "sim"])
def test_the_service_runs_closed_loop_and_replans_a_nudged_part(tmp_path, backend):
    cell = _closed_loop_cell(tmp_path)
    service_ep = f"tcp/127.0.0.1:{free_port()}"
    factor = TIME_FACTOR if backend == "mock" else None       # the sim: as fast as possible, the executor waits
    with bridge_process(cell, backend, time_factor=factor, log_path=tmp_path / "bridge.log", parts=True,
                        faults=("nudge=block@0,-0.02@0",)) as proc, \
            CellService(cell, listen=service_ep, log_dir=tmp_path / "runs", time_factor=factor) as service:
        pc = PlainClient(service_ep, cell.config.driver.zenoh.bridge_endpoint)
        try:
            deadline = time.monotonic() + 60.0
            while not service.bridge_alive and time.monotonic() < deadline and proc.poll() is None:
                time.sleep(0.05)
            run = pc.ask("run", {"version": 1})
            assert run["status"] == "accepted", run
            result = pc.result(run["job_id"], timeout_s=300.0)
            events = pc.job_events(run["job_id"])
        finally:
            pc.close()
        with observer(cell) as obs:
            truth, _ = obs.part_poses()
    assert result["status"] == "assembled", result["message"]
    loop = result["summary"]["closed_loop"]
    assert len(loop["replans"]) == 1 and loop["replans"][0]["reason"].startswith("block is 20.")
    assert loop["assembled_error_mm"] < 2.0 and loop["assembled_error_deg"] < 2.0
    # what a remote client sees: the look, the re-plan and why, the outcome
    messages = [(e.get("stage"), e.get("message", "")) for e in events]
    assert any(s == "perceive" and m.startswith("before picking block: block 2") for s, m in messages), messages
    assert any(s == "plan" and m.startswith("re-planning: block is 20.") for s, m in messages), messages
    # the run log: the look that saw it, the re-plan with its reason and status, the final check
    records = _closed_loop_records(result["run_log"])
    picks = [r for r in records if r.get("checkpoint") == "pick"]
    assert picks[0]["replan"] and picks[0]["parts"]["block"]["error_mm"] > 15, picks[0]
    replans = [r["replan"] for r in records if isinstance(r.get("replan"), dict)]
    assert len(replans) == 1 and replans[0]["reason"].startswith("block is 20.") and replans[0]["status"] == "solved"
    assert records[-1]["checkpoint"] == "assembled" and records[-1]["status"] == "assembled"
    a, b = cell.part_names
    dt, dr = pose_error(cell.relative_pose(), np.linalg.inv(truth[a]) @ truth[b])
    assert dt < 2e-3 and dr < 2.0                 # where the bridge has the parts: assembled
