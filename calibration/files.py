"""Calibration files: atomic YAML writes and the cell's extrinsics file holding X_WC (xyz_m + quaternion or rpy)."""

from __future__ import annotations

import datetime as _dt
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from calibration.errors import CalibrationError

EXTRINSICS_FORMAT = "assembly-cell/extrinsics/v1"


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` to `path` via a temp file + rename, so a reader never sees a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_yaml_mapping(path: str | os.PathLike, what: str) -> dict:
    """Load a YAML file that must hold a mapping; errors name the file and what it should be."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{what} file {path} does not exist") from None
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{what} file {path} is not valid YAML: {' '.join(str(exc).split())}") from None
    except (OSError, UnicodeDecodeError) as exc:        # a folder, a binary file, no permission
        raise CalibrationError(f"{what} file {path} cannot be read as YAML text ({type(exc).__name__}: "
                               f"{getattr(exc, 'strerror', None) or exc})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{what} file {path} must hold a YAML mapping; got {type(data).__name__}")
    return data


def _pose_to_fields(X: np.ndarray) -> dict:
    """xyz_m, quaternion_xyzw and (informational) rpy_rad of a 4x4 pose."""
    rot = Rotation.from_matrix(X[:3, :3])
    return {
        "xyz_m": [float(v) for v in X[:3, 3]],
        "quaternion_xyzw": [float(v) for v in rot.as_quat()],
        "rpy_rad": [float(v) for v in rot.as_euler("xyz")],
    }


def _numbers(value, n: int) -> np.ndarray | None:
    """value as n finite floats, or None when it is not (a string, a nested list, NaN ...)."""
    try:
        a = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    return a if a.shape == (n,) and np.all(np.isfinite(a)) else None


def pose_from_fields(data: dict, where: str) -> np.ndarray:
    """4x4 pose from `xyz_m` plus `quaternion_xyzw` (preferred) or `rpy_rad` (extrinsic x-y-z, radians)."""
    xyz = _numbers(data.get("xyz_m", []), 3)
    if xyz is None:
        raise CalibrationError(f"{where}: xyz_m must be 3 finite numbers in metres; got {data.get('xyz_m')!r}")
    if "quaternion_xyzw" in data:
        q = _numbers(data["quaternion_xyzw"], 4)
        if q is None or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise CalibrationError(f"{where}: quaternion_xyzw must be 4 numbers with unit norm; "
                                   f"got {data['quaternion_xyzw']!r}")
        R = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    elif "rpy_rad" in data:
        rpy = _numbers(data["rpy_rad"], 3)
        if rpy is None:
            raise CalibrationError(f"{where}: rpy_rad must be 3 finite numbers in radians; got {data['rpy_rad']!r}")
        R = Rotation.from_euler("xyz", rpy).as_matrix()
    else:
        raise CalibrationError(f"{where}: needs quaternion_xyzw [x, y, z, w] or rpy_rad [r, p, y]")
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, xyz
    return X


@dataclass
class Extrinsics:
    """The camera pose X_WC (camera C in robot base W) and how it was obtained."""

    X_WC: np.ndarray
    parent_frame: str = "WAIST"
    camera_frame: str = "camera"
    method: str = "unknown"
    stamp: str = ""
    residuals: dict = field(default_factory=dict)


def save_extrinsics(path: str | os.PathLike, ext: Extrinsics) -> Path:
    """Write the extrinsics YAML atomically (xyz_m, quaternion_xyzw; rpy_rad for humans)."""
    X = np.asarray(ext.X_WC, dtype=np.float64)
    _check_pose(X, "X_WC")
    doc = {
        "format": EXTRINSICS_FORMAT,
        "parent_frame": ext.parent_frame,
        "camera_frame": ext.camera_frame,
        "X_WC": _pose_to_fields(X),
        "method": ext.method,
        "stamp": ext.stamp or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "residuals": {k: float(v) for k, v in ext.residuals.items()},
    }
    header = "# Camera pose X_WC: camera frame in the robot base frame (WAIST), metres. Written by calibration.\n"
    return atomic_write_text(path, header + yaml.safe_dump(doc, sort_keys=False))


def load_extrinsics(path: str | os.PathLike) -> Extrinsics:
    """Read an extrinsics YAML written by `save_extrinsics` (or hand-written with rpy_rad)."""
    data = read_yaml_mapping(path, "extrinsics")
    if data.get("format", EXTRINSICS_FORMAT) != EXTRINSICS_FORMAT:
        raise CalibrationError(f"extrinsics file {path}: format {data.get('format')!r}, expected {EXTRINSICS_FORMAT!r}")
    if not isinstance(data.get("X_WC"), dict):
        raise CalibrationError(f"extrinsics file {path}: needs a mapping X_WC with xyz_m and quaternion_xyzw")
    X = pose_from_fields(data["X_WC"], f"extrinsics file {path}, X_WC")
    return Extrinsics(
        X_WC=X,
        parent_frame=str(data.get("parent_frame", "WAIST")),
        camera_frame=str(data.get("camera_frame", "camera")),
        method=str(data.get("method", "unknown")),
        stamp=str(data.get("stamp", "")),
        residuals=dict(data.get("residuals") or {}),
    )


def _check_pose(X: np.ndarray, name: str) -> None:
    """Raise unless X is a finite rigid 4x4 transform."""
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise CalibrationError(f"{name} must be a finite 4x4 matrix; got shape {X.shape}")
    R = X[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or np.abs(X[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise CalibrationError(f"{name} must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
