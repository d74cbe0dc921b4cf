"""The Nextage backend against a recording fake of NextageClient: groups, joint order, units, timing, hand DIO."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from drivers.backends.nextage import GROUPS, NextageBackend
from drivers.base import ExecutionStatus
from drivers.bridge import Bridge, BridgeConfig
from drivers.errors import DriverError
from drivers.limits import CONTROLLER_ORDER


class RecordingNextageClient:
    """Speaks NextageClient's method names and units (hrpsys): patterns in rad, getJointAngles in deg."""

    def __init__(self, q0_rad: np.ndarray) -> None:
        self.calls: list[tuple] = []
        self._q = np.asarray(q0_rad, dtype=float).copy()
        self._patterns: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}
        self._lock = threading.Lock()

    def getJointAngles(self) -> list[float]:
        with self._lock:
            now = time.monotonic()
            for gname, (t0, poses, ends) in self._patterns.items():   # follow the pattern like the sequencer
                k = min(int(np.searchsorted(ends, now - t0)), len(poses) - 1)
                self._q[[CONTROLLER_ORDER.index(j) for j in GROUPS[gname]]] = poses[k]
            return list(np.degrees(self._q))

    def playPatternOfGroup(self, gname, jointangles, tm) -> bool:
        assert gname in GROUPS, gname
        assert all(len(p) == len(GROUPS[gname]) for p in jointangles) and len(tm) == len(jointangles)
        with self._lock:
            self.calls.append(("playPatternOfGroup", gname, np.array(jointangles), np.array(tm), time.monotonic()))
            self._patterns[gname] = (time.monotonic(), np.array(jointangles), np.cumsum(tm))
        return True

    def clearOfGroup(self, gname, tm=0.0) -> None:
        self.calls.append(("clearOfGroup", gname))

    def __getattr__(self, name):
        if name.startswith(("gripper_l_", "gripper_r_")) and name.rsplit("_", 1)[1] in ("open", "close"):
            return lambda: self.calls.append((name,))
        raise AttributeError(name)


@pytest.fixture
def fake(h):
    return RecordingNextageClient(h.INIT_Q)


def test_missing_nextage_ros_bridge_is_a_clear_driver_error(limits):
    if "nextage_ros_bridge" in sys.modules or __import__("importlib").util.find_spec("nextage_ros_bridge"):
        pytest.skip("nextage_ros_bridge is installed here")
    with pytest.raises(DriverError, match="needs nextage_ros_bridge .*--backend mock"):
        NextageBackend(limits).open()


@pytest.mark.slow
def test_trajectory_goes_to_the_moving_groups_in_radians_with_per_pose_durations(limits, fake, h):
    be = NextageBackend(limits, client_factory=lambda: fake)
    be.open()
    try:
        q1 = h.INIT_Q.copy()
        q1[h.NAMES.index("RARM_JOINT2")] += 0.2
        q1[h.NAMES.index("LARM_JOINT5")] -= 0.1
        traj = h.min_jerk(h.INIT_Q, q1, 0.5)
        be.start(traj)
        plays = [c for c in fake.calls if c[0] == "playPatternOfGroup"]
        assert sorted(c[1] for c in plays) == ["larm", "rarm"]                 # torso/head do not move
        rarm = next(c for c in plays if c[1] == "rarm")
        assert rarm[2].shape == (100, 6)                                      # the 100 poses after t = 0
        assert np.allclose(rarm[2], traj.positions[1:, 3:9])                  # radians, RARM_JOINT0..5 in order
        assert np.allclose(rarm[3], 0.005) and rarm[3].sum() == pytest.approx(0.5)
        assert h.wait_until(lambda: be.take_end() is not None, 2.0)
        st = be.state()
        assert np.allclose(st.q, q1, atol=1e-9)                               # degrees read back as radians
    finally:
        be.close()


@pytest.mark.slow
def test_stop_clears_the_group_and_plays_the_ruckig_braking_profile(limits, fake, h):
    be = NextageBackend(limits, client_factory=lambda: fake)
    be.open()
    try:
        j = h.NAMES.index("RARM_JOINT0")
        q1 = h.INIT_Q.copy()
        q1[j] += 0.8
        be.start(h.min_jerk(h.INIT_Q, q1, 2.0))
        time.sleep(0.8)
        duration = be.stop("test")
        assert 0.1 < duration < 1.0
        assert [c[:2] for c in fake.calls[-2:]] == [("clearOfGroup", "rarm"), ("playPatternOfGroup", "rarm")]
        poses, dts = fake.calls[-1][2], fake.calls[-1][3]
        assert dts.sum() == pytest.approx(duration)
        v = np.diff(poses[:, 0]) / dts[1:]
        assert (np.all(v >= -1e-9) and v[-1] < 0.05
                and np.all(np.abs(np.diff(v) / dts[2:]) <= limits.acceleration[j] * 1.01))
        assert h.wait_until(lambda: (e := be.take_end()) is not None and e.kind == "stopped", 2.0)
    finally:
        be.close()


def test_gripper_uses_the_hand_digital_outputs(limits, fake):
    be = NextageBackend(limits, client_factory=lambda: fake, gripper_open_s=0.01, gripper_close_s=0.01)
    be.open()
    try:
        assert be.gripper("left", "close", 1.0) == "closed" and be.gripper("right", "open", 1.0) == "open"
        assert [c for c in fake.calls] == [("gripper_l_close",), ("gripper_r_open",)]
    finally:
        be.close()


