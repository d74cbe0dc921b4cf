"""A client written from docs/protocol.md alone (zenoh + json, no drivers import) drives the bridge process."""

from __future__ import annotations

import json
import time

import pytest
import zenoh


def _session(endpoint: str) -> zenoh.Session:
    c = zenoh.Config()
    for k, v in [("mode", '"peer"'), ("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false"),
                 ("listen/endpoints", "[]"), ("connect/endpoints", json.dumps([endpoint])),
                 ("transport/link/tx/lease", "1000")]:
        c.insert_json5(k, v)
    return zenoh.open(c)


def _ask(s: zenoh.Session, key: str, body: dict) -> dict:
    replies = list(s.get(key, payload=json.dumps(body).encode(), timeout=3.0))
    assert replies and replies[0].ok is not None, f"no reply on {key}"
    return json.loads(replies[0].ok.payload.to_bytes())


def _wait(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not pred():
        time.sleep(0.005)
    return pred()


@pytest.mark.slow
def test_plain_zenoh_client_moves_grips_and_stops_the_robot(shared_bridge):
    root = f"cell/{shared_bridge.cell_id}/robot"
    s = _session(shared_bridge.endpoint)
    try:
        assert [str(r.ok.key_expr) for r in s.liveliness().get(f"{root}/alive", timeout=2.0)] == [f"{root}/alive"]
        token = s.liveliness().declare_token(f"{root}/clients/plain")
        states, events = [], []
        s.declare_subscriber(f"{root}/state", lambda x: states.append(json.loads(x.payload.to_bytes())))
        s.declare_subscriber(f"{root}/events", lambda x: events.append(json.loads(x.payload.to_bytes())))
        assert _wait(lambda: len(states) > 2, 2.0)
        here = states[-1]
        i = here["names"].index("LARM_JOINT4")
        q0 = here["positions"][i]
        n, T, dq = 201, 1.0, 0.25                    # 200 Hz, minimum-jerk move of one joint
        times = [k * T / (n - 1) for k in range(n)]
        sv = [t / T for t in times]
        traj = {"version": 1, "id": "plain-1", "client_token": f"{root}/clients/plain",
                "joint_names": ["LARM_JOINT4"], "times": times,
                "positions": [[q0 + dq * (10 * u**3 - 15 * u**4 + 6 * u**5)] for u in sv],
                "velocities": [[dq * (30 * u**2 - 60 * u**3 + 30 * u**4) / T] for u in sv],
                "accelerations": [[dq * (60 * u - 180 * u**2 + 120 * u**3) / T**2] for u in sv]}
        reply = _ask(s, f"{root}/trajectory", traj)
        assert reply["status"] == "accepted" and reply["id"] == "plain-1" and abs(reply["duration_s"] - T) < 1e-9
        assert _wait(lambda: any(e["kind"] == "done" and e["id"] == "plain-1" for e in events), 3.0)
        kinds = [e["kind"] for e in events if e["id"] == "plain-1"]
        assert kinds[0] == "accepted" and "progress" in kinds and kinds[-1] == "done"
        assert _wait(lambda: states[-1]["executing"] is None, 0.5)          # the end tick's state may trail the event
        assert abs(states[-1]["positions"][i] - (q0 + dq)) < 1e-9

        again = _ask(s, f"{root}/trajectory", traj)          # now it starts 0.25 rad away from the robot
        assert again["status"] == "rejected"
        assert [(v["kind"], v["joint"]) for v in again["violations"]] == [("start_mismatch", "LARM_JOINT4")]

        g = _ask(s, f"{root}/gripper", {"version": 1, "arm": "left", "command": "close"})
        assert g == {"version": 1, "ok": True, "arm": "left", "state": "closed", "message": "left gripper closed"}

        back = dict(traj, id="plain-2", positions=[[q0 + dq - (p[0] - q0)] for p in traj["positions"]],
                    velocities=[[-v[0]] for v in traj["velocities"]],
                    accelerations=[[-a[0]] for a in traj["accelerations"]])
        assert _ask(s, f"{root}/trajectory", back)["status"] == "accepted"
        time.sleep(0.4)
        stop = _ask(s, f"{root}/stop", {"version": 1, "reason": "plain client says stop"})
        assert stop["ok"] and stop["stopped_id"] == "plain-2" and 0 < stop["stop_duration_s"] < 1.0
        assert _wait(lambda: any(e["kind"] == "stopped" and e["id"] == "plain-2" for e in events), 2.0)
        assert next(e for e in events if e["kind"] == "stopped")["message"] == "plain client says stop"
        assert _ask(s, f"{root}/stop", {"version": 1})["stopped_id"] is None        # idle now
        assert "unsupported schema version 2" in _ask(s, f"{root}/stop", {"version": 2})["message"]
        token.undeclare()
    finally:
        s.close()
