"""The teach file: the taught relative pose X_AB with how it was obtained; atomic writes keep a backup."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from calibration.files import atomic_write_text
from cell.checks import cell_pose
from cell.errors import CellError

TEACH_VERSION = 1
FILE_MODE = 0o644      # mkstemp (inside the atomic write) creates 0600; these files are read by other users


def write_keeping_backup(path: str | Path, write: Callable[[Path], object]) -> Path | None:
    """Replace `path` by what `write(path)` writes atomically, first copying the old file to `<name>.bak`.

    The old file stays in place until the new one replaces it, so a crash in between still leaves a readable file.
    Returns the backup path, or None when there was no old file.
    """
    path = Path(path)
    backup = None
    if path.exists():
        backup = path.with_suffix(path.suffix + ".bak")
        shutil.copy2(path, backup)
    write(path)
    os.chmod(path, FILE_MODE)
    return backup


def _pose_fields(X: np.ndarray) -> dict:
    """A pose as the teach file writes it: xyz_m (m) and quat_xyzw (unit)."""
    X = np.asarray(X, dtype=float)
    return {"xyz_m": [float(v) for v in X[:3, 3]],
            "quat_xyzw": [float(v) for v in Rotation.from_matrix(X[:3, :3]).as_quat()]}


def _pose_from_fields(spec: dict, where: str) -> np.ndarray:
    """The 4x4 pose of a teach file's {xyz_m, quat_xyzw}; CellError naming `where` unless the quaternion is unit."""
    q = np.asarray(spec["quat_xyzw"], dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise CellError(f"{where}.quat_xyzw must be 4 finite numbers [x, y, z, w] with unit norm; got {q.tolist()}")
    X = np.eye(4)
    X[:3, :3] = Rotation.from_quat(q).as_matrix()
    X[:3, 3] = spec["xyz_m"]
    return cell_pose(X, where)


def write_teach_file(path: str | Path, X_AB: np.ndarray, parts: tuple[str, str], info: dict | None = None) -> Path:
    """Write X_AB atomically; an existing file is kept as `<name>.bak`."""
    path = Path(path)
    if path.is_dir():
        raise CellError(f"assembly.teach_file = {path} is a folder; give a file name such as {path / 'teach.yaml'}")
    doc = {"version": TEACH_VERSION, "parts": {"A": parts[0], "B": parts[1]}, "X_AB": _pose_fields(X_AB),
           "info": info or {}}
    write_keeping_backup(path, lambda p: atomic_write_text(p, yaml.safe_dump(doc, sort_keys=False)))
    return path


def read_teach_file(path: str | Path, parts: Sequence[str] | None = None) -> np.ndarray:
    """X_AB from a teach file; with `parts` (the cell's (A, B) names) the file must be about those parts.

    Errors name the file and the key.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
        if doc.get("version") != TEACH_VERSION:
            raise CellError(f"{path}: teach file version {doc.get('version')!r}; "
                            f"this tool reads version {TEACH_VERSION}")
        X = _pose_from_fields(doc["X_AB"], f"{path}: X_AB")
        taught = doc.get("parts")
    except CellError:
        raise
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CellError(f"{path}: not a readable teach file (need version, X_AB.xyz_m, X_AB.quat_xyzw): {exc}") from exc
    if parts is not None:
        expected = {"A": parts[0], "B": parts[1]}
        if taught != expected:
            raise CellError(f"{path}: the teach file is for parts {taught!r}, the cell assembles {expected!r} "
                            f"(A = the base part, B = the inserted one); teach again for this cell")
    return X


TEACH_POSES_VERSION = 2   # three or more parts: every part's pose in the first part's frame


def write_teach_poses(path: str | Path, poses: dict[str, np.ndarray], info: dict | None = None) -> Path:
    """Write every part's assembled pose X_1P (the first part's is the identity) atomically, keeping a backup."""
    path = Path(path)
    doc = {"version": TEACH_POSES_VERSION, "parts": list(poses),
           "poses": {n: _pose_fields(X) for n, X in poses.items()},
           "info": info or {}}
    write_keeping_backup(path, lambda p: atomic_write_text(p, yaml.safe_dump(doc, sort_keys=False)))
    return path


def read_teach_poses(path: str | Path, parts: Sequence[str]) -> dict[str, np.ndarray]:
    """X_1P per part from an N-part teach file, which must be about exactly `parts` in that order."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
        if doc.get("version") != TEACH_POSES_VERSION:
            raise CellError(f"{path}: teach file version {doc.get('version')!r}; a cell of {len(parts)} parts reads "
                            f"version {TEACH_POSES_VERSION} (every part's pose); teach again for this cell")
        poses = {n: _pose_from_fields(spec, f"{path}: poses.{n}") for n, spec in doc["poses"].items()}
        taught = list(doc.get("parts", []))
    except CellError:
        raise
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CellError(f"{path}: not a readable teach file (need version, parts, poses.<part>.xyz_m, "
                        f"poses.<part>.quat_xyzw): {exc}") from exc
    if taught != list(parts) or list(poses) != list(parts):
        raise CellError(f"{path}: the teach file is for parts {taught}, the cell assembles {list(parts)}; "
                        f"teach again for this cell")
    return poses

