"""The teach file: the taught relative pose X_AB with how it was obtained; atomic writes keep a backup."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from cell.errors import CellError

TEACH_VERSION = 1


def write_teach_file(path: str | Path, X_AB: np.ndarray, parts: tuple[str, str], info: dict | None = None) -> Path:
    """Write X_AB atomically; an existing file is kept as `<name>.bak`."""
    path = Path(path)
    X_AB = np.asarray(X_AB, dtype=float)
    doc = {
        "version": TEACH_VERSION,
        "parts": {"A": parts[0], "B": parts[1]},
        "X_AB": {"xyz_m": [float(v) for v in X_AB[:3, 3]],
                 "quat_xyzw": [float(v) for v in Rotation.from_matrix(X_AB[:3, :3]).as_quat()]},
        "info": info or {},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        yaml.safe_dump(doc, f, sort_keys=False)
    if path.exists():
        os.replace(path, path.with_suffix(path.suffix + ".bak"))
    os.replace(tmp, path)
    return path


def read_teach_file(path: str | Path) -> np.ndarray:
    """X_AB from a teach file; errors name the file and the key."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
        if doc.get("version") != TEACH_VERSION:
            raise CellError(f"{path}: teach file version {doc.get('version')!r}; this tool reads version {TEACH_VERSION}")
        X = np.eye(4)
        X[:3, :3] = Rotation.from_quat(doc["X_AB"]["quat_xyzw"]).as_matrix()
        X[:3, 3] = doc["X_AB"]["xyz_m"]
    except CellError:
        raise
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CellError(f"{path}: not a readable teach file (need version, X_AB.xyz_m, X_AB.quat_xyzw): {exc}") from exc
    if not np.all(np.isfinite(X)):
        raise CellError(f"{path}: X_AB contains NaN/inf")
    return X
