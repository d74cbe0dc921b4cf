"""Catalogue cases that failed or never ran in physics: planned, executed open loop on the sim backend, and judged
by the physics' own X_AB against the CAD X_AB (2 mm / 2 deg)."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from cell.build import Cell
from cell.closed_loop import open_widths
from cell.execute import plan_steps, to_driver_trajectory
from cell.planning import plan_cell, time_and_check
from cell.robot_link import rest_in_controller_order
from cell.sim_cell import sim_world
from drivers.backends.sim.backend import SimBackend
from drivers.limits import CONTROLLER_ORDER, RobotLimits
from drivers.motion import expand
from perception.parts import pose_error
from planner.plan import SegmentKind
from tests.conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
from make_catalogue import write_catalogue  # noqa: E402

STEP_TIMEOUT_S = 120.0


def _execute(cell: Cell) -> tuple[dict[str, np.ndarray], float, float]:
    """Plan the cell, run every step on a fresh sim (jaws at the plan's openings); the parts' final poses, the sim
    time and the wall time it took."""
    plan = plan_cell(cell)
    assert plan.solved, plan.status
    timed, _ = time_and_check(cell, plan)
    steps = plan_steps(timed)
    widths = open_widths(plan, steps, 0, len(steps))
    limits = RobotLimits.from_urdf(cell.config.robot.urdf, joint_names=CONTROLLER_ORDER)
    b = SimBackend(limits, sim_world(cell), initial_q=rest_in_controller_order(cell), time_factor=0.0)
    b.open()
    t0 = time.monotonic()
    try:
        first = {}
        for seg in plan.segments:
            if seg.kind is SegmentKind.APPROACH:
                first.setdefault(seg.arm.value, float(seg.opening_m))
        for arm, width in first.items():
            b.gripper(arm, "open", STEP_TIMEOUT_S, opening_m=width)
        for i, (kind, obj) in enumerate(steps):
            if kind == "trajectory":
                b.start(expand(to_driver_trajectory(obj), limits.names, b.state().q))
                deadline = time.monotonic() + STEP_TIMEOUT_S
                while (end := b.take_end()) is None and time.monotonic() < deadline:
                    time.sleep(0.002)
                assert end is not None and end.kind == "done", (obj.name, end)
            else:
                b.gripper(obj.arm, obj.command.value, STEP_TIMEOUT_S,
                          **({"opening_m": widths[i]} if obj.command.value == "open" and i in widths else {}))
        time.sleep(0.1)
        return b.part_poses(), b.sim_time_s, time.monotonic() - t0
    finally:
        b.close()


@pytest.mark.slow
@pytest.mark.parametrize("case", ["plate_two_pins", "tall_pin_unstable", "shaft_bore_collar", "t_handle_stem"])
def test_catalogue_case_assembles_in_physics(tmp_path, case):
    """Round holes (exact prisms, no CoACD), a 4 g pin (the pads' contact stays on its surface), a bore and collar,
    a T-handle (the pads no longer sink into it and let it pivot): each ends within 2 mm / 2 deg of the CAD X_AB."""
    c = write_catalogue(tmp_path, [case])[0]
    cell = Cell.load(c.cell)
    poses, sim_s, wall_s = _execute(cell)
    a, b = cell.part_names
    dt, dr = pose_error(cell.relative_pose(), np.linalg.inv(poses[a]) @ poses[b])
    assert dt < 0.002 and dr < 2.0, (case, 1000 * dt, dr)
    assert sim_s > 10.0                      # the whole plan ran in physics


@pytest.mark.slow
def test_the_same_plan_gives_the_same_physics_bit_for_bit(tmp_path):
    """Determinism: the sim runs as fast as possible and pauses at rest, so the same commands end in the same part
    poses and sim time however long the executor took between them."""
    c = write_catalogue(tmp_path, ["square_peg"])[0]
    cell = Cell.load(c.cell)
    first, again = _execute(cell), _execute(cell)
    assert first[1] == again[1] and first[1] > 10.0
    assert first[0].keys() == again[0].keys()
    differ = {n: float(np.abs(first[0][n] - again[0][n]).max()) for n in first[0]}
    assert not any(differ.values()), differ
