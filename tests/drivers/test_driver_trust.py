"""The bridge and hostile or careless peers: gripper gating, wildcard queries, floods, strict messages, its log."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from cell.processes import end_process
from drivers import messages as m
from drivers.base import ExecutionStatus
from drivers.errors import DriverError
from drivers.zenoh_config import close_session, loopback_config


def _raw_session(endpoint: str) -> zenoh.Session:
    return zenoh.open(loopback_config([], [endpoint]))


def _plan(drv, h, joint: str, delta: float, duration_s: float):
    st = drv.state()
    q1 = st.positions.copy()
    q1[h.NAMES.index(joint)] += delta
    return h.min_jerk(st.positions, q1, duration_s)


# ---- 2: gripper commands are gated -------------------------------------------------------------------------------
@pytest.mark.slow
def test_only_the_owner_of_a_running_trajectory_may_command_a_gripper(start_bridge, h):
    b = start_bridge()
    with b.client() as owner, b.client() as other:
        handle = owner.execute_async(_plan(owner, h, "RARM_JOINT0", 0.3, 1.5))
        with pytest.raises(DriverError, match="only its owner"):
            other.gripper("right", "close")
        with pytest.raises(DriverError, match="only its owner"):
            other.gripper("right", "close", while_moving=True)
        with pytest.raises(DriverError, match="while_moving"):
            owner.gripper("right", "close")                # the owner too, unless the plan says so
        assert owner.state().grippers["right"] == "open"
        assert owner.gripper("left", "close", while_moving=True) == "closed"
        assert handle.wait(5.0).status is ExecutionStatus.DONE
        assert other.gripper("right", "close") == "closed"  # idle again: anyone
        assert other.gripper("right", "open") == "open"
        assert owner.gripper("left", "open") == "open"


@pytest.mark.slow
def test_gripper_commands_run_one_at_a_time(start_bridge, h):
    b = start_bridge("--gripper-time", "0.6")
    with b.client() as a, b.client() as c:
        results: list = []
        t = threading.Thread(target=lambda: results.append(a.gripper("right", "close")))
        t.start()
        time.sleep(0.2)
        with pytest.raises(DriverError, match="another gripper command"):
            c.gripper("left", "close")
        t.join(5.0)
        assert results == ["closed"]


# ---- 9: wildcard queries -------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_payloadless_wildcard_get_commands_nothing_and_replies_on_exact_keys(start_bridge, h):
    b = start_bridge()
    with b.client() as drv:
        handle = drv.execute_async(_plan(drv, h, "RARM_JOINT0", 0.3, 1.5))
        s = _raw_session(b.endpoint)
        try:
            replies = list(s.get(f"cell/{b.cell_id}/**", timeout=2.0))
            stop_no_payload = list(s.get(drv.keys.stop, timeout=2.0))
        finally:
            s.close()
        keys = {str(r.ok.key_expr) for r in replies if r.ok is not None}
        assert keys and keys <= {drv.keys.trajectory, drv.keys.stop, drv.keys.gripper, drv.keys.fault}, keys
        report = handle.wait(5.0)
        assert report.status is ExecutionStatus.DONE, report.message        # the wildcard did not stop it
        assert drv.state().grippers == {"left": "open", "right": "open"}
        reply = json.loads(stop_no_payload[0].ok.payload.to_bytes())
        assert reply["ok"] is False and "payload" in reply["message"]


# ---- 10: one message cannot stall the bridge -----------------------------------------------------------------------
@pytest.mark.slow
def test_huge_and_pathological_messages_are_refused_briefly_and_bounded(shared_bridge, h):
    with shared_bridge.client() as drv:
        s = drv._session
        names = [f"J{i}" for i in range(20000)]                           # 20k unknown joints (~0.3 MB)
        body = {"id": "many", "joint_names": names, "times": [0.0, 0.1], "positions": [[0.0] * 20000] * 2,
                "velocities": [[0.0] * 20000] * 2, "accelerations": [[0.0] * 20000] * 2}
        t0 = time.monotonic()
        r = json.loads(list(s.get(drv.keys.trajectory, payload=json.dumps(body).encode(), timeout=5.0))[0]
                       .ok.payload.to_bytes())
        assert r["status"] == "rejected" and time.monotonic() - t0 < 1.0
        assert len(r["violations"]) <= m.MAX_VIOLATIONS
        errors = {"id": "errs", "joint_names": ["CHEST_JOINT0"], "times": ["x"] * 200000, "positions": [],
                  "velocities": [], "accelerations": []}                   # 200k schema errors
        r = json.loads(list(s.get(drv.keys.trajectory, payload=json.dumps(errors).encode(), timeout=5.0))[0]
                       .ok.payload.to_bytes())
        assert r["status"] == "rejected" and len(r["violations"]) <= m.MAX_VIOLATIONS
        big = b'{"id": "big", "times": [' + b"0.0," * (m.MAX_PAYLOAD_BYTES // 4) + b"0.0]}"
        r = json.loads(list(s.get(drv.keys.trajectory, payload=big, timeout=5.0))[0].ok.payload.to_bytes())
        assert r["status"] == "rejected" and "over the limit" in r["message"]
        assert drv.state() is not None                                      # and it still publishes


@pytest.mark.slow
def test_stop_is_answered_while_another_peer_floods_the_bridge(start_bridge, h):
    b = start_bridge()
    with b.client() as drv:
        handle = drv.execute_async(_plan(drv, h, "RARM_JOINT0", 0.5, 3.0))
        flood = _raw_session(b.endpoint)
        junk = [b'{"id": "f", "joint_names": ' + json.dumps([f"J{i}" for i in range(20000)]).encode() + b"}",
                b'{"id": "g", "times": [' + b'"x",' * 400000 + b'"x"]}', b"\x00" * (m.MAX_PAYLOAD_BYTES - 10)]
        done = threading.Event()

        def spam() -> None:
            k = 0
            while not done.is_set() and k < 400:
                for key in (drv.keys.trajectory, drv.keys.gripper):
                    flood.get(key, payload=junk[k % len(junk)], timeout=2.0)
                k += 1
                time.sleep(0.002)

        states: list = []
        sub = drv._session.declare_subscriber(drv.keys.state, h.record(states))
        threads = [threading.Thread(target=spam) for _ in range(2)]
        for t in threads:
            t.start()
        try:
            time.sleep(1.0)
            t0 = time.monotonic()
            drv.stop()
            latency = time.monotonic() - t0
            report = handle.wait(3.0)
        finally:
            done.set()
            for t in threads:
                t.join(10)
            sub.undeclare()
            flood.close()
    # drv.stop() raises without a reply; its latency (p50/p95/max per flood kind, with the load) is measured in
    # benchmarks/fuzz_robot_side.py, not asserted here: a single timing on a shared machine is noise
    assert report.status is ExecutionStatus.STOPPED and latency < 2.0, latency
    stamps = np.array([t for t, _ in states])
    assert np.diff(stamps).max() < 0.2                # state kept flowing (200 Hz nominal; the machine is shared)


# ---- 14: strict messages -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("model,body", [
    (m.StopMsg, {"version": "1"}), (m.GripperMsg, {"arm": "left", "command": "open", "while_moving": "yes"}),
    (m.FaultMsg, {"drop_state": 1}), (m.TrajectoryMsg, {"id": "x", "joint_names": ["A"], "times": ["0", "1"],
                                                         "positions": [[0], [0]], "velocities": [[0], [0]],
                                                         "accelerations": [[0], [0]]}),
])
def test_protocol_messages_do_not_coerce_strings_or_numbers(model, body):
    with pytest.raises(DriverError, match="invalid"):
        m.decode(model, json.dumps(body).encode())


# ---- 15: the bridge's log --------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_bridge_logs_every_admitted_and_rejected_trajectory_and_every_stop(start_bridge, h):
    b = start_bridge("--log-level", "INFO")
    with b.client() as drv:
        report = drv.execute(_plan(drv, h, "RARM_JOINT0", 0.05, 0.6), timeout_s=3.0)
        with pytest.raises(DriverError):
            drv.execute_async(_plan(drv, h, "RARM_JOINT0", 5.0, 0.3))
        drv.stop()
    end_process(b.proc)
    log = b.proc.stderr.read().decode()
    assert f"admitted trajectory {report.trajectory_id} from {drv.client_token}" in log, log
    assert "rejected trajectory" in log and drv.client_token in log.split("rejected trajectory")[1].split("\n")[0]
    assert "stop (stop from client" in log


@pytest.mark.slow
def test_a_stop_is_answered_while_another_key_is_flooded_and_its_handler_is_stuck(limits, h):
    """Queries for one key wait in that key's own bounded ring: a handler that never finishes (a long validation)
    and a flood behind it leave zenoh's network threads free, so a stop from another peer is still answered."""
    from drivers.backends.mock import MockBackend
    from drivers.bridge import Bridge, BridgeConfig

    endpoint = f"tcp/127.0.0.1:{h.free_port()}"
    bridge = Bridge(BridgeConfig(cell_id="stuck", listen=[endpoint]), limits, MockBackend(limits, initial_q=h.INIT_Q))
    release, entered = threading.Event(), threading.Event()

    def stuck_gripper(query) -> None:       # stands in for a check that takes forever
        entered.set()
        release.wait(60)

    bridge._on_gripper = stuck_gripper
    floods, pending = [], []
    with bridge:
        try:
            floods = [_raw_session(endpoint) for _ in range(8)]
            pending = [f.get(bridge.keys.gripper, payload=b"x" * 1000, timeout=60) for f in floods for _ in range(300)]
            assert entered.wait(10)
            floods.append(_raw_session(endpoint))
            replies = list(floods[-1].get(bridge.keys.stop, payload=m.encode(m.StopMsg(reason="t")), timeout=5.0))
            stuck_still = not release.is_set()
            assert stuck_still and len(replies) == 1 and replies[0].ok is not None, replies
            assert json.loads(replies[0].ok.payload.to_bytes())["ok"] is True
        finally:
            release.set()
            for f in floods:
                close_session(f)
    del pending
