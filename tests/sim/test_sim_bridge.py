"""The sim backend behind the real protocol: a bridge process over zenoh on loopback, the same validation as the
mock, the sim-only keys (true part poses, contact events) and the physical fault switches."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh

from cell.build import Cell
from cell.demo import write_demo_cell
from cell.robot_link import bridge_process, connect_driver, rest_in_controller_order
from cell.sim_cell import observer
from drivers import messages as m
from drivers.base import JointTrajectory
from drivers.errors import DriverError, TrajectoryRejected
from drivers.keys import RobotKeys
from drivers.limits import CONTROLLER_ORDER
from drivers.messages import FaultMsg, NudgeSpec
from drivers.zenoh_config import loopback_config

pytestmark = pytest.mark.slow      # every test here drives a physics bridge process


def min_jerk(q0, q1, duration_s, rate_hz=200.0) -> JointTrajectory:
    t = np.linspace(0.0, duration_s, int(round(duration_s * rate_hz)) + 1)
    s = t / duration_s
    d = q1 - q0
    pos, vel = 10 * s**3 - 15 * s**4 + 6 * s**5, (30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s
    acc = (60 * s - 180 * s**2 + 120 * s**3) / duration_s**2
    return JointTrajectory(CONTROLLER_ORDER, t, q0 + pos[:, None] * d, vel[:, None] * d, acc[:, None] * d)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim-bridge")
    cell = Cell.load(write_demo_cell(out, lease_ms=3000))
    with bridge_process(cell, "sim", log_path=out / "bridge.log", enable_fault_key=True) as proc:
        driver = connect_driver(cell, timeout_s=60.0, proc=proc)
        with driver, observer(cell) as obs:
            yield cell, driver, obs


@pytest.mark.slow
def test_true_part_poses_on_the_sim_key(sim):
    cell, _, obs = sim
    poses, t_sim = obs.part_poses()
    assert set(poses) == set(cell.part_names) and t_sim > 0
    for name, X0 in cell.initial_poses().items():
        assert np.linalg.norm(poses[name][:3, 3] - X0[:3, 3]) < 1e-3, name


def test_trajectory_runs_in_physics_and_limits_are_enforced(sim):
    cell, driver, _ = sim
    q0 = driver.state().position_of(list(CONTROLLER_ORDER))
    assert np.abs(q0 - rest_in_controller_order(cell)).max() < 0.01
    q1 = q0.copy()
    q1[CONTROLLER_ORDER.index("RARM_JOINT0")] += 0.2
    result = driver.execute(min_jerk(q0, q1, 1.0), timeout_s=30.0)
    assert result.status.value == "done", result.message
    q = driver.state().position_of(list(CONTROLLER_ORDER))
    assert np.abs(q - q1).max() < 0.005          # the servo settled on the last sample
    fast = q.copy()
    fast[CONTROLLER_ORDER.index("RARM_JOINT0")] += 2.0
    with pytest.raises(TrajectoryRejected, match="velocity"):
        driver.execute(min_jerk(q, fast, 0.2), timeout_s=10.0)
    result = driver.execute(min_jerk(q, q0, 1.0), timeout_s=30.0)
    assert result.status.value == "done"


def test_gripper_opening_and_validation(sim):
    _, driver, _ = sim
    assert driver.gripper("left", "open", timeout_s=20.0, opening_m=0.05) == "open"
    assert driver.gripper("left", "close", timeout_s=20.0) == "closed"
    with pytest.raises(DriverError, match=r"opening_m 0.2 is outside"):
        driver.gripper("left", "open", timeout_s=20.0, opening_m=0.2)
    assert driver.gripper("left", "open", timeout_s=20.0) == "open"


def test_nudge_fault_moves_a_part_when_the_next_trajectory_starts(sim):
    cell, driver, obs = sim
    before, _ = obs.part_poses()
    reply = obs.fault(FaultMsg(nudge=NudgeSpec(part="peg", xyz_m=(0.02, 0.0, 0.0))))
    assert reply.ok and reply.active["nudge"]["part"] == "peg"
    time.sleep(0.3)
    assert np.allclose(obs.part_poses()[0]["peg"][:3, 3], before["peg"][:3, 3], atol=1e-3)   # not yet
    q0 = driver.state().position_of(list(CONTROLLER_ORDER))
    q1 = q0.copy()
    q1[CONTROLLER_ORDER.index("HEAD_JOINT0")] += 0.05
    assert driver.execute(min_jerk(q0, q1, 0.5), timeout_s=30.0).status.value == "done"
    after, _ = obs.part_poses()
    assert np.linalg.norm(after["peg"][:3, 3] - before["peg"][:3, 3] - [0.02, 0, 0]) < 2e-3
    assert np.allclose(after["block"][:3, 3], before["block"][:3, 3], atol=1e-3)
    bad = obs.fault(FaultMsg(topple="bolt"))
    assert not bad.ok and "topple part 'bolt' is unknown" in bad.message


@pytest.mark.slow
def test_gripper_gating_and_strict_opening_are_the_same_as_the_mock(sim):
    """The sim goes through the bridge's one rule set: gating by owner and while_moving, strict typed fields."""
    cell, driver, _ = sim
    q0 = driver.state().position_of(list(CONTROLLER_ORDER))
    q1 = q0.copy()
    q1[CONTROLLER_ORDER.index("HEAD_JOINT0")] += 0.1
    handle = driver.execute_async(min_jerk(q0, q1, 1.5))
    with pytest.raises(DriverError, match="while_moving"):
        driver.gripper("right", "close", timeout_s=20.0)
    assert handle.wait(30.0).status.value == "done"
    keys = RobotKeys(cell.config.cell_id)
    with zenoh.open(loopback_config([], [cell.config.driver.zenoh.bridge_endpoint])) as s:
        for bad, why in (({"opening_m": "0.03"}, "opening_m"), ({"opening_m": 0.0}, "opening_m"),
                         ({"opening_m": True}, "opening_m")):
            doc = {"version": 1, "arm": "left", "command": "open", **bad}
            replies = list(s.get(keys.gripper, payload=json.dumps(doc).encode(), timeout=10.0))
            reply = m.decode(m.GripperReply, replies[0].ok.payload.to_bytes())
            assert not reply.ok and why in reply.message, (bad, reply.message)
    assert driver.gripper("left", "open", timeout_s=20.0, opening_m=0.04) == "open"


