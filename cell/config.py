"""The cell file: one YAML document describing robot, gripper, table, parts, perception and driver.

Loaded into typed pydantic models (unknown keys are errors), with every path resolved relative to the cell file.
The libraries never see this file: `cell.build` maps it onto their plain inputs.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from scipy.spatial.transform import Rotation

from cell.errors import CellError


class _Strict(BaseModel):
    # every float key refuses NaN and inf (the error names the key)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


MAX_SEED = 2**31 - 1              # OMPL and numpy seeds are 32-bit
MAX_PATH_CHARS = 1024             # a path longer than this in a cell file is a mistake


class PoseSpec(_Strict):
    """A pose as translation (m) and roll-pitch-yaw (deg, extrinsic x-y-z)."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("xyz_m", "rpy_deg")
    @classmethod
    def _finite(cls, v):
        if not all(np.isfinite(v)):
            raise ValueError(f"must be finite numbers, got {list(v)}")
        return v

    def matrix(self) -> np.ndarray:
        """The 4x4 pose."""
        X = np.eye(4)
        X[:3, :3] = Rotation.from_euler("xyz", self.rpy_deg, degrees=True).as_matrix()
        X[:3, 3] = self.xyz_m
        return X

    @classmethod
    def from_matrix(cls, X: np.ndarray) -> "PoseSpec":
        return cls(xyz_m=tuple(float(v) for v in X[:3, 3]),
                   rpy_deg=tuple(float(v) for v in Rotation.from_matrix(X[:3, :3]).as_euler("xyz", degrees=True)))


class ArmConfig(_Strict):
    joints: tuple[str, str, str, str, str, str]
    tip_link: str


class RobotConfig(_Strict):
    urdf: Path
    arms: dict[Literal["right", "left"], ArmConfig]
    torso_joint: str = "CHEST_JOINT0"
    free_torso: bool = False   # the planner keeps the chest fixed; true is refused until it can move it
    rest_pose_deg: dict[str, float] = Field(default_factory=dict)
    planning_velocity_rad_s: float = Field(1.0, gt=0, le=10)
    planning_acceleration_rad_s2: float = Field(1.5, gt=0, le=50)
    planning_jerk_rad_s3: float = Field(15.0, gt=0, le=1000)


class GripperConfig(_Strict):
    max_opening_m: float = Field(0.085, gt=0)
    finger_length_m: float = Field(0.040, gt=0)
    finger_width_m: float = Field(0.015, gt=0)
    finger_thickness_m: float = Field(0.008, gt=0)
    pad_length_m: float = Field(0.015, gt=0)
    palm_depth_m: float = Field(0.097, gt=0)
    palm_width_m: float = Field(0.110, gt=0)
    palm_height_m: float = Field(0.088, gt=0)
    mount_offset_m: float = Field(0.065, ge=0)
    open_margin_m: float = Field(0.010, ge=0)
    # how the hand opens to approach and let go: to the grasp width + open_margin_m, or always fully
    opening: Literal["grasp_width", "full_stroke"] = "grasp_width"
    open_time_s: float = Field(0.5, ge=0)
    close_time_s: float = Field(0.5, ge=0)


class TableConfig(_Strict):
    height_m: float = Field(ge=-2, le=2)
    x_range_m: tuple[float, float] = (0.15, 0.85)
    y_range_m: tuple[float, float] = (-0.6, 0.6)
    thickness_m: float = Field(0.05, gt=0, le=1)

    @field_validator("x_range_m", "y_range_m")
    @classmethod
    def _range(cls, v):
        if not v[0] < v[1]:
            raise ValueError(f"must be [min, max] with min < max (m), got {list(v)}")
        return v


class MarkerConfig(PoseSpec):
    """One ArUco marker on a part: id, black-square side size_m, and its pose X_PM (xyz_m, rpy_deg) in the part frame.

    Marker frame M: x right, y up, z out of the marker face (OpenCV corner order TL, TR, BR, BL).
    """

    id: int = Field(ge=0)
    size_m: float = Field(gt=0)


