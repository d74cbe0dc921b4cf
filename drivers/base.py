"""The robot-driver interface: plain data types and the RobotDriver lifecycle every driver implements."""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field

import numpy as np

from drivers.errors import DriverError


class Hand(str, enum.Enum):
    """Which of the Nextage's two hands (grippers); the planner's `Arm` is converted to it by the cell."""

    LEFT = "left"
    RIGHT = "right"


class GripperCommand(str, enum.Enum):
    """The NXO pneumatic hand has no width command: only open or close."""

    OPEN = "open"
    CLOSE = "close"


class ExecutionStatus(str, enum.Enum):
    """How a trajectory execution ended."""

    DONE = "done"              # reached the last sample
    STOPPED = "stopped"        # safe stop (stop command or commanding peer lost)
    FAULT = "fault"            # the robot reported a fault and stopped
    LOST = "lost"              # the bridge disappeared; the robot's state is unknown
    TIMEOUT = "timeout"        # the caller's timeout passed before an end event


@dataclass(frozen=True)
class JointTrajectory:
    """A timed joint trajectory: times (N,) s from start, positions/velocities/accelerations (N, J) in rad, rad/s,
    rad/s^2."""

    joint_names: tuple[str, ...]
    times_s: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "joint_names", tuple(self.joint_names))
        for name in ("times_s", "positions", "velocities", "accelerations"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.float64))
        n, j = len(self.times_s), len(self.joint_names)
        if self.times_s.ndim != 1 or n < 2:
            raise DriverError(f"times_s must be a 1-D array of at least 2 samples, got shape {self.times_s.shape}")
        for name in ("positions", "velocities", "accelerations"):
            if getattr(self, name).shape != (n, j):
                raise DriverError(f"{name} has shape {getattr(self, name).shape}; expected (N, J) = ({n}, {j}) "
                                  f"for {n} times and joints {list(self.joint_names)}")

    @property
    def duration_s(self) -> float:
        """Time of the last sample (s)."""
        return float(self.times_s[-1] - self.times_s[0])


@dataclass(frozen=True)
class RobotState:
    """Measured robot state: positions (rad) and velocities (rad/s) per joint, gripper states, stamp in ns
    (time.time_ns)."""

    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    grippers: dict[str, str] = field(default_factory=dict)
    stamp_ns: int = 0
    executing: str | None = None

    def position_of(self, names: list[str] | tuple[str, ...]) -> np.ndarray:
        """Positions (rad) of the given joints, in the given order."""
        index = {n: i for i, n in enumerate(self.names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise DriverError(f"joints {missing} are not in the state; known joints: {list(self.names)}")
        return self.positions[[index[n] for n in names]]


@dataclass(frozen=True)
class ExecutionReport:
    """The outcome of one trajectory: status, the bridge's message, and the last seen state."""

    trajectory_id: str
    status: ExecutionStatus
    message: str = ""
    duration_s: float = 0.0         # planned duration
    elapsed_s: float = 0.0          # wall time from accepted to the end event
    final_state: RobotState | None = None

    @property
    def ok(self) -> bool:
        """True when the trajectory ran to its end."""
        return self.status is ExecutionStatus.DONE


class ExecutionHandle(abc.ABC):
    """A running trajectory: wait for its report, or stop it."""

    trajectory_id: str

    @abc.abstractmethod
    def done(self) -> bool:
        """True once an end event (done/stopped/fault/lost) was received."""

    @abc.abstractmethod
    def wait(self, timeout_s: float) -> ExecutionReport:
        """Block up to timeout_s for the end; a TIMEOUT report if it did not come (the motion is not stopped)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Ask for a safe stop of this trajectory."""


class RobotDriver(abc.ABC):
    """One robot behind one interface; connect() does I/O, the constructor never does. Use as a context manager."""

    @abc.abstractmethod
    def connect(self, timeout_s: float = 5.0) -> None:
        """Reach the robot; raise DriverError if it is not there within timeout_s."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Release the connection; idempotent."""

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool:
        """True while the robot is reachable."""

    @abc.abstractmethod
    def state(self) -> RobotState:
        """The latest joint state; DriverError if there is none recent enough."""

    @abc.abstractmethod
    def execute_async(self, trajectory: JointTrajectory) -> ExecutionHandle:
        """Send a trajectory; returns once it is accepted, raises TrajectoryRejected with every reason otherwise."""

    def execute(self, trajectory: JointTrajectory, timeout_s: float | None = None) -> ExecutionReport:
        """Run a trajectory to its end and report; timeout defaults to its duration + 5 s."""
        handle = self.execute_async(trajectory)
        return handle.wait(trajectory.duration_s + 5.0 if timeout_s is None else timeout_s)

    @abc.abstractmethod
    def gripper(self, arm: Hand | str, command: GripperCommand | str, timeout_s: float = 5.0,
                opening_m: float | None = None, while_moving: bool = False) -> str:
        """Open or close one gripper (open to opening_m m where the hand can); its new state ('open'/'closed')
        once done.

        Refused while an arm moves unless while_moving (then only the owner of the running trajectory may)."""

    @abc.abstractmethod
    def stop(self, timeout_s: float = 2.0) -> None:
        """Safe stop of whatever is running (a no-op when idle)."""

    def __enter__(self) -> "RobotDriver":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()
