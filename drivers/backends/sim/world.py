"""The simulated cell's plain inputs, as a JSON file the cell writes: robot URDF, table, parts, grippers, physics.

Frames as everywhere: W is the robot base (WAIST), poses are 4x4 row-major lists, lengths in m, mass in kg.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from drivers.errors import DriverError

Pose = list[list[float]]


def _pose(v: Pose) -> Pose:
    X = np.asarray(v, dtype=float)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise ValueError(f"must be a finite 4x4 pose (row-major lists), got shape {X.shape}")
    R = X[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("rotation block is not a rotation")
    return v


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SimTable(_Strict):
    """The table top z = height_m over x_range_m x y_range_m (W), thickness_m below it."""

    height_m: float
    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float]
    thickness_m: float = Field(0.05, gt=0)


class SimPart(_Strict):
    """A free rigid part: mesh file (scaled to m by `scale`), mass, COM and inertia about the COM (part frame P)."""

    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    mesh: Path
    scale: float = Field(1.0, gt=0)
    mass_kg: float = Field(gt=0)
    com_m: tuple[float, float, float]
    inertia_kg_m2: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    X_WP: Pose

    _check_pose = field_validator("X_WP")(lambda cls, v: _pose(v))


class SimGripper(_Strict):
    """A parallel gripper on each hand link: TCP X_LG in the link frame, palm and finger boxes (m), grip force (N)."""

    X_LG: Pose
    max_opening_m: float = Field(gt=0)
    finger_length_m: float = Field(gt=0)
    finger_width_m: float = Field(gt=0)
    finger_thickness_m: float = Field(gt=0)
    pad_length_m: float = Field(gt=0)
    palm_depth_m: float = Field(gt=0)
    palm_width_m: float = Field(gt=0)
    palm_height_m: float = Field(gt=0)
    grip_force_n: float = Field(40.0, gt=0)
    close_time_s: float = Field(0.5, gt=0)

    _check_pose = field_validator("X_LG")(lambda cls, v: _pose(v))

    @property
    def tcp_depth_m(self) -> float:
        """Palm face to TCP along z_G."""
        return self.finger_length_m - self.pad_length_m / 2.0


class SimWorld(_Strict):
    """Everything the physics model is generated from."""

    version: int = 1
    urdf: Path
    hands: dict[str, str]                       # arm ("left"/"right") -> the link the gripper hangs off
    table: SimTable
    parts: tuple[SimPart, ...]
    gripper: SimGripper
    friction: float = Field(0.5, gt=0)           # Coulomb mu of pads, parts and table
    timestep_s: float = Field(0.002, gt=0, le=0.002)   # >= 500 Hz control and physics
    joint_kp: float = Field(2000.0, gt=0)        # N m / rad
    joint_kv: float = Field(60.0, gt=0)          # N m s / rad
    seed: int = 0

    @field_validator("hands")
    @classmethod
    def _arms(cls, v):
        bad = [a for a in v if a not in ("left", "right")]
        if bad:
            raise ValueError(f"arms {bad} are unknown; valid: left, right")
        return v

    @classmethod
    def from_file(cls, path: str | Path) -> "SimWorld":
        """Read and validate a world file; DriverError naming the file and the key otherwise."""
        p = Path(path)
        if not p.is_file():
            raise DriverError(f"sim world file {p} does not exist")
        try:
            world = cls.model_validate(json.loads(p.read_text()))
        except (json.JSONDecodeError, ValidationError) as exc:
            first = exc.errors()[0] if isinstance(exc, ValidationError) else {"loc": (), "msg": str(exc)}
            key = ".".join(str(k) for k in first["loc"]) or "(file)"
            raise DriverError(f"sim world file {p}: {key}: {first['msg']}") from None
        missing = [str(f) for f in [world.urdf, *(pt.mesh for pt in world.parts)] if not Path(f).is_file()]
        if missing:
            raise DriverError(f"sim world file {p}: missing files {missing}")
        return world

    def save(self, path: str | Path) -> Path:
        """Write the world as JSON."""
        p = Path(path)
        p.write_text(self.model_dump_json(indent=1))
        return p