class PartConfig(_Strict):
    mesh: Path
    units: Literal["m", "mm"]
    density_kg_m3: float | None = Field(None, gt=0)
    mass_kg: float | None = Field(None, gt=0)
    com_m: tuple[float, float, float] | None = None
    initial_pose: PoseSpec | None = None
    markers: tuple[MarkerConfig, ...] = Field((), max_length=64)

    @model_validator(mode="after")
    def _mass(self):
        if self.density_kg_m3 is not None and self.mass_kg is not None:
            raise ValueError("give density_kg_m3 or mass_kg, not both")
        return self

    @property
    def scale(self) -> float:
        return 0.001 if self.units == "mm" else 1.0


class AssemblyConfig(_Strict):
    position_xy_m: tuple[float, float]
    retract_distance_m: float = Field(0.05, gt=0, le=0.5)
    relative_pose: PoseSpec | None = None      # X_AB from CAD; else the teach file
    teach_file: Path | None = None
    # closed loop: re-plan when a part is farther than this from where the plan expects it before a pick; the
    # assembled pair's measured X_AB must be within the assembled tolerance
    pick_tolerance_m: float = Field(0.003, gt=0, le=0.1)
    pick_tolerance_deg: float = Field(2.0, gt=0, le=45)
    assembled_tolerance_m: float = Field(0.002, gt=0, le=0.1)
    assembled_tolerance_deg: float = Field(2.0, gt=0, le=45)
    closed_loop: bool = False      # `cell run` and the service look again (needs a live camera or the sim camera)
    # three or more parts: every part's assembled pose relative to the first part (CAD values; the first's own
    # entry, if given, is the identity); the teach file, when present, wins
    poses: dict[str, PoseSpec] | None = None


class RegraspConfig(_Strict):
    positions_xy_m: tuple[tuple[float, float], ...] = Field(max_length=32)
    yaw_count: int = Field(8, ge=1, le=72)


class GraspConfig(_Strict):
    friction_coefficient: float = Field(0.3, gt=0, le=5)
    hand_rotations: int = Field(8, ge=1, le=64)
    seed: int = Field(0, ge=0, le=MAX_SEED)


class PlanningConfig(_Strict):
    seed: int = Field(0, ge=0, le=MAX_SEED)
    time_limit_s: float = Field(30.0, gt=0, le=3600)
    motion_time_limit_s: float = Field(2.0, gt=0, le=600)
    clearance_m: float = Field(0.01, ge=0, le=0.2)
    stability_ratio: float = Field(0.1, ge=0, le=1)
    approach_distance_m: float = Field(0.06, gt=0, le=0.5)
    lift_distance_m: float = Field(0.08, gt=0, le=0.5)
    handover: bool = True          # pass a part between the hands (when no arm alone can, or it is cheaper)
    grasp: GraspConfig = GraspConfig()
    cache_dir: Path | None = None


class TimingConfig(_Strict):
    control_rate_hz: float = Field(200.0, ge=10, le=1000)   # the bridge wants samples <= 0.1 s apart
    insertion_speed_m_s: float = Field(0.05, gt=0, le=1)
    cartesian_speed_m_s: float = Field(0.10, gt=0, le=2)


class CameraSourceConfig(_Strict):
    """A default frame source: an MCAP file, a folder of images, a live camera (device index or URL), synthetic, or
    sim (the synthetic camera rendering the parts where the bridge's sim-only key has them: sim, or mock with parts)."""

    type: Literal["mcap", "synthetic", "camera", "folder", "sim"]
    path: Path | None = None
    topic: str | None = None
    device: str | int | None = None


class SyntheticCameraConfig(_Strict):
    """The demo's simulated camera: its true model and pose X_WC, used by the `synthetic` source and scripts/."""

    frame_id: str = "camera"
    width: int = Field(gt=0, le=10000)
    height: int = Field(gt=0, le=10000)
    K: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    X_WC: PoseSpec
    blur_px: float = Field(0.7, ge=0)
    noise_dn: float = Field(3.0, ge=0)


class TableBoardConfig(_Strict):
    """The ChArUco board lying on the table for `calibrate extrinsics --method table`.

    `pose` is X_WM of calibration's board frame M: origin at the outer top-left chessboard corner, x right,
    y down, z into the board (so a board lying face up has z_M = -z_W).
    """

    board: str
    pose: PoseSpec


