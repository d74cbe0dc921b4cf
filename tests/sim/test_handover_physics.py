"""The hand-over in physics, closed loop: the upside-down peg passes from one hand to the other and is assembled;
a peg lost in the hand-over is reported at the hand-over, not only by the final check. The bridge runs as its own
process; the sim-only key (true poses) is the independent judge."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml

from cell.build import Cell
from cell.demo import write_demo_cell
from cell.demo_sim import SIM_LEASE_MS
from cell.robot_link import bridge_process, connect_driver
from cell.sim_cell import SimCamera, observer
from cell.workflow import run_cell
from drivers.messages import FaultMsg, NudgeSpec
from perception.parts import pose_error
from planner.plan import SegmentKind
from tests.conftest import ASSETS


def handover_cell(tmp_path) -> Cell:
    """The bundled hand-over cell, on the CAD X_AB (the final check is against the cell's own pose)."""
    path = write_demo_cell(tmp_path, lease_ms=SIM_LEASE_MS, source=ASSETS / "demo_cell_handover.yaml")
    doc = yaml.safe_load(path.read_text())
    doc["assembly"].pop("teach_file")
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return Cell.load(path)


def run_handover(cell, tmp_path, backend: str, fault_at_give: FaultMsg | None = None, time_factor=None):
    """Closed-loop run of the cell on a bridge process; `fault_at_give` is set as the giver's back-off starts
    (the giver has let go, the taker holds). Returns the outcome and the true final poses."""
    with bridge_process(cell, backend, time_factor=time_factor, log_path=tmp_path / "bridge.log",
                        enable_fault_key=True, parts=backend == "mock") as proc:
        driver = connect_driver(cell, timeout_s=120.0, proc=proc)
        with driver, observer(cell) as obs:
            given = []

            def on_event(stage, message, data):
                if fault_at_give is not None and stage == "execute" and "-give-" in str(data.get("name", "")):
                    given.append(obs.fault(fault_at_give))

            camera = SimCamera(cell, obs)
            out = run_cell(cell, driver, scene=camera.source(4), time_factor=time_factor, look=camera.source,
                           on_event=on_event)
            truth, _ = obs.part_poses()
    assert fault_at_give is None or len(given) == 1, "the plan has no hand-over"
    return out, truth


@pytest.mark.slow
def test_the_hand_over_holds_in_physics(tmp_path):
    """The taker's jaws open to the take's planned width before it comes over (they had the narrower width of its
    last release, and its fingers pushed the peg out of the giver's grasp): the peg ends assembled."""
    cell = handover_cell(tmp_path)
    out, truth = run_handover(cell, tmp_path, "sim")
    assert out.status == "assembled", out.message
    assert any(s.kind is SegmentKind.TAKE for s in out.plan.segments)
    a, b = cell.part_names
    dt, dr = pose_error(cell.relative_pose(), np.linalg.inv(truth[a]) @ truth[b])
    assert dt <= 2e-3 and dr <= 2.0, (dt, dr)


@pytest.mark.slow
def test_a_peg_dropped_in_the_hand_over_is_reported_at_the_hand_over(tmp_path):
    """Friction all but gone once the giver has let go: the peg slides out of the taker's hand and falls; the run
    ends `slipped` at stage `handover` (before: only the final check saw it, as out of tolerance)."""
    cell = handover_cell(tmp_path)
    out, truth = run_handover(cell, tmp_path, "sim", FaultMsg(friction=0.001))
    assert out.status == "slipped" and out.stage == "handover", out.message
    assert out.message.startswith("grasp slipped: after the hand-over to the "), out.message
    assert truth["peg"][2, 3] < cell.config.table.height_m + 0.06          # it really fell: on the table


@pytest.mark.slow
def test_a_peg_moved_in_the_taking_hand_is_reported_at_the_hand_over_on_the_mock(tmp_path):
    """Without physics: the mock's kinematic peg, shifted 3 cm in the taker's hand as the giver backs off."""
    cell = handover_cell(tmp_path)
    shift = FaultMsg(nudge=NudgeSpec(part="peg", xyz_m=(0.0, 0.0, -0.03)))
    out, _ = run_handover(cell, tmp_path, "mock", shift, time_factor=8.0)
    assert out.status == "slipped" and out.stage == "handover", out.message
    assert re.search(r"peg is (29|30)\.\d mm / .* from where the right hand should hold it", out.message), out.message
