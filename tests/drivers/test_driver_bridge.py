"""The bridge as a separate process over real zenoh on loopback: execution, rejections, stop, peers dying, faults."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from drivers.base import ExecutionStatus
from drivers.errors import ConnectionLost, DriverError, NoReply, TrajectoryRejected
from drivers.messages import trajectory_to_msg


def _plan(drv, h, joint: str, delta: float, duration_s: float):
    st = drv.state()
    q1 = st.positions.copy()
    q1[h.NAMES.index(joint)] += delta
    return h.min_jerk(st.positions, q1, duration_s)


def _states_of(drv, h, into: list):
    return drv._session.declare_subscriber(drv.keys.state, h.record(into))


@pytest.mark.slow
def test_executed_trajectory_is_followed_by_the_published_states(start_bridge, h):
    b = start_bridge()
    with b.client() as drv:
        traj = _plan(drv, h, "RARM_JOINT0", 0.4, 1.0)
        j = h.NAMES.index("RARM_JOINT0")
        seen: list = []
        sub = _states_of(drv, h, seen)
        t0 = time.monotonic()
        report = drv.execute(traj, timeout_s=5.0)
        sub.undeclare()
        assert report.status is ExecutionStatus.DONE, report.message
        assert report.elapsed_s == pytest.approx(1.0, abs=0.15)          # real time at time factor 1
        assert drv.state().positions[j] == pytest.approx(traj.positions[-1, j], abs=1e-9)
        moving = [(t, s) for t, s in seen if s["executing"] == report.trajectory_id]
        assert len(moving) >= 100 * 0.9 * traj.duration_s                # >= 100 Hz while moving
        # each published position lies on the commanded profile at (roughly) the time it was published
        taus = np.array([np.interp(s["positions"][j], traj.positions[:, j], traj.times_s) for _, s in moving[5:-5]])
        arrival = np.array([t - t0 for t, _ in moving[5:-5]])
        lateness = arrival - taus                         # transport + scheduling delay, about constant
        assert 0 <= np.median(lateness) < 0.1
        assert np.percentile(np.abs(lateness - np.median(lateness)), 95) < 0.03   # real time, not faster/slower
        for tau, (_, s) in zip(taus, moving[5:-5]):
            k = int(round(tau * 200))
            assert s["velocities"][j] == pytest.approx(traj.velocities[k, j], abs=0.05)
        others = [i for i in range(15) if i != j]
        assert np.allclose([s["positions"] for _, s in moving][-1], traj.positions[-1], atol=2e-3)
        assert all(np.allclose(np.array(s["positions"])[others], traj.positions[0, others]) for _, s in moving)


@pytest.mark.slow
@pytest.mark.parametrize("breakage,kind", [
    ("unknown_joint", "unknown_joint"), ("position", "position_high"), ("velocity", "velocity"),
    ("acceleration", "acceleration"), ("nan", "not_finite"), ("times", "time_not_increasing"),
    ("start", "start_mismatch"), ("malformed", "schema"),
])
def test_each_kind_of_invalid_trajectory_is_rejected_over_the_wire(shared_bridge, h, breakage, kind):
    with shared_bridge.client() as drv:
        st = drv.state()
        q1 = st.positions.copy()
        i2 = h.NAMES.index("RARM_JOINT2")
        if breakage == "position":
            q1[i2] = 0.3
        elif breakage in ("velocity", "acceleration"):
            q1[0] += 1.0 if breakage == "velocity" else 0.3
        traj = h.min_jerk(st.positions, q1, 0.35 if breakage in ("velocity", "acceleration") else 3.0)
        d = trajectory_to_msg(traj, "bad-" + breakage, drv.client_token).model_dump()
        if breakage == "unknown_joint":
            d["joint_names"][4] = "RARM_JOINT7"
        elif breakage == "nan":
            d["positions"][3][2] = float("nan")
        elif breakage == "times":
            d["times"][5] = d["times"][4]
        elif breakage == "start":
            d["positions"] = [[p + 0.1 if c == 7 else p for c, p in enumerate(row)] for row in d["positions"]]
        elif breakage == "malformed":
            del d["velocities"]
        replies = list(drv._session.get(drv.keys.trajectory, payload=json.dumps(d).encode(), timeout=3.0))
        reply = json.loads(replies[0].ok.payload.to_bytes())
        assert reply["status"] == "rejected"
        assert kind in {v["kind"] for v in reply["violations"]}, reply
        assert drv.state().executing is None                               # nothing started moving


@pytest.mark.slow
def test_second_trajectory_while_busy_is_refused_and_stop_brakes_within_ruckig_limits(start_bridge, h, limits):
    b = start_bridge()
    with b.client() as drv:
        j = h.NAMES.index("LARM_JOINT0")
        traj = _plan(drv, h, "LARM_JOINT0", -0.9, 2.0)                   # peak 0.84 rad/s at t = 1 s
        seen: list = []
        sub = _states_of(drv, h, seen)
        handle = drv.execute_async(traj)
        with pytest.raises(TrajectoryRejected) as busy:
            drv.execute_async(_plan(drv, h, "RARM_JOINT0", 0.1, 1.0))
        assert [v.kind for v in busy.value.violations] == ["busy"]
        time.sleep(0.9)
        t_stop = time.monotonic()
        drv.stop()
        report = handle.wait(3.0)
        sub.undeclare()
        assert report.status is ExecutionStatus.STOPPED
        after = [(t, s) for t, s in seen if t >= t_stop]
        v = np.array([s["velocities"][j] for _, s in after])
        ts = np.array([s["stamp_ns"] for _, s in after]) * 1e-9
        assert abs(v[0]) > 0.5                                             # it was moving fast when stopped
        assert abs(v[-1]) < 1e-9                                           # and it is at rest now
        stop_end = ts[np.flatnonzero(np.abs(v) < 1e-9)[0]] - ts[0]
        assert stop_end < abs(v[0]) / limits.acceleration[j] + 0.3         # v/a_max plus the jerk ramp
        # deceleration over >= 80 ms windows (the stamps are publish times: a loaded machine adds jitter) stays
        # within the limit
        k = np.searchsorted(ts, ts + 0.08)
        ok = k < len(ts)
        decel = np.abs(v[k[ok]] - v[ok]) / (ts[k[ok]] - ts[ok])
        assert decel.max() <= limits.acceleration[j] * 1.15
        assert decel.max() >= limits.acceleration[j] * 0.7                # and it braked hard, not gently
        q_end = drv.state().positions[j]
        assert traj.positions[-1, j] < q_end < traj.positions[0, j]         # stopped short of the goal


@pytest.mark.slow
def test_bridge_stops_by_itself_when_the_commanding_client_is_killed(start_bridge, h, tmp_path):
    b = start_bridge()
    with b.client() as watcher:
        traj = _plan(watcher, h, "RARM_JOINT1", -0.6, 2.0)
        path = tmp_path / "traj.json"
        path.write_text(trajectory_to_msg(traj, "x").model_dump_json())
        events: list = []
        ev_sub = watcher._session.declare_subscriber(watcher.keys.events, h.record(events))
        child = subprocess.Popen([sys.executable, str(h.REPO / "tests/drivers/client_proc.py"), b.cell_id, b.endpoint,
                                  str(path)], cwd=h.REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 env={"PYTHONPATH": str(h.REPO), "PATH": "/usr/bin:/bin"})
        try:
            line = child.stdout.readline().decode()           # bounded: the child exits on error, EOF ends readline
            assert line.startswith("accepted"), child.stderr.read().decode()
            time.sleep(0.6)
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=5)
            assert h.wait_until(lambda: any(e["kind"] == "stopped" for _, e in events), 3.0)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait(timeout=5)
            child.stdout.close()
            child.stderr.close()
        ev_sub.undeclare()
        stopped = next(e for _, e in events if e["kind"] == "stopped")
        assert "disappeared" in stopped["message"] and stopped["t_s"] < 1.2
        st = watcher.state()
        j = h.NAMES.index("RARM_JOINT1")
        assert abs(st.velocities[j]) < 1e-9 and st.positions[j] > traj.positions[-1, j] + 0.1


@pytest.mark.slow
def test_client_reports_a_killed_bridge_within_one_second(start_bridge, h):
    b = start_bridge()
    with b.client() as drv:
        handle = drv.execute_async(_plan(drv, h, "RARM_JOINT0", 0.3, 2.0))
        time.sleep(0.3)
        b.kill(signal.SIGKILL)
        t_kill = time.monotonic()
        report = handle.wait(1.0)
        assert report.status is ExecutionStatus.LOST and time.monotonic() - t_kill < 1.0
        assert not drv.is_connected
        with pytest.raises(ConnectionLost):
            drv.state()


@pytest.mark.slow
def test_gripper_takes_its_time_and_shows_in_the_state(shared_bridge, h):
    with shared_bridge.client() as drv:
        drv.gripper("right", "open")
        t0 = time.monotonic()
        assert drv.gripper("right", "close") == "closed"
        assert time.monotonic() - t0 == pytest.approx(0.5, abs=0.15)
        assert h.wait_until(lambda: drv.state().grippers["right"] == "closed", 1.0)
        with pytest.raises(DriverError, match="arm must be left/right"):
            drv.gripper("middle", "close")


def test_a_caller_that_held_pythons_lock_still_gets_a_fresh_state_not_feedback_lost(shared_bridge, h):
    """Planning or perception in C code can hold Python's lock longer than the state age limit; the feed is fine,
    only its callback could not run. state() gives the callback a chance before it declares the feed lost."""
    import sys
    with shared_bridge.client() as drv:
        assert h.wait_until(lambda: drv.last_state is not None, 2.0)
        interval = sys.getswitchinterval()
        sys.setswitchinterval(5.0)           # this thread keeps the lock while it computes, as a C call would
        try:
            t0 = time.monotonic()
            while time.monotonic() - t0 < 0.8:
                pass
            state = drv.state()
        finally:
            sys.setswitchinterval(interval)
        assert time.monotonic() - drv._state_rx < drv.state_max_age_s
        assert state is drv.last_state


@pytest.mark.slow
def test_fault_switches_reject_drop_feedback_and_joint_fault(shared_bridge, h):
    with shared_bridge.client() as drv:
        def fault(**kw):
            rep = list(drv._session.get(drv.keys.fault, payload=json.dumps({"version": 1, **kw}).encode(), timeout=2))
            return json.loads(rep[0].ok.payload.to_bytes())
        assert fault(reject_next=True)["active"] == {"reject_next": True}
        with pytest.raises(TrajectoryRejected, match="reject_next"):
            drv.execute_async(_plan(drv, h, "RARM_JOINT0", 0.1, 0.5))
        assert drv.execute(_plan(drv, h, "RARM_JOINT0", 0.1, 0.5)).ok           # only the next one was refused

        fault(delay_s=0.25)
        t0 = time.monotonic()
        slow = drv.execute_async(_plan(drv, h, "RARM_JOINT0", -0.1, 0.5))
        assert time.monotonic() - t0 >= 0.25
        assert slow.wait(3.0).ok
        fault(delay_s=0.0)

        fault(joint_fault={"joint": "RARM_JOINT3", "at_fraction": 0.4})
        report = drv.execute(_plan(drv, h, "RARM_JOINT3", 0.3, 1.0), timeout_s=4)
        assert report.status is ExecutionStatus.FAULT and "RARM_JOINT3" in report.message

        fault(drop_state=True)
        try:
            time.sleep(0.7)
            with pytest.raises(DriverError, match="state feedback lost"):
                drv.state()
        finally:
            fault(clear=True)
        assert h.wait_until(lambda: time.monotonic() - drv._state_rx < 0.05, 1.0)
        assert fault(joint_fault={"joint": "NOPE", "at_fraction": 0.1})["ok"] is False


@pytest.mark.slow
def test_bridge_dying_mid_trajectory_is_seen_as_lost(start_bridge, h):
    b = start_bridge("--fault", "die_at=0.3")
    with b.client() as drv:
        t0 = time.monotonic()
        report = drv.execute(_plan(drv, h, "RARM_JOINT0", 0.2, 1.0), timeout_s=3.0)
        assert report.status is ExecutionStatus.LOST
        assert time.monotonic() - t0 < 0.3 + 1.0
        assert b.proc.wait(timeout=5) == 17


def _fault(drv, **kw) -> dict:
    rep = list(drv._session.get(drv.keys.fault, payload=json.dumps({"version": 1, **kw}).encode(), timeout=2))
    return json.loads(rep[0].ok.payload.to_bytes())


@pytest.mark.slow
def test_trajectory_whose_reply_never_came_is_stopped_and_never_runs(shared_bridge, h):
    with shared_bridge.client(query_timeout_s=0.3) as drv:
        events: list = []
        ev_sub = drv._session.declare_subscriber(drv.keys.events, h.record(events))
        j = h.NAMES.index("RARM_JOINT0")
        q_before = drv.state().positions.copy()
        _fault(drv, delay_s=1.5)                              # the bridge answers 1.2 s after the client gave up
        try:
            t0 = time.monotonic()
            with pytest.raises(DriverError) as failed:
                drv.execute_async(_plan(drv, h, "RARM_JOINT0", 0.1, 0.5))
            elapsed = time.monotonic() - t0
            text = str(failed.value)
            assert not isinstance(failed.value, TrajectoryRejected)
            assert isinstance(failed.value, NoReply)            # the type survives the stop that follows
            assert "no reply from the bridge within 0.3 s" in text and "replied with an error" not in text
            assert "sent robot/stop" in text and "stopped" in text and "stopped before it started" in text
            assert elapsed < 1.0                                # the stop was not held up by the slow start
            time.sleep(1.5 + 0.3 - elapsed)                     # past the moment the bridge would have started it
            st = drv.state()
            assert st.executing is None and st.positions[j] == pytest.approx(q_before[j], abs=1e-9)
            mine = [e for _, e in events if e["kind"] != "progress"]
            assert [e["kind"] for e in mine] == ["stopped"] and mine[0]["t_s"] == 0.0
        finally:
            _fault(drv, clear=True)
            ev_sub.undeclare()
        assert drv.execute(_plan(drv, h, "RARM_JOINT0", 0.05, 0.5), timeout_s=3.0).ok     # not left "busy"


def test_client_token_outside_the_clients_key_is_refused(shared_bridge, h):
    with shared_bridge.client() as drv:
        elsewhere = f"cell/{shared_bridge.cell_id}/robot/elsewhere/ui"
        token = drv._session.liveliness().declare_token(elsewhere)    # alive, but not where the bridge watches
        try:
            d = trajectory_to_msg(_plan(drv, h, "RARM_JOINT0", 0.05, 0.5), "outside", elsewhere).model_dump()
            replies = list(drv._session.get(drv.keys.trajectory, payload=json.dumps(d).encode(), timeout=3.0))
            reply = json.loads(replies[0].ok.payload.to_bytes())
        finally:
            token.undeclare()
        assert reply["status"] == "rejected"
        assert [v["kind"] for v in reply["violations"]] == ["client_token_outside_clients"]
        assert "robot/clients/<client_id>" in reply["violations"][0]["message"]
        assert drv.state().executing is None


@pytest.mark.slow
def test_urdf_limits_follow_the_controller_order_not_the_file_order(start_bridge, h, tmp_path):
    import xml.etree.ElementTree as ET
    root = ET.parse(h.URDF).getroot()
    joints = [j for j in root.findall("joint") if j.get("type") == "revolute"]
    for j in joints:
        root.remove(j)
    for j in reversed(joints):                                         # LARM_JOINT5 first in the file now
        root.append(j)
    shuffled = tmp_path / "shuffled.urdf"
    ET.ElementTree(root).write(shuffled)
    b = start_bridge("--limits", str(shuffled), "--backend", "mock")
    with b.client() as drv:
        st = drv.state()
        assert st.names == h.NAMES
        assert np.allclose(st.positions, h.INIT_Q, atol=1e-9)          # --initial landed on the right joints


@pytest.mark.slow
def test_bad_initial_positions_are_a_clear_error_not_a_traceback(limits_file, h):
    procs = [subprocess.Popen([sys.executable, "-m", "drivers.bridge", "--cell-id", "t", "--listen",
                               f"tcp/127.0.0.1:{h.free_port()}", "--limits", str(limits_file), "--initial", bad],
                              cwd=h.REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              env={"PYTHONPATH": str(h.REPO), "PATH": "/usr/bin:/bin"})
             for bad in ("a", "0.1,0.2,0.3")]
    for p in procs:
        _, err = p.communicate(timeout=20)
        assert p.returncode == 2, err.decode()
        assert "Traceback" not in err.decode() and "LARM_JOINT5" in err.decode()
        assert "expected 15" in err.decode() or "expected (15,)" in err.decode()


def test_mock_refuses_initial_positions_of_the_wrong_shape(limits):
    from drivers.backends.mock import MockBackend
    with pytest.raises(DriverError, match=r"shape \(3,\).*expected \(15,\)"):
        MockBackend(limits, initial_q=np.array([0.1, 0.2, 0.3]))
    with pytest.raises(DriverError, match=r"shape \(\)"):
        MockBackend(limits, initial_q=np.array(0.0))                   # np.clip would have broadcast this
    for not_numbers in ([[0.1], [0.2, 0.3]], "rest", {"RARM_JOINT0": 0.1}):
        with pytest.raises(DriverError, match=r"mock: initial_q is not an array of numbers.*expected \(15,\)"):
            MockBackend(limits, initial_q=not_numbers)


def test_bridge_initial_positions_share_the_backends_check(limits):
    from drivers.bridge import parse_initial
    names = tuple(limits.names)
    assert np.array_equal(parse_initial(",".join(["0.25"] * 15), names), np.full(15, 0.25))
    with pytest.raises(DriverError, match=r"--initial has shape \(15,\) \(finite: False\).*LARM_JOINT5"):
        parse_initial(",".join(["0"] * 14 + ["nan"]), names)
    with pytest.raises(DriverError, match=r"--initial has shape \(2,\)"):
        parse_initial("0,0", names)


def test_bridge_that_cannot_listen_leaves_no_mock_robot_running(limits, h):
    from drivers.backends.mock import MockBackend
    from drivers.bridge import Bridge, BridgeConfig
    from drivers.zenoh_config import loopback_config, open_session
    import threading
    port = h.free_port()
    taken = open_session(loopback_config([f"tcp/127.0.0.1:{port}"]))
    try:
        be = MockBackend(limits)
        with pytest.raises(DriverError, match="could not open zenoh session"):
            with Bridge(BridgeConfig(cell_id="busy", listen=[f"tcp/127.0.0.1:{port}"]), limits, be):
                pass
        assert be._thread is None and not [t for t in threading.enumerate() if t.name == "mock-robot"]
    finally:
        taken.close()
