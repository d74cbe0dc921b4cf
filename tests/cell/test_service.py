"""Remote control of the demo cell over zenoh: a plain client written from docs/protocol.md §4 (zenoh + json,
drivers.zenoh_config only for the session config) teaches, plans and runs on the mock bridge process, is refused
while busy, and stops a run mid-motion; `cell remote status` reads the same service."""

from __future__ import annotations

import argparse
import json
import statistics
import threading
import time
from pathlib import Path

import pytest
import zenoh

from cell.build import Cell
from cell.demo import RECORDINGS, free_port, write_demo_cell
from cell.robot_link import bridge_process
from cell.runlog import read_runlog
from cell.service import CellService
from drivers.zenoh_config import loopback_config, open_session

TEACH = str(RECORDINGS / "teach.mcap")
SCENE = str(RECORDINGS / "scene_regrasp.mcap")
CTRL = "cell/demo/control"
ROBOT = "cell/demo/robot"


class PlainClient:
    """What a user writes from docs/protocol.md: queries on control/*, subscribers on the events and robot state."""

    def __init__(self, service_ep: str, bridge_ep: str) -> None:
        self.s = open_session(loopback_config([], [service_ep, bridge_ep]))
        self.lock = threading.Lock()
        self.events: list[dict] = []
        self.states: list[dict] = []
        self.subs = [
            self.s.declare_subscriber(f"{CTRL}/events", lambda x: self._add(self.events, x)),
            self.s.declare_subscriber(f"{ROBOT}/state", lambda x: self._add(self.states, x)),
        ]

    def _add(self, into: list, sample: zenoh.Sample) -> None:
        with self.lock:
            into.append(json.loads(sample.payload.to_bytes()))

    def ask(self, command: str, body: dict | None = None) -> dict:
        replies = list(self.s.get(f"{CTRL}/{command}", payload=json.dumps(body or {"version": 1}).encode(),
                                  timeout=3.0))
        assert replies and replies[0].ok is not None, f"no reply on {CTRL}/{command}"
        return json.loads(replies[0].ok.payload.to_bytes())

    def job_events(self, job_id: str) -> list[dict]:
        with self.lock:
            return [e for e in self.events if e["job_id"] == job_id]

    def wait_event(self, job_id: str, pred, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hit = next((e for e in self.job_events(job_id) if pred(e)), None)
            if hit is not None:
                return hit
            time.sleep(0.005)
        raise AssertionError(f"job {job_id}: no matching event within {timeout_s} s: {self.job_events(job_id)[-3:]}")

    def result(self, job_id: str, timeout_s: float = 30.0) -> dict:
        return self.wait_event(job_id, lambda e: e["kind"] == "result", timeout_s)["result"]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.s.close()


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """The demo cell copy, its mock bridge process (10x time) and the control service, all on free ports."""
    out = tmp_path_factory.mktemp("service")
    cell = Cell.load(write_demo_cell(out, free_port()))
    service_ep = f"tcp/127.0.0.1:{free_port()}"
    with bridge_process(cell, "mock", time_factor=10.0, log_path=out / "bridge.log"), \
            CellService(cell, listen=service_ep, log_dir=out / "runs", time_factor=10.0,
                        data_dirs=(RECORDINGS,)) as service:
        client = PlainClient(service_ep, cell.config.driver.zenoh.bridge_endpoint)
        try:
            deadline = time.monotonic() + 10.0
            while not (service.bridge_alive and client.states) and time.monotonic() < deadline:
                time.sleep(0.02)
            yield cell, service, client, service_ep
        finally:
            client.close()


@pytest.mark.slow
def test_plain_client_teaches_plans_runs_is_refused_while_busy_and_stops(served):
    cell, service, pc, _ = served
    assert [str(r.ok.key_expr) for r in pc.s.liveliness().get(f"{CTRL}/alive", timeout=2.0)] == [f"{CTRL}/alive"]
    status = pc.ask("status")
    assert (status["state"], status["bridge_alive"], status["running"]) == ("idle", True, None)

    teach = pc.ask("teach", {"version": 1, "source": TEACH})
    assert teach["status"] == "accepted"
    taught = pc.result(teach["job_id"])
    assert taught["status"] == "done" and Path(taught["teach_file"]).is_file()
    assert abs(taught["summary"]["X_AB"][2][3] - 0.025) < 0.002       # the peg sits 25 mm up in the block

    plan = pc.ask("plan", {"version": 1, "scene": SCENE})
    assert plan["status"] == "accepted"
    busy = pc.ask("run", {"version": 1})                              # while the plan job runs
    assert busy["status"] == "busy" and busy["job_id"] is None
    assert busy["running"]["command"] == "plan" and busy["running"]["job_id"] == plan["job_id"]
    assert "busy" in busy["message"] and "plan" in busy["message"]
    assert pc.ask("status")["running"]["job_id"] == plan["job_id"]
    planned = pc.result(plan["job_id"])
    assert planned["status"] == "planned", planned["message"]
    assert planned["summary"]["parts"]["peg"]["regrasps"] >= 1 and Path(planned["plan_file"]).is_file()
    assert pc.ask("run", {"version": 2})["status"] == "rejected"     # wrong version: refused, nothing started
    assert pc.ask("run", {"version": 1, "plan": "/no/such/plan.json"})["status"] == "rejected"

    run = pc.ask("run", {"version": 1, "scene": SCENE, "plan": planned["plan_file"]})
    assert run["status"] == "accepted"
    done = pc.result(run["job_id"])
    assert done["status"] == "done", done["message"]
    assert all(s["status"] == "done" for s in done["report"]["steps"])
    kinds = [e["kind"] for e in pc.job_events(run["job_id"])]
    assert kinds[0] == "started" and kinds[-1] == "result"
    progress = [e for e in pc.job_events(run["job_id"]) if e["kind"] == "progress"]
    n_steps = progress[0]["steps"]
    steps_done = [s["index"] + 1 for s in done["report"]["steps"]]
    assert [e["step"] for e in progress] == list(range(1, n_steps + 1)) == steps_done
    assert done["run_log"] == run["run_log"]
    assert {"start", "perceive", "plan", "execute", "done"} <= set(read_runlog(done["run_log"]).stages)
    time.sleep(0.1)
    end_of_plan = pc.states[-1]
    assert end_of_plan["executing"] is None

    again = pc.ask("run", {"version": 1, "scene": SCENE, "plan": planned["plan_file"]})
    assert again["status"] == "accepted"                              # the plan ends where it starts (rest)
    pc.wait_event(again["job_id"], lambda e: e["kind"] == "progress" and e["stage"] == "execute" and e["step"] >= 4,
                  20.0)
    time.sleep(0.05)
    t_stop = time.perf_counter()
    stop = pc.ask("stop", {"version": 1, "reason": "plain client says stop"})
    assert stop["ok"] and stop["robot_stop_sent"] and stop["stopped"]["job_id"] == again["job_id"]
    stopped = pc.result(again["job_id"], timeout_s=5.0)
    stop_to_result_s = time.perf_counter() - t_stop
    assert stopped["status"] == "stopped" and stopped["report"]["failed_step"] < n_steps - 1
    assert "plain client says stop" in stopped["message"]
    time.sleep(0.1)
    with pc.lock:
        before = pc.states[-1]
    time.sleep(0.3)
    with pc.lock:
        after = pc.states[-1]
    assert after["stamp_ns"] > before["stamp_ns"]                     # the bridge still publishes...
    assert after["positions"] == before["positions"] and after["executing"] is None     # ...but nothing moves
    assert max(abs(v) for v in after["velocities"]) < 1e-9
    assert max(abs(a - b) for a, b in zip(after["positions"], end_of_plan["positions"])) > 0.01   # stopped short
    assert {"execute", "abort"} <= set(read_runlog(stopped["run_log"]).stages)
    status = pc.ask("status")
    assert status["state"] == "idle" and status["last_result"]["job_id"] == again["job_id"]
    assert stop_to_result_s < 3.0


@pytest.mark.slow
def test_stop_during_planning_ends_the_job_and_the_service_takes_the_next(served):
    cell, service, pc, _ = served
    assert service.idle.wait(10.0)
    plan = pc.ask("plan", {"version": 1, "scene": SCENE})
    assert plan["status"] == "accepted"
    pc.wait_event(plan["job_id"], lambda e: e["kind"] == "stage" and e["message"] == "planning", 15.0)   # OMPL runs
    t = time.perf_counter()
    rtts = []
    for _ in range(20):                                               # status stays fast while OMPL plans
        t0 = time.perf_counter()
        assert pc.ask("status")["state"] == "busy"
        rtts.append(time.perf_counter() - t0)
    assert statistics.median(rtts) < 0.05
    stop = pc.ask("stop", {})                                         # empty request: still a stop
    assert stop["ok"] and stop["stopped"]["command"] == "plan"
    result = pc.result(plan["job_id"], timeout_s=5.0)
    assert result["status"] == "stopped" and result["stage"] == "plan"
    assert time.perf_counter() - t < 5.0
    nxt = pc.ask("plan", {"version": 1, "scene": "/no/such/scene.mcap"})       # outside the allowed folders:
    assert nxt["status"] == "rejected" and "not allowed" in nxt["message"]       # refused before looking at it
    nxt = pc.ask("plan", {"version": 1, "scene": str(RECORDINGS / "no_such_scene.mcap")})
    assert nxt["status"] == "rejected" and "does not exist" in nxt["message"]
    assert pc.ask("stop", {"version": 1})["stopped"] is None          # idle: stop is still accepted


@pytest.mark.slow
def test_cell_remote_status_reads_the_service(served, capsys):
    from cell.remote import register

    cell, service, _, service_ep = served
    parser = argparse.ArgumentParser(prog="cell")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["remote", "status", "--cell", str(cell.path), "--connect", service_ep, "--json"])
    assert args.func(args) == 0
    status = json.loads(capsys.readouterr().out)
    assert status["cell_id"] == "demo" and status["bridge_alive"] is True and status["state"] in ("idle", "busy")
    assert status["log_dir"] == str(service.log_dir)
    args = parser.parse_args(["remote", "status", "--cell-id", "demo", "--connect", service_ep])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert text.startswith("cell demo: ") and "robot bridge alive" in text