@pytest.mark.parametrize("nudge", [{"part": "peg", "xyz_m": ["0.02", 0, 0]}, {"part": "peg", "xyz_m": [5.0, 0, 0]},
                                   {"part": "peg", "xyz_m": [0.02, 0, 0], "at_trajectory": "1"},
                                   {"part": "", "xyz_m": [0.02, 0, 0]}])
def test_sim_fault_fields_are_strict_and_bounded(nudge):
    with pytest.raises(DriverError, match="nudge"):
        m.decode(m.FaultMsg, json.dumps({"version": 1, "nudge": nudge}).encode())


def test_state_feed_keeps_its_rate_when_physics_steps_are_slow(sim):
    """Every physics step made to take 60 ms of wall time (fault slow_step_s; ten of them are 0.6 s, more than
    the executor's 0.5 s state age limit): while a trajectory runs, robot/state still arrives at its rate and the
    driver's state is never too old; the physics really is that slow, and the sim's real-time factor says so."""
    cell, driver, obs = sim
    keys = RobotKeys(cell.config.cell_id)
    session = zenoh.open(loopback_config([], [cell.config.driver.zenoh.bridge_endpoint]))
    received: list[float] = []
    sub = session.declare_subscriber(keys.state, lambda sample: received.append(time.monotonic()))
    q0 = driver.state().position_of(list(CONTROLLER_ORDER))
    q1 = q0.copy()
    q1[CONTROLLER_ORDER.index("RARM_JOINT0")] += 0.1
    try:
        obs.fault(FaultMsg(slow_step_s=0.06))
        before = obs.parts_msg()
        handle = driver.execute_async(min_jerk(q0, q1, 0.5))     # 250 steps: 15 s of wall time at 60 ms a step
        t0, t_end = time.monotonic(), time.monotonic() + 3.0
        polls = 0
        while time.monotonic() < t_end:          # raises DriverError "joint state is ... s old" beyond 0.5 s
            driver.state()
            polls += 1
            time.sleep(0.02)
        after = obs.parts_msg()
        moved = np.abs(driver.state().position_of(list(CONTROLLER_ORDER)) - q0).max()
    finally:
        obs.fault(FaultMsg(slow_step_s=0.0))
        sub.undeclare()
        session.close()
    handle.stop()
    assert handle.wait(30.0).status.value in ("stopped", "done")
    window = [t for t in received if t0 <= t <= t_end]
    gaps = np.diff(window)
    assert polls > 50 and len(window) > 100 and gaps.max() < 0.25, (polls, len(window), gaps.max())
    # the physics did step, at about 2 ms of sim time per 60 ms of wall time
    rtf = (after.busy_sim_s - before.busy_sim_s) / (after.busy_wall_s - before.busy_wall_s)
    sim_rate = (after.sim_time_s - before.sim_time_s) / (after.stamp_ns - before.stamp_ns) * 1e9
    assert 0.01 < rtf < 0.05 and 0.01 < sim_rate < 0.05, (rtf, sim_rate)
    assert moved > 1e-3
    back = driver.execute(min_jerk(driver.state().position_of(list(CONTROLLER_ORDER)), q0, 1.0), timeout_s=30.0)
    assert back.status.value == "done", back.message