class HandBoardConfig(_Strict):
    """The ChArUco board on a hand for `calibrate extrinsics --method handeye`: mount X_GM, start pose X_WG."""

    board: str
    arm: Literal["right", "left"] = "right"
    mount: PoseSpec | None = None          # X_GM, only to aim the tilts about the board centre
    nominal_hand_pose: PoseSpec            # X_WG around which the targets tilt and shift
    n_poses: int = Field(14, ge=4, le=200)
    max_tilt_deg: float = Field(25.0, gt=0)
    max_shift_m: float = Field(0.04, ge=0)


class PerceptionConfig(_Strict):
    """Markers, camera files and calibration boards; the part marker layouts live under parts.<name>.markers."""

    dictionary: str = "DICT_4X4_50"
    corner_refinement: Literal["none", "subpix", "contour", "apriltag", "edge", "model"] = "model"
    image_gamma: float = Field(1.0, ge=0.2, le=5.0)  # the camera's encoding gamma (1 linear, ~2.2 sRGB)
    quiet_zone_frac: float = Field(1.0 / 6.0, gt=0)   # white margin around a marker, fraction of size_m
    camera_file: Path                       # ROS camera_info YAML (calibration); may not exist before it
    extrinsics_file: Path | None = None     # calibration's X_WC file; wins over the inline X_WC when present
    X_WC: PoseSpec | None = None            # fallback camera pose in W when the extrinsics file is absent
    image_topic: str = "/camera/image_raw/compressed"
    info_topic: str = "/camera/camera_info"
    max_frames: int = Field(20, ge=1, le=1000)
    min_frames: int = Field(3, ge=1, le=1000)   # frames that must agree on a part's pose (of those read) to accept it
    source: CameraSourceConfig | None = None    # used when a command gets no --source
    table_board: TableBoardConfig | None = None
    hand_board: HandBoardConfig | None = None
    synthetic: SyntheticCameraConfig | None = None


class ZenohConfig(_Strict):
    """Endpoints and a deployment's own zenoh config files (TLS, auth, ACL), merged onto the loopback defaults."""

    bridge_config_file: Path | None = None    # the robot side (`cell bridge`): it listens
    client_config_file: Path | None = None    # `cell run`, `cell serve`, `cell remote`, `cell demo`: they connect
    bridge_endpoint: str = Field("tcp/127.0.0.1:7447", max_length=200)
    service_endpoint: str = Field("tcp/127.0.0.1:7448", max_length=200)
    lease_ms: int = Field(1000, ge=100, le=60000)

    @model_validator(mode="before")
    @classmethod
    def _one_file_per_side(cls, v):
        if isinstance(v, dict) and "config_file" in v:
            raise ValueError("config_file is split in two: bridge_config_file (the bridge, which listens) and "
                             "client_config_file (cell run/serve/remote, which connect); see docs/protocol.md")
        return v


class DriverConfig(_Strict):
    backend: Literal["mock", "sim", "nextage"] = "mock"
    nextage_robot: str = "RobotHardware0"              # hrpsys robot name for NextageClient.init
    nextage_url: str = ""                              # hrpsys name server, e.g. "nextage:15005"
    time_factor: float = Field(1.0, gt=0, le=100)       # mock: simulated seconds per wall second (sim: as fast as
                                                        # possible unless a --time-factor is given)
    sim_friction: float = Field(0.5, gt=0, le=5)        # sim: Coulomb mu of pads, parts, table (planner: 0.3)
    hard_acceleration_rad_s2: float = Field(3.0, gt=0, le=50)  # the bridge's acceleration limit (none is published)
    start_tolerance_rad: float = Field(0.01, gt=0, le=0.5)
    zenoh: ZenohConfig = ZenohConfig()


