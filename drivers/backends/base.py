"""What the bridge needs from a robot backend (mock or real): state, start, stop, gripper, end notifications."""

from __future__ import annotations

import abc
import threading
from dataclasses import dataclass, field

import numpy as np

from drivers.base import JointTrajectory
from drivers.limits import RobotLimits


@dataclass
class BackendState:
    """Robot state in controller order: q (rad), v (rad/s), a (rad/s^2), gripper states, UNIX stamp (ns)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    grippers: dict[str, str] = field(default_factory=dict)
    stamp_ns: int = 0


@dataclass(frozen=True)
class EndNotice:
    """How the running trajectory ended: kind 'done' | 'stopped' | 'fault', with a reason."""

    kind: str
    message: str = ""


class Backend(abc.ABC):
    """A robot the bridge drives; joint order = limits.names; calls come from several threads."""

    def __init__(self, limits: RobotLimits) -> None:
        self.limits = limits
        self._lock = threading.RLock()
        self._ends: list[EndNotice] = []

    @property
    def names(self) -> tuple[str, ...]:
        """Joint names in controller order."""
        return self.limits.names

    @abc.abstractmethod
    def open(self) -> None:
        """Connect to / start the robot."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the robot; idempotent."""

    @abc.abstractmethod
    def state(self) -> BackendState:
        """Current state (used for validation even when feedback publishing is suppressed)."""

    @property
    def feedback_ok(self) -> bool:
        """False while state feedback is lost (the bridge then publishes no joint states)."""
        return True

    @abc.abstractmethod
    def start(self, traj: JointTrajectory) -> None:
        """Begin executing a validated trajectory over all joints (non-blocking)."""

    @abc.abstractmethod
    def progress_s(self) -> float:
        """Time into the running trajectory (s)."""

    @abc.abstractmethod
    def stop(self, reason: str) -> float:
        """Begin a safe stop of the running trajectory; returns the predicted stop duration (s), 0 when idle."""

    @abc.abstractmethod
    def gripper(self, arm: str, command: str, timeout_s: float, opening_m: float | None = None) -> str:
        """Open/close gripper 'left'|'right' (open to opening_m where the hand can); blocks until done; returns
        'open'|'closed'."""

    def consume_rejection(self) -> str | None:
        """A reason to refuse the next command (fault injection), or None."""
        return None

    @property
    def command_delay_s(self) -> float:
        """Extra latency before a command is acted on (fault injection)."""
        return 0.0

    def _notify_end(self, kind: str, message: str = "") -> None:
        with self._lock:
            self._ends.append(EndNotice(kind, message))

    def take_end(self) -> EndNotice | None:
        """The oldest unreported end of a trajectory, if any."""
        with self._lock:
            return self._ends.pop(0) if self._ends else None
