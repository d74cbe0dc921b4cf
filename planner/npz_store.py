"""Data-only disk entries shared by the planner's caches: atomic `.npz` writes and reads where anything unreadable
is a miss (never pickle)."""

from __future__ import annotations

import logging
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Callable, TypeVar

import numpy as np

from planner.errors import PlannerError

T = TypeVar("T")

UNREADABLE = (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile, UnicodeDecodeError,
              PlannerError)


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write `arrays` to `path` atomically (temp file in the same folder + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_npz(path: Path, decode: Callable[[dict[str, np.ndarray]], T], what: str, log: logging.Logger) -> T | None:
    """`decode` of the arrays in `path`, or None when the file is missing or unreadable (logged to `log` as
    "<what> hit/miss" at INFO, unreadable at WARNING)."""
    if not path.is_file():
        log.info("%s miss: %s", what, path)
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.array(data[k]) for k in data.files}
        value = decode(arrays)
    except UNREADABLE as exc:
        log.warning("%s entry %s is unreadable (%s); recomputing", what, path, exc)
        return None
    log.info("%s hit: %s", what, path)
    return value
