"""The one place zenoh session configs are made: peer mode, loopback TCP, no scouting, short lease."""

from __future__ import annotations

import json
import logging
import os
import sys
import threading
from pathlib import Path

import zenoh

from drivers.errors import DriverError

log = logging.getLogger(__name__)

DEFAULT_LEASE_MS = 1000          # ~1 s: a frozen peer is declared dead after about this long
LOOPBACK_PREFIX = "tcp/127.0.0.1:"
MAX_MESSAGE_BYTES = 8 * 1024 * 1024      # largest zenoh message accepted (command payloads are capped lower)


def endpoint(port: int, host: str = "127.0.0.1") -> str:
    """A zenoh TCP endpoint string for host:port."""
    if not 0 <= int(port) <= 65535:
        raise DriverError(f"port {port} is out of range; valid ports are 0..65535")
    return f"tcp/{host}:{int(port)}"


def _check_endpoints(kind: str, endpoints: list[str], allow_non_loopback: bool) -> None:
    for e in endpoints:
        if not isinstance(e, str) or not e.startswith("tcp/"):
            raise DriverError(f"{kind} endpoint {e!r} is not a TCP endpoint; expected e.g. 'tcp/127.0.0.1:7447'")
        if not allow_non_loopback and not e.startswith(LOOPBACK_PREFIX):
            raise DriverError(f"{kind} endpoint {e!r} is not on loopback; the default config only allows "
                              f"'{LOOPBACK_PREFIX}PORT' (pass a deployment config file to use other interfaces)")


def loopback_config(listen: list[str] | tuple[str, ...] = (), connect: list[str] | tuple[str, ...] = (),
                    lease_ms: int = DEFAULT_LEASE_MS, allow_non_loopback: bool = False) -> zenoh.Config:
    """A peer-mode config with explicit loopback endpoints, multicast scouting and gossip off, and a short lease."""
    listen, connect = list(listen), list(connect)
    _check_endpoints("listen", listen, allow_non_loopback)
    _check_endpoints("connect", connect, allow_non_loopback)
    if lease_ms <= 0:
        raise DriverError(f"lease_ms={lease_ms} must be a positive number of milliseconds (default {DEFAULT_LEASE_MS})")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # listen must be set even when empty: zenoh's default listens on tcp/[::]:0, i.e. every interface
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    # zenoh drops larger messages itself: they never reach (or cost) our callbacks
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    return conf


def load_config(path: str | Path) -> zenoh.Config:
    """A deployment's own zenoh config file (JSON5: TLS, user/password, ACL), as written (see session_config)."""
    p = Path(path)
    if not p.is_file():
        raise DriverError(f"zenoh config file {p} does not exist; pass an existing JSON5 zenoh config file")
    try:
        return zenoh.Config.from_file(str(p))
    except Exception as exc:  # zenoh raises its own ZError type
        raise DriverError(f"zenoh config file {p} could not be parsed: {exc}") from exc


def _leaves(tree: object, prefix: str = "") -> dict[str, object]:
    if isinstance(tree, dict) and tree:
        out: dict[str, object] = {}
        for k, v in tree.items():
            out.update(_leaves(v, f"{prefix}/{k}" if prefix else k))
        return out
    return {prefix: tree}


def session_config(listen: list[str] | tuple[str, ...] = (), connect: list[str] | tuple[str, ...] = (),
                   lease_ms: int = DEFAULT_LEASE_MS, config_file: str | Path | None = None) -> zenoh.Config:
    """The safe defaults (these endpoints, scouting and gossip off, short lease) with a deployment file on top.

    Only the settings the file changes from zenoh's own defaults are merged, so a file holding just an
    `access_control` or `transport/link/tls` block keeps every loopback safeguard. A warning line is logged
    whenever the result listens beyond loopback or enables scouting.
    """
    conf = loopback_config(listen, connect, lease_ms, allow_non_loopback=config_file is not None)
    if config_file is None:
        return conf
    defaults = _leaves(json.loads(str(zenoh.Config())))
    missing = object()
    for key, value in _leaves(json.loads(str(load_config(config_file)))).items():
        if defaults.get(key, missing) != value:
            try:
                conf.insert_json5(key, json.dumps(value))
            except Exception as exc:  # zenoh raises its own error types
                raise DriverError(f"zenoh config file {config_file}: {key} = {value!r} cannot be set: {exc}") from exc
    for problem in exposure(conf):
        log.warning("zenoh config %s: %s", config_file, problem)
    return conf


