"""Robot kinematics: the pinocchio model of the Nextage with a TCP frame per arm, FK and frame Jacobians.

`RobotModel` is immutable after construction; per-query pinocchio `Data` comes from `new_data()` and belongs to
the caller. Configurations `q` are full pinocchio vectors (`nq` = 15 for the Nextage) unless a name says
otherwise; `arm_q(arm, q)` / `with_arm_q(arm, q, q_arm)` convert to and from the 6 joints of one arm.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from planner.checks import check_configuration
from planner.errors import PlannerError
from planner.gripper import GripperSpec


class Arm(str, enum.Enum):
    """An arm of a dual-arm robot."""

    RIGHT = "right"
    LEFT = "left"

    @classmethod
    def parse(cls, value: "str | Arm") -> "Arm":
        """An `Arm` from its name; the error lists the valid names."""
        try:
            return cls(value)
        except ValueError:
            raise PlannerError(f"unknown arm {value!r}; valid arms: {[a.value for a in cls]}") from None


@dataclass(frozen=True)
class ArmSpec:
    """Which joints make up an arm (base to tip) and the link its gripper is mounted on."""

    joint_names: tuple[str, ...]
    tip_link: str
    torso_joint: str | None = None


NEXTAGE_ARMS = {
    Arm.RIGHT: ArmSpec(tuple(f"RARM_JOINT{i}" for i in range(6)), "RARM_JOINT5_Link", "CHEST_JOINT0"),
    Arm.LEFT: ArmSpec(tuple(f"LARM_JOINT{i}" for i in range(6)), "LARM_JOINT5_Link", "CHEST_JOINT0"),
}

# the Nextage's factory goInitial pose (deg by joint name; torso and head at 0)
NEXTAGE_GO_INITIAL_DEG = {
    **{f"RARM_JOINT{i}": v for i, v in enumerate([-0.6, 0, -100, 15.2, 9.4, 3.2])},
    **{f"LARM_JOINT{i}": v for i, v in enumerate([0.6, 0, -100, -15.2, 9.4, -3.2])},
}


class RobotModel:
    """Pinocchio model of the robot plus one TCP frame per arm (named e.g. `right_tcp`)."""

    def __init__(self, urdf: str | Path, gripper: GripperSpec, arms: dict[Arm, ArmSpec] | None = None):
        urdf = Path(urdf)
        if not urdf.is_file():
            raise PlannerError(f"robot URDF {urdf} does not exist")
        try:
            self.model = pin.buildModelFromUrdf(str(urdf))
        except Exception as exc:  # pinocchio raises plain RuntimeError/ValueError
            raise PlannerError(f"pinocchio cannot load URDF {urdf}: {exc}") from exc
        self.urdf_path = urdf
        self.gripper = gripper
        self.arms = dict(arms or NEXTAGE_ARMS)
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]
        self._q_index = {name: self.model.idx_qs[self.model.getJointId(name)] for name in self.joint_names}
        self.tcp_frame: dict[Arm, int] = {}
        self.tip_joint: dict[Arm, int] = {}
        self.arm_indices: dict[Arm, np.ndarray] = {}
        for arm, spec in self.arms.items():
            missing = [j for j in spec.joint_names if j not in self._q_index]
            if missing or not self.model.existFrame(spec.tip_link):
                raise PlannerError(
                    f"arm {arm.value}: joints {missing} / tip link {spec.tip_link!r} not in {urdf}; "
                    f"joints there: {self.joint_names}"
                )
            tip = self.model.frames[self.model.getFrameId(spec.tip_link)]
            X = pin.SE3(gripper.X_J5G)
            fid = self.model.addFrame(
                pin.Frame(f"{arm.value}_tcp", tip.parentJoint, self.model.getFrameId(spec.tip_link),
                          tip.placement * X, pin.FrameType.OP_FRAME)
            )
            self.tcp_frame[arm] = fid
            self.tip_joint[arm] = tip.parentJoint
            self.arm_indices[arm] = np.array([self._q_index[j] for j in spec.joint_names])
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        self.velocity_limit = self.model.velocityLimit.copy()

    # -- configurations -------------------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        return self.model.nq

    def new_data(self) -> pin.Data:
        """A fresh per-query workspace."""
        return self.model.createData()

    def q_index(self, joint: str) -> int:
        """Index of a joint in the full configuration vector."""
        try:
            return self._q_index[joint]
        except KeyError:
            raise PlannerError(f"unknown joint {joint!r}; valid joints: {self.joint_names}") from None

    def q_from_named(self, values: dict[str, float], base: np.ndarray | None = None) -> np.ndarray:
        """A full configuration from joint-name → angle [rad]; unnamed joints keep `base` (default zero)."""
        q = np.zeros(self.nq) if base is None else np.array(base, dtype=float)
        for name, value in values.items():
            q[self.q_index(name)] = float(value)
        return q

    def arm_q(self, arm: Arm, q: np.ndarray) -> np.ndarray:
        """The arm's 6 joint angles out of a full configuration."""
        return np.asarray(q)[..., self.arm_indices[arm]]

    def with_arm_q(self, arm: Arm, q: np.ndarray, q_arm: np.ndarray) -> np.ndarray:
        """A copy of `q` with the arm's joints replaced by `q_arm`."""
        out = np.array(q, dtype=float)
        out[..., self.arm_indices[arm]] = q_arm
        return out

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether a full configuration lies inside the position limits."""
        q = np.asarray(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    # -- kinematics -----------------------------------------------------------------------------------------
    def fk_tcp(self, arm: Arm, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """TCP pose X_WG (4x4) of an arm at full configuration `q`."""
        arm = Arm.parse(arm)
        data = data or self.new_data()
        q = self._checked_q(q)
        pin.forwardKinematics(self.model, data, q)
        return pin.updateFramePlacement(self.model, data, self.tcp_frame[arm]).homogeneous.copy()

    def fk_frame(self, frame: str, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """Pose X_WF of a named frame (link, joint or TCP) at full configuration `q`."""
        if not self.model.existFrame(frame):
            raise PlannerError(f"unknown frame {frame!r}")
        data = data or self.new_data()
        pin.forwardKinematics(self.model, data, self._checked_q(q))
        return pin.updateFramePlacement(self.model, data, self.model.getFrameId(frame)).homogeneous.copy()

    def tcp_jacobian(self, arm: Arm, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """6×nq TCP Jacobian in the world-aligned frame at the TCP (linear rows first)."""
        data = data or self.new_data()
        return pin.computeFrameJacobian(
            self.model, data, self._checked_q(q), self.tcp_frame[arm], pin.LOCAL_WORLD_ALIGNED
        )

    def _checked_q(self, q: np.ndarray) -> np.ndarray:
        return check_configuration(q, self.joint_names, "configuration")
