"""`cell run` uses the closed loop when the cell file turns it on (assembly.closed_loop, perception.source sim): the
bridge runs as its own process (`cell bridge`), the run log shows each look and re-plan; on the mock (kinematic
parts) and in physics. The bridge's sim-only key is the independent judge of where the parts ended."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from cell.build import Cell
from cell.closed_loop import loop_camera
from perception.parts import pose_error
from cell.demo import write_demo_cell
from cell.demo_sim import SIM_LEASE_MS
from cell.errors import CellError
from cell.robot_link import bridge_process, connect_driver
from cell.sim_cell import observer
from tests.conftest import REPO
from tests.sim.test_sim_demo import _closed_loop_records


def _closed_loop_cell(tmp_path, on: bool = True, source: dict | None = None) -> Cell:
    path = write_demo_cell(tmp_path, lease_ms=SIM_LEASE_MS)
    doc = yaml.safe_load(path.read_text())
    doc["assembly"]["closed_loop"] = on
    doc["assembly"].pop("teach_file")                 # the CAD X_AB: the check is against the cell's own pose
    doc["perception"]["source"] = source or {"type": "sim"}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return Cell.load(path)


def test_closed_loop_needs_a_source_that_sees_the_cell_now(tmp_path):
    cell = _closed_loop_cell(tmp_path, source={"type": "mcap", "path": str(tmp_path / "x.mcap")})
    with pytest.raises(CellError, match="assembly.closed_loop is on but the source .* does not see the cell now"):
        loop_camera(cell)
    assert loop_camera(cell, "sim") is not None and loop_camera(cell, "0") is not None
    assert loop_camera(_closed_loop_cell(tmp_path, on=False)) is None


def _cell_run(cell, tmp_path, backend: str, faults: tuple[str, ...], time_factor: float | None):
    with bridge_process(cell, backend, time_factor=time_factor, log_path=tmp_path / "bridge.log",
                        faults=faults) as proc:
        connect_driver(cell, timeout_s=60.0, proc=proc).disconnect()     # up (the sim builds its model first)
        argv = [sys.executable, "-m", "cell.cli", "run", str(cell.path), "--json", "--log", str(tmp_path / "run.mcap")]
        argv += ["--time-factor", str(time_factor)] if time_factor else []
        run = subprocess.run(argv, capture_output=True, text=True, timeout=600, cwd=REPO)
        with observer(cell) as obs:
            truth, _ = obs.part_poses()
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout)
    a, b = cell.part_names
    return out, pose_error(cell.relative_pose(), np.linalg.inv(truth[a]) @ truth[b])


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mock", "sim"])
def test_cell_run_replans_a_nudged_part_closed_loop(tmp_path, backend):
    cell = _closed_loop_cell(tmp_path)
    out, (dt, dr) = _cell_run(cell, tmp_path, backend, ("nudge=block@0,-0.02@0",), 2.0 if backend == "mock" else None)
    assert out["status"] == "assembled", out["message"]
    loop = out["summary"]["closed_loop"]
    assert len(loop["replans"]) >= 1 and loop["replans"][0]["reason"].startswith("block is 20.")
    records = _closed_loop_records(tmp_path / "run.mcap")
    picks = [r for r in records if r.get("checkpoint") == "pick"]
    assert picks[0]["replan"] and picks[0]["parts"]["block"]["error_mm"] > 15, picks[0]   # the look that saw it
    replans = [r["replan"] for r in records if isinstance(r.get("replan"), dict)]
    assert replans[0]["reason"].startswith("block is 20.") and replans[0]["status"] == "solved"   # re-plan and why
    assert records[-1]["checkpoint"] == "assembled"
    assert dt < 2e-3 and dr < 2.0                  # where the bridge has the parts: assembled