class CellConfig(_Strict):
    """A whole cell file."""

    cell_id: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    robot: RobotConfig
    gripper: GripperConfig = GripperConfig()
    table: TableConfig
    parts: dict[str, PartConfig]
    assembly: AssemblyConfig
    regrasp: RegraspConfig
    planning: PlanningConfig = PlanningConfig()
    timing: TimingConfig = TimingConfig()
    perception: PerceptionConfig | None = None
    driver: DriverConfig = DriverConfig()

    @field_validator("robot")
    @classmethod
    def _fixed_torso(cls, v):
        if v.free_torso:
            raise ValueError("free_torso: true is not supported yet: the planner keeps the chest joint fixed "
                             "(set it to false)")
        return v

    @field_validator("parts")
    @classmethod
    def _two_parts(cls, v):
        if len(v) < 2:
            raise ValueError(f"a cell assembles two or more parts; got {len(v)}: {list(v)}")
        return v

    @field_validator("assembly")
    @classmethod
    def _assembly_poses(cls, v, info):
        names = list(info.data.get("parts") or {})
        if not names:
            return v
        if v.poses is not None:
            unknown = [n for n in v.poses if n not in names]
            if unknown:
                raise ValueError(f"assembly.poses names unknown part(s) {unknown}; the parts are {names}")
            if names[0] in v.poses and not np.allclose(v.poses[names[0]].matrix(), np.eye(4), atol=1e-9):
                raise ValueError(f"assembly.poses.{names[0]}: the first part defines the assembly frame; its pose "
                                 f"must be the identity (or left out)")
        if len(names) > 2 and v.relative_pose is not None:
            raise ValueError(f"assembly.relative_pose is for two parts; with {len(names)} parts give assembly.poses "
                             f"(each part's pose relative to {names[0]!r})")
        return v

    @property
    def part_names(self) -> list[str]:
        return list(self.parts)


def _resolve(raw: dict, base: Path) -> dict:
    """Make every path-valued key absolute relative to the cell file's folder."""
    path_keys = {"urdf", "mesh", "teach_file", "cache_dir", "camera_file", "extrinsics_file", "path",
                 "bridge_config_file", "client_config_file"}
    out = {}
    for key, value in raw.items():
        if isinstance(value, dict):
            out[key] = _resolve(value, base)
        elif key in path_keys and isinstance(value, str):
            if len(value) > MAX_PATH_CHARS or "\0" in value:
                nul = " with a NUL byte" if "\0" in value else ""
                raise CellError(f"{key}: a path of {len(value)} characters{nul}"
                                f" is not a file name (at most {MAX_PATH_CHARS} characters)")
            out[key] = str((base / value).resolve()) if not Path(value).is_absolute() else value
        else:
            out[key] = value
    return out


def load_cell(path: str | Path) -> CellConfig:
    """Read and validate a cell file; errors name the file, the key and the value."""
    path = Path(path)
    if not path.is_file():
        raise CellError(f"cell file {path} does not exist")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise CellError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise CellError(f"{path}: cannot be read as a YAML text file ({exc})") from exc
    if not isinstance(raw, dict):
        raise CellError(f"{path}: the cell file must be a mapping of keys (cell_id, robot, table, parts, ...)")
    try:
        cfg = CellConfig.model_validate(_resolve(raw, path.parent.resolve()))
    except CellError as exc:
        raise CellError(f"{path}: {exc}") from None
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"])
            msg = err["msg"]
            if err["type"] == "extra_forbidden":
                msg = "unknown key"
            got = repr(err.get("input"))
            got = got if len(got) <= 80 else got[:77] + "..."
            lines.append(f"{key}: {msg} (got {got})" if err["type"] != "missing" else f"{key}: missing")
        # the first line names the first problem; the others follow, one per line
        raise CellError(f"{path}: invalid cell file: {lines[0]}" + "".join(f"\n  {line}" for line in lines[1:])) \
            from None
    _check_cache_dir(path, cfg.planning.cache_dir)
    missing = [(f"parts.{n}.mesh", p.mesh) for n, p in cfg.parts.items() if not Path(p.mesh).is_file()]
    missing += [("robot.urdf", cfg.robot.urdf)] if not Path(cfg.robot.urdf).is_file() else []
    if missing:
        raise CellError(f"{path}: missing files: " + ", ".join(f"{k} = {v}" for k, v in missing))
    return cfg


def _check_cache_dir(path: Path, cache_dir: Path | None) -> None:
    """Refuse a planning.cache_dir that is a file or that could not be created or written."""
    if cache_dir is None:
        return
    d = Path(cache_dir)
    if d.exists() and not d.is_dir():
        raise CellError(f"{path}: planning.cache_dir = {d} is a file, not a folder; give a folder (or remove the key)")
    parent = d
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK | os.X_OK):
        raise CellError(f"{path}: planning.cache_dir = {d} cannot be written ({parent} is not writable); "
                        "give a writable folder (or remove the key)")
