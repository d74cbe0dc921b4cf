"""The mock's parts: rigid bodies that follow a hand closed on them and stay exactly where they are let go.

No physics: a closing hand takes the part whose bounding box (part frame, grown by GRAB_MARGIN_M) holds its TCP
and keeps the pose it had in the hand, also from the other hand (a hand-over: the part then follows the hand that
still holds it); opening lets it go in place. Enough for the closed loop to be tested
without physics (a nudge fault moves a part on the table, or shifts it in the hand that holds it).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import trimesh
from scipy.spatial.transform import Rotation

from drivers.backends.sim.world import SimWorld
from drivers.errors import DriverError

GRAB_MARGIN_M = 0.005


class KinematicParts:
    """Part poses X_WP for a kinematic robot given in `joint_names` order (rad)."""

    def __init__(self, world: SimWorld, joint_names: tuple[str, ...]) -> None:
        try:
            self.model = pin.buildModelFromUrdf(str(world.urdf))
        except Exception as exc:  # pinocchio raises ValueError/RuntimeError with its parser message
            raise DriverError(f"mock parts: cannot read the URDF {world.urdf}: {exc}") from exc
        self.data = self.model.createData()
        missing = [n for n in joint_names if not self.model.existJointName(n)]
        if missing:
            raise DriverError(f"mock parts: joints {missing} are not in {world.urdf}")
        self._q_index = np.array([self.model.joints[self.model.getJointId(n)].idx_q for n in joint_names])
        self._frames = {}
        for arm, link in world.hands.items():
            if not self.model.existFrame(link):
                raise DriverError(f"mock parts: hands.{arm} = {link!r} is not a link of {world.urdf}")
            self._frames[arm] = self.model.getFrameId(link)
        self.X_LG = np.asarray(world.gripper.X_LG, dtype=float)
        self.poses = {p.name: np.asarray(p.X_WP, dtype=float) for p in world.parts}
        self._bounds = {}
        for p in world.parts:
            mesh = trimesh.load(p.mesh, force="mesh")
            self._bounds[p.name] = np.asarray(mesh.bounds) * p.scale
        self.held: dict[str, tuple[str, np.ndarray]] = {}      # arm -> (part, X_GP)

    def tcp(self, arm: str, q: np.ndarray) -> np.ndarray:
        """X_WG of a hand at joint positions q (joint_names order)."""
        qq = pin.neutral(self.model)
        qq[self._q_index] = q
        pin.forwardKinematics(self.model, self.data, qq)
        return pin.updateFramePlacement(self.model, self.data, self._frames[arm]).homogeneous @ self.X_LG

    def follow(self, q: np.ndarray) -> None:
        """Move the held parts with their hands."""
        for arm, (part, X_GP) in self.held.items():
            self.poses[part] = self.tcp(arm, q) @ X_GP

    def grip(self, arm: str, q: np.ndarray) -> str | None:
        """A hand closed: it takes the part around its TCP, if any; the part's name."""
        X_WG = self.tcp(arm, q)
        for name, X_WP in self.poses.items():
            lo, hi = self._bounds[name]
            p_P = (np.linalg.inv(X_WP) @ np.append(X_WG[:3, 3], 1.0))[:3]
            if np.all(p_P >= lo - GRAB_MARGIN_M) and np.all(p_P <= hi + GRAB_MARGIN_M):
                self.held[arm] = (name, np.linalg.inv(X_WG) @ X_WP)
                return name
        return None

    def release(self, arm: str) -> None:
        """A hand opened: its part stays where it is."""
        self.held.pop(arm, None)

    def nudge(self, part: str, xyz_m, yaw_deg: float) -> None:
        """Move a part by xyz_m (W) and yaw_deg about its own z; a held part shifts in its hand."""
        if part not in self.poses:
            raise DriverError(f"nudge part {part!r} is unknown; valid: {sorted(self.poses)}")
        X0 = self.poses[part]
        X = X0.copy()
        X[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix() @ X[:3, :3]
        X[:3, 3] += np.asarray(xyz_m, dtype=float)
        self.poses[part] = X
        for arm, (held, X_GP) in list(self.held.items()):
            if held == part:
                X_WG = X0 @ np.linalg.inv(X_GP)          # the hand's pose, unchanged
                self.held[arm] = (part, np.linalg.inv(X_WG) @ X)
