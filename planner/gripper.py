"""Parallel two-finger gripper: parameters, TCP frame and collision boxes.

Frames. `G` is the tool centre point (TCP) frame, centred between the two fingertip pads:
  z_G  approach direction (from the palm towards the fingertips),
  y_G  closing axis (the fingers move along ±y_G),
  x_G  = y_G × z_G.
On the Nextage the hand hangs off `*ARM_JOINT5_Link`: approach is −x of J5 and closing ±y of J5, so
x_G = +z_J5 (see `X_J5G`).

A grasp `{p0, p1, R}` (paper notation) maps to the pose X_PG with origin (p0 + p1) / 2, y_G along p1 − p0,
rotation R. The real NXO hand's stroke is not published; every size here is a cell-file parameter.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from planner.errors import PlannerError


class HandOpening(str, enum.Enum):
    """How far the hand opens to approach and to let go of a grasp."""

    GRASP_WIDTH = "grasp_width"    # to the grasp width plus `open_margin_m` (capped by the stroke)
    FULL_STROKE = "full_stroke"    # always to `max_opening_m` (a hand without position control)


@dataclass(frozen=True)
class GripperSpec:
    """Sizes of a parallel gripper, all in metres."""

    max_opening_m: float = 0.085
    min_opening_m: float = 0.0
    finger_length_m: float = 0.040
    finger_width_m: float = 0.015       # along x_G
    finger_thickness_m: float = 0.008   # along y_G (closing)
    pad_length_m: float = 0.015         # contact pad at the fingertip, along z_G
    palm_depth_m: float = 0.097         # along z_G
    palm_width_m: float = 0.110         # along y_G
    palm_height_m: float = 0.088        # along x_G
    mount_offset_m: float = 0.065       # hand mount distance from the J5 origin along the approach axis
    open_margin_m: float = 0.010        # extra opening beyond the object width when approaching
    opening: HandOpening = HandOpening.GRASP_WIDTH

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "opening", HandOpening(self.opening))
        except ValueError:
            raise PlannerError(f"gripper.opening = {self.opening!r}: must be one of "
                               f"{[m.value for m in HandOpening]}") from None
        for name, value in self.__dict__.items():
            if name == "opening":
                continue
            if not np.isfinite(value) or value < 0:
                raise PlannerError(f"gripper.{name} = {value!r}: must be a finite length >= 0 m")
        if self.max_opening_m <= self.min_opening_m:
            raise PlannerError(
                f"gripper.max_opening_m = {self.max_opening_m} must exceed min_opening_m = {self.min_opening_m}"
            )
        if self.pad_length_m > self.finger_length_m:
            raise PlannerError(
                f"gripper.pad_length_m = {self.pad_length_m} must not exceed finger_length_m = {self.finger_length_m}"
            )

    def approach_opening_m(self, width_m):
        """Jaw opening (m) to approach and to let go of grasp width(s) `width_m`, per `opening`."""
        width = np.asarray(width_m, dtype=float)
        if self.opening is HandOpening.FULL_STROKE:
            out = np.full_like(width, self.max_opening_m)
        else:
            out = np.minimum(width + self.open_margin_m, self.max_opening_m)
        return float(out) if out.ndim == 0 else out

    def closing_openings_m(self, width_m: np.ndarray, opening_m: np.ndarray) -> np.ndarray:
        """(K, N) jaw openings from `opening_m` down to `width_m`, at most 1.8 finger thicknesses apart: finger
        boxes at these openings cover the volume each finger sweeps while closing onto (or opening from) a grasp."""
        width, opening = np.asarray(width_m, float), np.asarray(opening_m, float)
        k = int(np.ceil(np.max(opening - width, initial=0.0) / (1.8 * self.finger_thickness_m))) + 1
        s = np.linspace(0.0, 1.0, max(k, 2))[:, None]
        return opening[None, :] + s * (width - opening)[None, :]

    @property
    def tcp_depth_m(self) -> float:
        """Distance from the palm face to the TCP along z_G (the TCP sits in the middle of the pads)."""
        return self.finger_length_m - self.pad_length_m / 2.0

    @property
    def X_J5G(self) -> np.ndarray:
        """TCP frame in the `*ARM_JOINT5_Link` frame (4x4)."""
        X = np.eye(4)
        # columns: x_G = +z_J5, y_G = +y_J5, z_G = -x_J5
        X[:3, :3] = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
        X[0, 3] = -(self.mount_offset_m + self.palm_depth_m + self.tcp_depth_m)
        return X

    def boxes(self, opening_m: float) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Collision boxes `(name, X_GB, size_xyz)` of palm and fingers in the TCP frame, jaws at `opening_m`."""
        if not (np.isfinite(opening_m) and 0.0 <= opening_m <= self.max_opening_m + 1e-9):
            raise PlannerError(
                f"gripper opening {opening_m!r} m is outside the stroke [0, {self.max_opening_m}] m"
            )
        boxes = []
        palm = np.eye(4)
        palm[2, 3] = -self.tcp_depth_m - self.palm_depth_m / 2.0
        boxes.append(("palm", palm, np.array([self.palm_height_m, self.palm_width_m, self.palm_depth_m])))
        finger_z = -self.tcp_depth_m + self.finger_length_m / 2.0
        for name, sign in (("finger_0", -1.0), ("finger_1", 1.0)):
            X = np.eye(4)
            X[1, 3] = sign * (opening_m / 2.0 + self.finger_thickness_m / 2.0)
            X[2, 3] = finger_z
            boxes.append((name, X, np.array([self.finger_width_m, self.finger_thickness_m, self.finger_length_m])))
        return boxes
