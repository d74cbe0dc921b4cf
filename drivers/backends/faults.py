"""Fault switches (test-only), an optional backend interface: the mock and the sim offer it, the real robot not.

The bridge serves the `robot/fault` key and `--fault` only for a backend that is a `FaultSwitches`. A backend
states which switches it has (`check_faults`) and reacts to a change (`faults_changed`); the bookkeeping — the
active set, the one-shot rejection, the command delay, dropped state feedback — is here once.
"""

from __future__ import annotations

import abc
import threading

from drivers.messages import FaultMsg


class FaultSwitches(abc.ABC):
    """Fault injection for a test backend; call `_init_faults()` in the backend's constructor."""

    _lock: threading.RLock
    robot_words = "the robot"            # how a refusal names this robot

    def _init_faults(self) -> None:
        self._faults = FaultMsg()

    @abc.abstractmethod
    def check_faults(self, msg: FaultMsg) -> None:
        """Raise DriverError naming a switch this backend does not have, or an unknown joint/part (under _lock)."""

    def faults_changed(self, msg: FaultMsg) -> None:
        """React to the switches just set by `msg` (under _lock); nothing by default."""

    def set_faults(self, msg: FaultMsg) -> dict:
        """Apply fault switches (clear first when msg.clear); returns the active set."""
        with self._lock:
            self.check_faults(msg)
            cur = FaultMsg() if msg.clear else self._faults
            upd = {k: getattr(msg, k) for k, v in msg.model_dump(exclude={"version", "clear"}).items() if v is not None}
            self._faults = cur.model_copy(update=upd)
            self.faults_changed(msg)
            return self.active_faults()

    def active_faults(self) -> dict:
        """The fault switches in force, without unset ones."""
        with self._lock:
            return {k: v for k, v in self._faults.model_dump(exclude={"version", "clear"}).items()
                    if v not in (None, False)}

    @property
    def feedback_ok(self) -> bool:
        """False while the drop_state switch is on (the bridge then publishes no joint states)."""
        return not self._faults.drop_state

    def consume_rejection(self) -> str | None:
        """The reason to refuse the next command once (reject_next), or None."""
        with self._lock:
            if self._faults.reject_next:
                self._faults = self._faults.model_copy(update={"reject_next": None})
                return f"fault injection: {self.robot_words} refuses this command (reject_next)"
        return None

    @property
    def command_delay_s(self) -> float:
        """Extra latency (s) before a command is acted on (delay_s)."""
        return float(self._faults.delay_s or 0.0)
