"""What the bridge needs from a robot backend (mock or real): state, start, stop, gripper, end notifications."""

from __future__ import annotations

import abc
import threading
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from drivers.base import GripperCommand, Hand, JointTrajectory
from drivers.errors import DriverError
from drivers.limits import RobotLimits
from drivers.motion import StopProfile, plan_stop


def gripper_command(hand: Hand | str, command: GripperCommand | str) -> tuple[Hand, GripperCommand]:
    """The typed hand and command of a gripper call; DriverError naming the valid values otherwise."""
    try:
        return Hand(hand), GripperCommand(command)
    except ValueError:
        raise DriverError(f"gripper arm {hand!r} / command {command!r}: valid arms "
                          f"{[h.value for h in Hand]}, commands {[c.value for c in GripperCommand]}") from None


def joint_positions(q, names: Sequence[str], what: str) -> np.ndarray:
    """q as a finite float64 (J,) array of joint positions (rad, `names` order), else DriverError naming `what`."""
    expected = f"expected ({len(names)},) finite radians for joints {list(names)}"
    try:
        q = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DriverError(f"{what} is not an array of numbers ({exc}); {expected}") from None
    if q.shape != (len(names),) or not np.all(np.isfinite(q)):
        raise DriverError(f"{what} has shape {q.shape} (finite: {bool(np.all(np.isfinite(q)))}); {expected}")
    return q


def initial_positions(limits: RobotLimits, initial_q, who: str) -> tuple[np.ndarray, list[str]]:
    """`initial_q` (rad, limits order; None = zeros) as a finite (J,) array, and the joints it puts outside their
    position limits; DriverError naming the shape and the joints otherwise."""
    # checked before any clipping: np.clip would broadcast a wrong shape (or a scalar) into a valid-looking one
    q0 = joint_positions(np.zeros(len(limits.names)) if initial_q is None else initial_q, limits.names,
                         f"{who}: initial_q")
    outside = [limits.names[i] for i in np.flatnonzero((q0 < limits.lower) | (q0 > limits.upper))]
    return q0, outside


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


class SafeStop:
    """The safe stop of a simulated reference (q, v, a): planned once, inside the position limits where it can, from
    the velocity the backend says the reference really moves at; then followed to rest, ending with (kind, message).
    """

    def __init__(self, limits: RobotLimits) -> None:
        self.limits = limits
        self.profile: StopProfile | None = None
        self.t_s = 0.0
        self.end = ("stopped", "")

    @property
    def active(self) -> bool:
        """True while stopping."""
        return self.profile is not None

    def begin(self, moving: bool, ref: Sequence[np.ndarray], velocity: Callable[[], np.ndarray], kind: str,
              reason: str) -> float:
        """Plan the stop from ref's q and a with velocity() (the first call wins); seconds to rest (0: not moving)."""
        if self.profile is not None:
            return max(self.profile.duration_s - self.t_s, 0.0)
        if not moving:
            return 0.0
        lim = self.limits
        self.profile = plan_stop(ref[0], velocity(), ref[2], lim.velocity, lim.acceleration, lim.jerk, lim.lower,
                                 lim.upper)
        self.t_s, self.end = 0.0, (kind, reason)
        return self.profile.duration_s

    def advance(self, dt_s: float) -> tuple[list[np.ndarray], tuple[str, str] | None]:
        """The reference [q, v, a] dt_s later, and the end (kind, message) once it is at rest."""
        self.t_s += dt_s
        ref = list(self.profile.at(self.t_s))
        if self.t_s < self.profile.duration_s:
            return ref, None
        self.profile = None
        return ref, self.end


class Backend(abc.ABC):
    """A robot the bridge drives; joint order = limits.names; calls come from several threads.

    Lifecycle (as ros2_control's hardware components): constructed = unconfigured; `open()` = inactive (state
    readable, commands refused); `activate()` = active (commands accepted); `deactivate()` back to inactive;
    `close()` releases it. A stop is accepted in every state.
    """

    def __init__(self, limits: RobotLimits) -> None:
        self.limits = limits
        self._lock = threading.RLock()
        self._ends: list[EndNotice] = []
        self._ends_lock = threading.Lock()          # the end notices alone: the state feed never waits for a motion
        self._active = False
        self._running = threading.Event()           # set while the backend's loop thread runs
        self._thread: threading.Thread | None = None

    @property
    def active(self) -> bool:
        """True while commands (trajectories, gripper) are accepted."""
        return self._active

    def activate(self) -> None:
        """Inactive → active: commands are accepted from now on."""
        self._active = True

    def deactivate(self) -> None:
        """Active → inactive: the state stays readable, new commands are refused (a running one is not stopped)."""
        self._active = False

    def require_active(self, what: str) -> None:
        """Raise DriverError unless the backend is active (`what` names the refused command)."""
        if not self._active:
            raise DriverError(f"{what} refused: the robot backend is inactive (its state is readable; commands "
                              "are accepted once the bridge has activated it)")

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
    def gripper(self, hand: Hand, command: GripperCommand, timeout_s: float, opening_m: float | None = None) -> str:
        """Open/close one hand's gripper (open to opening_m where the hand can); blocks until done; returns
        'open'|'closed'."""

    @property
    def has_parts(self) -> bool:
        """True when the backend reports part poses and contacts (the sim-only keys); False for a robot alone."""
        return False

    def _start_loop(self, target, name: str) -> None:
        """Run `target` (a loop that runs while `_running` is set) on a daemon thread."""
        self._running.set()
        self._thread = threading.Thread(target=target, name=name, daemon=True)
        self._thread.start()

    def _stop_loop(self, timeout_s: float) -> None:
        """End the loop thread (waiting at most timeout_s); idempotent."""
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None

    def _notify_end(self, kind: str, message: str = "") -> None:
        with self._ends_lock:
            self._ends.append(EndNotice(kind, message))

    def take_end(self) -> EndNotice | None:
        """The oldest unreported end of a trajectory, if any."""
        with self._ends_lock:
            return self._ends.pop(0) if self._ends else None
