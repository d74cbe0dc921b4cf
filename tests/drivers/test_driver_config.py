"""The one zenoh config helper: loopback only, no UDP, short lease; deployment files are loaded as written."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import pytest

from drivers.errors import DriverError
from cell.processes import end_process
from drivers.client import ZenohRobotDriver
from drivers.zenoh_config import check_loopback_only, load_config, loopback_config, open_session, session_config


def _sockets_of(pid: int) -> list[tuple[str, str, int, str]]:
    """(proto, local ip, local port, tcp state) of every inet socket the process holds, from /proc."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/{pid}/net/{proto}") as f:
            next(f)
            for line in f:
                parts = line.split()
                if parts[9] not in inodes:
                    continue
                ip_hex, port_hex = parts[1].split(":")
                if len(ip_hex) == 8:
                    ip = socket.inet_ntoa(bytes.fromhex(ip_hex)[::-1])
                else:
                    raw = bytes.fromhex(ip_hex)
                    ip = socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
                out.append((proto, ip, int(port_hex, 16), parts[3]))
    return out


def test_default_config_is_peer_loopback_no_scouting_short_lease():
    c = loopback_config(["tcp/127.0.0.1:7000"], ["tcp/127.0.0.1:7001"])
    assert json.loads(c.get_json("mode")) == "peer"
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("scouting/gossip/enabled")) is False
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(c.get_json("transport/link/tx/lease")) == 1000
    check_loopback_only(c)
    check_loopback_only(loopback_config())        # a pure client listens nowhere


def test_non_loopback_endpoints_and_zenoh_defaults_are_refused():
    with pytest.raises(DriverError, match="not on loopback"):
        loopback_config(["tcp/0.0.0.0:7000"])
    with pytest.raises(DriverError, match="not a TCP endpoint"):
        loopback_config(connect=["udp/127.0.0.1:7000"])
    with pytest.raises(DriverError, match="multicast/enabled is null"):
        check_loopback_only(__import__("zenoh").Config())


def test_deployment_config_file_is_loaded_as_written(tmp_path):
    p = tmp_path / "zenoh.json5"
    p.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7999"] }, '
                 'scouting: { multicast: { enabled: false }, gossip: { enabled: false } }, '
                 'transport: { link: { tx: { lease: 3000 } } } }')
    c = load_config(p)
    assert json.loads(c.get_json("transport/link/tx/lease")) == 3000
    with pytest.raises(DriverError, match="does not exist"):
        load_config(tmp_path / "missing.json5")
    (tmp_path / "bad.json5").write_text("{ mode: ")
    with pytest.raises(DriverError, match="could not be parsed"):
        load_config(tmp_path / "bad.json5")


@pytest.mark.slow
def test_bridge_process_opens_no_udp_socket_and_listens_only_on_loopback(start_bridge):
    b = start_bridge()
    with b.client() as drv:                        # a connected client: the bridge holds a live link too
        drv.state()
        socks = _sockets_of(b.proc.pid)
        mine = _sockets_of(os.getpid())
    assert socks, "the bridge should hold at least its listening socket"
    assert [s for s in socks + mine if s[0].startswith("udp")] == []
    listening = [s for s in socks if s[0].startswith("tcp") and s[3] == "0A"]        # 0A = LISTEN
    assert [(ip, port) for _, ip, port, _ in listening] == [("127.0.0.1", b.port)]
    assert all(ip == "127.0.0.1" for _, ip, _, _ in socks + mine)
    assert not [s for s in mine if s[0].startswith("tcp") and s[3] == "0A"]          # the client listens nowhere


def test_open_session_reports_a_taken_port(h):
    port = h.free_port()
    first = open_session(loopback_config([f"tcp/127.0.0.1:{port}"]))
    try:
        with pytest.raises(DriverError, match="could not open zenoh session"):
            open_session(loopback_config([f"tcp/127.0.0.1:{port}"]))
    finally:
        first.close()


# ---- a deployment's config is merged onto the safe defaults ------------------------------------------------------
ACL_ONLY = """{ access_control: { enabled: true, default_permission: "allow",
  rules: [{ id: "no-fault", permission: "deny", flows: ["ingress"], messages: ["query"],
            key_exprs: ["cell/*/robot/fault"] }],
  subjects: [{ id: "all" }], policies: [{ rules: ["no-fault"], subjects: ["all"] }] } }"""


