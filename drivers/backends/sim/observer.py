"""A zenoh client of the sim-only keys: the parts' true poses and contact events (for the camera, tests, logs)."""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from drivers import messages as m
from drivers.errors import DriverError
from drivers.keys import RobotKeys
from drivers.zenoh_config import DEFAULT_LEASE_MS, open_session, session_config, teardown


class SimObserver:
    """Reads robot/sim/parts (query) and collects robot/sim/contacts; a context manager owning one session."""

    def __init__(self, cell_id: str, connect: list[str] | None = None, zenoh_config_file: str | None = None,
                 lease_ms: int = DEFAULT_LEASE_MS, max_contacts: int = 10_000) -> None:
        self.keys = RobotKeys(cell_id)
        self.connect_to, self.zenoh_config_file, self.lease_ms = list(connect or []), zenoh_config_file, lease_ms
        self.max_contacts = max_contacts
        self.contacts: list[m.SimContactMsg] = []
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._sub = None

    def open(self) -> "SimObserver":
        """Open the session and subscribe to contact events."""
        conf = session_config([], self.connect_to, self.lease_ms, self.zenoh_config_file)   # the client's rule
        self._session = open_session(conf, require_loopback=self.zenoh_config_file is None)
        self._sub = self._session.declare_subscriber(self.keys.sim_contacts, self._on_contact)
        return self

    def close(self) -> None:
        """Undeclare and close; idempotent."""
        teardown(self._session, [self._sub] if self._sub is not None else [])
        self._session = self._sub = None

    def __enter__(self) -> "SimObserver":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_contact(self, sample: zenoh.Sample) -> None:
        try:
            msg = m.decode(m.SimContactMsg, sample.payload.to_bytes())
        except DriverError:
            return
        with self._lock:
            if len(self.contacts) < self.max_contacts:
                self.contacts.append(msg)

    def part_poses(self, timeout_s: float = 10.0) -> tuple[dict[str, np.ndarray], float]:
        """The parts' true X_WP (4x4, W) and the sim time (s); DriverError when the sim does not answer."""
        msg = self.parts_msg(timeout_s)
        return {n: np.asarray(X, dtype=float) for n, X in msg.poses.items()}, msg.sim_time_s

    def parts_msg(self, timeout_s: float = 10.0) -> m.SimPartsMsg:
        """The latest SimPartsMsg (poses, sim time, busy sim/wall seconds)."""
        if self._session is None:
            raise DriverError("SimObserver is not open; use it as a context manager")
        for reply in self._session.get(self.keys.sim_parts, timeout=timeout_s):
            if reply.ok is not None:
                return m.decode(m.SimPartsMsg, reply.ok.payload.to_bytes())
        raise DriverError(f"no reply on {self.keys.sim_parts} within {timeout_s} s: is the bridge running with "
                          "--backend sim?")

    def fault(self, msg: m.FaultMsg, timeout_s: float = 5.0) -> m.FaultReply:
        """Test-only: set fault switches on robot/fault (the bridge must serve it)."""
        if self._session is None:
            raise DriverError("SimObserver is not open; use it as a context manager")
        for reply in self._session.get(self.keys.fault, payload=m.encode(msg), timeout=timeout_s):
            if reply.ok is not None:
                return m.decode(m.FaultReply, reply.ok.payload.to_bytes())
        raise DriverError(f"no reply on {self.keys.fault} within {timeout_s} s: was the bridge started with "
                          "--enable-fault-key?")
