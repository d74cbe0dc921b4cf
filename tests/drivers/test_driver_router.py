"""Several cells on one zenoh network: a router process, two bridges, one client driving both, and an ACL that
confines another client to one cell's keys (usernames + passwords, all on loopback)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cell.processes import end_process
from drivers.base import ExecutionStatus
from drivers.client import ZenohRobotDriver
from drivers.errors import DriverError

MESSAGES = '["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token", ' \
           '"liveliness_query", "declare_liveliness_subscriber"]'


def _router_config(port: int, users: str) -> str:
    return f"""{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }}, connect: {{ endpoints: [] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  transport: {{ auth: {{ usrpwd: {{ dictionary_file: "{users}" }} }} }},
  access_control: {{ enabled: true, default_permission: "deny",
    rules: [ {{ id: "every-cell", permission: "allow", flows: ["ingress", "egress"], messages: {MESSAGES},
               key_exprs: ["cell/**"] }},
             {{ id: "cell-a", permission: "allow", flows: ["ingress", "egress"], messages: {MESSAGES},
               key_exprs: ["cell/a/**"] }} ],
    subjects: [ {{ id: "cell-side", usernames: ["robot"] }}, {{ id: "operator-a", usernames: ["alice"] }} ],
    policies: [ {{ rules: ["every-cell"], subjects: ["cell-side"] }},
                {{ rules: ["cell-a"], subjects: ["operator-a"] }} ] }} }}"""


def _client_config(path, user: str, password: str):
    # through a router, sessions are zenoh clients (peers with gossip off are not routed to each other) that listen
    # nowhere (the service's own listen endpoint would be the router's)
    path.write_text(f'{{ mode: "client", listen: {{ endpoints: [] }}, '
                    f'transport: {{ auth: {{ usrpwd: {{ user: "{user}", password: "{password}" }} }} }} }}')
    return path


@pytest.mark.slow
def test_two_cells_through_one_router_and_an_acl_that_confines_a_client(tmp_path, h, limits_file):
    port = h.free_port()
    router_ep = f"tcp/127.0.0.1:{port}"
    users = tmp_path / "users.txt"
    users.write_text("robot:robot-secret\nalice:alice-secret\n")
    (tmp_path / "router.json5").write_text(_router_config(port, users))
    robot = _client_config(tmp_path / "robot.json5", "robot", "robot-secret")
    alice = _client_config(tmp_path / "alice.json5", "alice", "alice-secret")
    env = {**os.environ, "PYTHONPATH": str(h.REPO)}
    procs = [subprocess.Popen([sys.executable, str(h.REPO / "tests/drivers/router_proc.py"),
                               str(tmp_path / "router.json5")], cwd=h.REPO, env=env, stdout=subprocess.PIPE)]
    try:
        assert procs[0].stdout.readline().startswith(b"router up")
        for cell_id in ("a", "b"):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "drivers.bridge", "--cell-id", cell_id, "--connect", router_ep,
                 "--zenoh-config", str(robot), "--limits", str(limits_file), "--log-level", "WARNING",
                 "--initial", ",".join(str(x) for x in h.INIT_Q), "--parent-pid", str(os.getpid())],
                cwd=h.REPO, env=env))
        drivers = {c: ZenohRobotDriver(c, connect=[router_ep], zenoh_config_file=str(robot)) for c in ("a", "b")}
        try:
            for c, d in drivers.items():                 # one client process drives both cells
                deadline = time.monotonic() + 20
                while True:
                    try:
                        d.connect(timeout_s=1.0)
                        break
                    except DriverError:
                        assert all(p.poll() is None for p in procs) and time.monotonic() < deadline, f"cell {c}"
            handles = {}
            for c, d in drivers.items():
                st = d.state()
                q1 = st.positions.copy()
                q1[3] += 0.1 if c == "a" else -0.1
                handles[c] = d.execute_async(h.min_jerk(st.positions, q1, 0.8))
            for c, hd in handles.items():
                assert hd.wait(5.0).status is ExecutionStatus.DONE
            assert drivers["a"].state().positions[3] > h.INIT_Q[3] > drivers["b"].state().positions[3]
            # alice may reach cell a only: the router's ACL hides cell b from her
            with ZenohRobotDriver("a", connect=[router_ep], zenoh_config_file=str(alice)) as mine:
                assert mine.state().positions.shape == (15,)
                mine.stop()
            other = ZenohRobotDriver("b", connect=[router_ep], zenoh_config_file=str(alice))
            with pytest.raises(DriverError, match="no robot bridge for cell 'b'"):
                other.connect(timeout_s=2.0)
            wrong = ZenohRobotDriver("a", connect=[router_ep], zenoh_config_file=str(
                _client_config(tmp_path / "bad.json5", "alice", "wrong")))
            with pytest.raises(DriverError):
                wrong.connect(timeout_s=2.0)                  # a wrong password gets no session at all
            _two_services_and_one_remote_client(tmp_path, router_ep, robot)
        finally:
            for d in drivers.values():
                d.disconnect()
    finally:
        for p in reversed(procs):
            end_process(p)
        procs[0].stdout.close()


def _two_services_and_one_remote_client(tmp_path, router_ep: str, robot_config) -> None:
    """A control service per cell through the same router; one `cell remote` process asks and commands both."""
    import json

    import yaml

    from cell.build import Cell
    from cell.demo import write_demo_cell
    from cell.service import CellService

    services, files = [], {}
    try:
        for cell_id in ("a", "b"):
            folder = tmp_path / f"cell_{cell_id}"
            folder.mkdir()
            path = write_demo_cell(folder, 7447)
            doc = yaml.safe_load(path.read_text())
            doc["cell_id"] = cell_id
            doc["driver"]["zenoh"] = {"bridge_endpoint": router_ep, "service_endpoint": router_ep,
                                      "client_config_file": str(robot_config)}
            path.write_text(yaml.safe_dump(doc))
            files[cell_id] = path
            services.append(CellService(Cell.load(path), log_dir=folder / "runs").connect())
        for cell_id, path in files.items():
            out = subprocess.run([sys.executable, "-m", "cell.cli", "remote", "status", "--cell", str(path), "--json",
                                  "--timeout", "10"], capture_output=True, text=True, timeout=60,
                                 env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
            assert out.returncode == 0, out.stderr
            status = json.loads(out.stdout)
            assert status["cell_id"] == cell_id and status["state"] == "idle" and status["bridge_alive"] is True
            out = subprocess.run([sys.executable, "-m", "cell.cli", "remote", "stop", "--cell", str(path), "--json",
                                  "--reason", f"test stop of {cell_id}"], capture_output=True, text=True, timeout=60,
                                 env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
            assert out.returncode == 0 and json.loads(out.stdout)["ok"] is True, out.stderr
    finally:
        for svc in services:
            svc.close()