def test_an_acl_only_deployment_file_keeps_every_loopback_safeguard(tmp_path, caplog):
    p = tmp_path / "acl.json5"
    p.write_text(ACL_ONLY)
    with caplog.at_level("WARNING"):
        c = session_config(["tcp/127.0.0.1:7999"], [], 1000, p)
    check_loopback_only(c)                                      # listen, scouting, gossip: still the safe ones
    assert json.loads(c.get_json("access_control/enabled")) is True
    assert json.loads(c.get_json("access_control/rules"))[0]["id"] == "no-fault"
    assert json.loads(c.get_json("transport/link/tx/lease")) == 1000
    assert not caplog.records                                   # nothing exposed, nothing to warn about


def test_a_deployment_file_that_exposes_the_session_gets_one_warning_line_per_exposure(tmp_path, caplog):
    p = tmp_path / "wide.json5"
    p.write_text('{ listen: { endpoints: ["tcp/0.0.0.0:7447"] }, scouting: { multicast: { enabled: true } } }')
    with caplog.at_level("WARNING"):
        c = session_config(["tcp/127.0.0.1:7999"], [], 1000, p)
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/0.0.0.0:7447"]   # the file wins where it speaks
    assert json.loads(c.get_json("scouting/gossip/enabled")) is False          # and only there
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and "beyond loopback" in lines[0] and "multicast" in lines[1]
    assert all("\n" not in line and str(p) in line for line in lines)


@pytest.mark.slow
def test_bridge_with_an_acl_only_file_opens_no_udp_socket_and_obeys_the_acl(start_bridge, tmp_path):
    p = tmp_path / "acl.json5"
    p.write_text(ACL_ONLY)
    b = start_bridge("--zenoh-config", str(p), "--enable-fault-key")
    with b.client() as drv:
        drv.state()
        socks = _sockets_of(b.proc.pid)
        assert [s for s in socks if s[0].startswith("udp")] == []             # no multicast scouting socket
        listening = [s for s in socks if s[0].startswith("tcp") and s[3] == "0A"]
        assert [(ip, port) for _, ip, port, _ in listening] == [("127.0.0.1", b.port)]
        fault = list(drv._session.get(drv.keys.fault, payload=b'{"clear": true}', timeout=1.0))
        assert [r for r in fault if r.ok is not None] == []                    # the ACL denies the fault key


@pytest.mark.slow
def test_bridge_and_clients_use_their_own_config_files_on_one_host(limits_file, tmp_path, h):
    port = h.free_port()
    robot = tmp_path / "robot.json5"
    robot.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }}, '
                     'transport: { link: { tx: { lease: 2000 } } } }')
    client = tmp_path / "client.json5"
    client.write_text('{ transport: { link: { tx: { lease: 2000 } } } }')
    bridge = subprocess.Popen([sys.executable, "-m", "drivers.bridge", "--cell-id", "split",
                               "--zenoh-config", str(robot), "--limits", str(limits_file), "--log-level", "WARNING",
                               "--parent-pid", str(os.getpid())],
                              cwd=h.REPO, env={**os.environ, "PYTHONPATH": str(h.REPO)})
    drivers = [ZenohRobotDriver("split", connect=[f"tcp/127.0.0.1:{port}"], zenoh_config_file=str(client))
               for _ in range(2)]                                       # two clients, one host, no port clash
    try:
        for d in drivers:
            deadline = time.monotonic() + 15
            while True:
                try:
                    d.connect(timeout_s=1.0)
                    break
                except DriverError:
                    assert bridge.poll() is None and time.monotonic() < deadline, "bridge did not come up"
                    time.sleep(0.1)
            assert d.state().positions.shape == (15,)
    finally:
        for d in drivers:
            d.disconnect()
        end_process(bridge)


def test_cell_file_names_one_zenoh_file_per_side(tmp_path):
    from cell.config import ZenohConfig
    z = ZenohConfig(bridge_config_file=tmp_path / "r.json5", client_config_file=tmp_path / "c.json5")
    assert z.bridge_config_file != z.client_config_file
    with pytest.raises(ValueError, match="bridge_config_file.*client_config_file"):
        ZenohConfig.model_validate({"config_file": "z.json5"})