def exposure(conf: zenoh.Config) -> list[str]:
    """How a config reaches beyond loopback: non-loopback listen endpoints, scouting or gossip on (empty: it
    does not)."""
    out = []
    listen = [e for e in _endpoints_of(conf, "listen/endpoints") if not e.startswith(LOOPBACK_PREFIX)]
    if listen or json.loads(conf.get_json("listen/endpoints")) is None:
        out.append(f"listens beyond loopback on {listen or 'every interface (listen/endpoints unset)'}")
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if json.loads(conf.get_json(key)) is not False:
            out.append(f"{key} is {conf.get_json(key)} (other hosts may discover this session)")
    return out


def _endpoints_of(conf: zenoh.Config, key: str) -> list[str]:
    eps = json.loads(conf.get_json(key))
    if isinstance(eps, dict):          # zenoh allows per-mode lists {"peer": [...], "router": [...]}
        eps = eps.get("peer", [])
    return list(eps or [])


def check_loopback_only(conf: zenoh.Config) -> None:
    """Raise DriverError unless conf is peer mode with scouting/gossip off and loopback-only endpoints."""
    problems = []
    if json.loads(conf.get_json("mode")) != "peer":
        problems.append(f"mode is {conf.get_json('mode')}, expected \"peer\"")
    for key in ("scouting/multicast/enabled", "scouting/gossip/enabled"):
        if json.loads(conf.get_json(key)) is not False:
            problems.append(f"{key} is {conf.get_json(key)}, expected false")
    for key in ("listen/endpoints", "connect/endpoints"):
        bad = [e for e in _endpoints_of(conf, key) if not e.startswith(LOOPBACK_PREFIX)]
        if bad:
            problems.append(f"{key} has non-loopback endpoints {bad}")
    if json.loads(conf.get_json("listen/endpoints")) is None:
        problems.append("listen/endpoints is unset (zenoh would listen on every interface)")
    if problems:
        raise DriverError("zenoh config is not loopback-only: " + "; ".join(problems))


def open_session(conf: zenoh.Config, require_loopback: bool = True) -> zenoh.Session:
    """Open a zenoh session; by default refuse configs that could leave the loopback interface."""
    if require_loopback:
        check_loopback_only(conf)
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise DriverError(f"could not open zenoh session: {exc} (is the listen port already in use?)") from exc


def exit_process(code: int) -> int:
    """End a command with `code`: at once, if a zenoh close still waits for a frozen peer; else return code.

    zenoh's own exit handler waits up to 1 s per runtime for such a close, so a command would linger after it
    already gave up on the peer. Only stdio and logging are flushed before os._exit; call this last.
    """
    if not any(t.is_alive() for t in _stuck_closes):
        return code
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # closed or broken: nothing more can be written anyway
            pass
    os._exit(code)


_stuck_closes: list[threading.Thread] = []      # closes that outlived their timeout (see exit_process)
CLOSE_TIMEOUT_S = 0.3             # how long closing a session may wait for its peers


def close_session(session: zenoh.Session, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
    """Close a session, waiting at most timeout_s; True if it closed in time.

    zenoh waits up to 10 s for a frozen peer when closing its links; the rest of the close then finishes in the
    background (the session is unusable either way).
    """
    errors: list[Exception] = []

    def close() -> None:
        try:
            session.close()
        except Exception as exc:  # zenoh raises its own error types
            errors.append(exc)

    t = threading.Thread(target=close, name="zenoh-close", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        log.warning("zenoh session close still waits for a peer after %.1f s; continuing without it", timeout_s)
        _stuck_closes.append(t)
        return False
    if errors:
        log.warning("zenoh session close: %s", errors[0])
    return not errors


def teardown(session: zenoh.Session | None, entities: list | tuple = (), timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
    """Undeclare `entities` (last declared first), then close `session` (bounded); True if it closed in time.

    Every step is guarded: an entity already gone with its session, or a session whose close fails, never keeps
    the rest from being released.
    """
    for e in reversed(list(entities)):
        try:
            e.undeclare()
        except Exception as exc:  # zenoh raises its own error types; the session may be closing already
            log.debug("undeclare %r: %s", e, exc)
    return True if session is None else close_session(session, timeout_s)
