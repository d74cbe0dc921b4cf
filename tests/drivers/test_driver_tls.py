"""A bridge and a client over zenoh TLS on loopback, with a CA and a certificate made by openssl in the test."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from drivers.client import ZenohRobotDriver
from drivers.errors import DriverError

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def _openssl(*args: str, cwd) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _certificates(d) -> None:
    """ca.pem, and bridge.pem/bridge.key signed by it for IP 127.0.0.1."""
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=test-ca", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "bridge.key", "-out", "bridge.csr",
             "-subj", "/CN=127.0.0.1", cwd=d)
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                               "extendedKeyUsage=serverAuth\n")
    _openssl("x509", "-req", "-in", "bridge.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", "bridge.pem", "-days", "2", "-extfile", "ext.cnf", cwd=d)


@pytest.mark.slow
def test_a_client_reaches_a_bridge_over_tls_only_with_the_right_ca(tmp_path, limits, h):
    from drivers.backends.mock import MockBackend
    from drivers.bridge import Bridge, BridgeConfig

    _certificates(tmp_path)
    endpoint = f"tls/127.0.0.1:{h.free_port()}"
    tls = {"listen_certificate": str(tmp_path / "bridge.pem"), "listen_private_key": str(tmp_path / "bridge.key")}
    (tmp_path / "bridge.json5").write_text(json.dumps({"listen": {"endpoints": [endpoint]},
                                                       "transport": {"link": {"tls": tls}}}))
    (tmp_path / "client.json5").write_text(json.dumps({"connect": {"endpoints": [endpoint]}, "transport": {"link": {
        "tls": {"root_ca_certificate": str(tmp_path / "ca.pem")}}}}))
    # a CA that did not sign the bridge's certificate
    other = tmp_path / "other"
    other.mkdir()
    _certificates(other)
    (tmp_path / "wrong_ca.json5").write_text(json.dumps({"connect": {"endpoints": [endpoint]}, "transport": {"link": {
        "tls": {"root_ca_certificate": str(other / "ca.pem")}}}}))

    cfg = BridgeConfig(cell_id="tls", zenoh_config_file=str(tmp_path / "bridge.json5"))
    with Bridge(cfg, limits, MockBackend(limits, initial_q=h.INIT_Q)):
        with ZenohRobotDriver("tls", zenoh_config_file=str(tmp_path / "client.json5")) as drv:
            assert drv.state().positions == pytest.approx(h.INIT_Q)
        with pytest.raises(DriverError):
            ZenohRobotDriver("tls", zenoh_config_file=str(tmp_path / "wrong_ca.json5")).connect(timeout_s=2.0)