def test_wrong_joint_order_is_refused(limits):
    from drivers.limits import RobotLimits
    with pytest.raises(DriverError, match="controller order"):
        NextageBackend(RobotLimits(tuple(reversed(limits.joints))))


@pytest.mark.slow
def test_bridge_with_the_nextage_backend_serves_the_protocol(limits, fake, h):
    port = h.free_port()
    be = NextageBackend(limits, client_factory=lambda: fake, gripper_open_s=0.01, gripper_close_s=0.01)
    with Bridge(BridgeConfig(cell_id="nxo", listen=[f"tcp/127.0.0.1:{port}"]), limits, be):
        from drivers.client import ZenohRobotDriver
        with ZenohRobotDriver("nxo", connect=[f"tcp/127.0.0.1:{port}"]) as drv:
            st = drv.state()
            assert np.allclose(st.positions, h.INIT_Q)
            q1 = st.positions.copy()
            q1[h.NAMES.index("HEAD_JOINT0")] += 0.2
            report = drv.execute(h.min_jerk(st.positions, q1, 0.8), timeout_s=3.0)
            assert report.status is ExecutionStatus.DONE
            assert [c[1] for c in fake.calls if c[0] == "playPatternOfGroup"] == ["head"]
            assert h.wait_until(lambda: np.allclose(drv.state().positions, q1, atol=1e-9), 1.0)


@pytest.mark.slow
def test_stop_also_holds_a_resting_group_whose_motion_comes_later(limits, fake, h):
    be = NextageBackend(limits, client_factory=lambda: fake)
    be.open()
    try:
        ri, li = h.NAMES.index("RARM_JOINT0"), h.NAMES.index("LARM_JOINT0")
        first = h.min_jerk(h.INIT_Q, h.INIT_Q, 0.5)              # right arm moves in 0-0.5 s, left arm in 0.5-1 s
        q_mid = h.INIT_Q.copy()
        q_mid[ri] += 0.2
        q_end = q_mid.copy()
        q_end[li] += 0.2
        a, b = h.min_jerk(h.INIT_Q, q_mid, 0.5), h.min_jerk(q_mid, q_end, 0.5)
        from drivers.base import JointTrajectory
        traj = JointTrajectory(first.joint_names, np.concatenate([a.times_s, b.times_s[1:] + 0.5]),
                               *(np.concatenate([getattr(a, k), getattr(b, k)[1:]])
                                 for k in ("positions", "velocities", "accelerations")))
        t0 = time.monotonic()
        be.start(traj)
        time.sleep(0.2)
        be.stop("test")                                           # the left arm is at rest right now
        cleared = {c[1] for c in fake.calls if c[0] == "clearOfGroup"}
        assert cleared == {"rarm", "larm"}
        assert h.wait_until(lambda: (e := be.take_end()) is not None and e.kind == "stopped", 2.0)
        while time.monotonic() - t0 < 1.1:                        # past the end of the original left-arm motion
            time.sleep(0.02)
            assert be.state().q[li] == pytest.approx(h.INIT_Q[li], abs=1e-9)
        rarm_stop = [c for c in fake.calls if c[:2] == ("playPatternOfGroup", "rarm")][-1][2]
        assert be.state().q[ri] == pytest.approx(rarm_stop[-1, 0], abs=1e-9)     # the right arm braked and rests
        assert be.state().q[ri] != pytest.approx(q_mid[ri], abs=1e-3)
    finally:
        be.close()


@pytest.mark.slow
def test_bridge_that_fails_to_start_releases_the_robot_and_the_port(limits, fake, h):
    from drivers.zenoh_config import loopback_config, open_session
    port = h.free_port()
    cfg = BridgeConfig(cell_id="nxo", listen=[f"tcp/127.0.0.1:{port}"])
    taken = open_session(loopback_config([f"tcp/127.0.0.1:{port}"]))
    try:                                                          # 1) the port is taken: the robot is not kept
        be = NextageBackend(limits, client_factory=lambda: fake)
        with pytest.raises(DriverError, match="could not open zenoh session"):
            with Bridge(cfg, limits, be):
                pass
        assert be._client is None and be._thread is None
    finally:
        taken.close()

    def no_robot():
        raise DriverError("hrpsys not reachable")
    with pytest.raises(DriverError, match="hrpsys not reachable"):  # 2) the robot fails: the session is closed
        with Bridge(cfg, limits, NextageBackend(limits, client_factory=no_robot)):
            pass
    again = open_session(loopback_config([f"tcp/127.0.0.1:{port}"]))    # the listen port is free again
    again.close()


def test_the_hrpsys_groups_cover_the_controller_order_exactly():
    assert tuple(n for g in ("torso", "head", "rarm", "larm") for n in GROUPS[g]) == CONTROLLER_ORDER


def test_gripper_open_and_close_take_their_own_times(limits, fake):
    be = NextageBackend(limits, client_factory=lambda: fake, gripper_open_s=0.02, gripper_close_s=0.4)
    be.open()
    try:
        t0 = time.monotonic()
        be.gripper("right", "close", timeout_s=5.0)
        t1 = time.monotonic()
        be.gripper("right", "open", timeout_s=5.0)
        t2 = time.monotonic()
    finally:
        be.close()
    assert t1 - t0 >= 0.4 and t2 - t1 < 0.3
