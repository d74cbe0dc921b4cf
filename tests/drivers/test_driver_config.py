"""The one zenoh config helper: loopback only, no UDP, short lease; deployment files are loaded as written."""

from __future__ import annotations

import json
import os
import socket

import pytest

from drivers.errors import DriverError
from drivers.zenoh_config import check_loopback_only, load_config, loopback_config, open_session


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
