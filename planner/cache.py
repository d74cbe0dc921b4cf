"""Optional on-disk cache of free-space grasps, keyed by mesh content hash + gripper spec + grasp settings."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from planner.errors import PlannerError
from planner.grasps import GraspSet, GraspSettings, plan_grasps
from planner.gripper import GripperSpec
from planner.parts import PartModel

log = logging.getLogger(__name__)

CACHE_VERSION = 2  # bump when the grasp algorithm changes what it returns for the same inputs
DEFAULT_CACHE_DIR = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "assembly-cell"
_FIELDS = ("ids", "X_PG", "p0", "p1", "widths", "scores")


def grasp_cache_key(part: PartModel, gripper: GripperSpec, settings: GraspSettings) -> str:
    """Hex key of everything that determines a part's grasps (geometry, COM, gripper, settings, version)."""
    payload = {
        "version": CACHE_VERSION,
        "mesh": part.content_hash,
        "com": np.round(part.com, 12).tolist(),
        "gripper": dataclasses.asdict(gripper),
        "settings": dataclasses.asdict(settings),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class GraspCache:
    """A directory of `<key>.npz` grasp sets; any unreadable entry counts as a miss."""

    def __init__(self, directory: str | Path = DEFAULT_CACHE_DIR) -> None:
        self.directory = Path(directory)

    def path(self, key: str) -> Path:
        """File that holds (or would hold) the entry `key`."""
        return self.directory / f"grasps-{key}.npz"

    def load(self, key: str) -> GraspSet | None:
        """The cached grasp set, or None on a miss or a corrupt file (logged)."""
        path = self.path(key)
        if not path.is_file():
            log.info("grasp cache miss: %s", path)
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: np.array(data[name]) for name in _FIELDS}
            grasps = GraspSet(**arrays)
            _check_shapes(grasps)
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, PlannerError) as exc:
            log.warning("grasp cache file %s is unreadable (%s); recomputing", path, exc)
            return None
        log.info("grasp cache hit: %s (%d grasps)", path, len(grasps))
        return grasps

    def store(self, key: str, grasps: GraspSet) -> Path:
        """Write the entry atomically (temp file + rename) so a crash never leaves a half-written file."""
        self.directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.directory, suffix=".npz.tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **grasps.arrays())
            os.replace(tmp, self.path(key))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return self.path(key)


def _check_shapes(g: GraspSet) -> None:
    """Raise PlannerError unless the arrays form a consistent grasp set."""
    n = len(g.ids)
    expected = {"X_PG": (n, 4, 4), "p0": (n, 3), "p1": (n, 3), "widths": (n,), "scores": (n,)}
    for name, shape in expected.items():
        value = getattr(g, name)
        if value.shape != shape or not np.all(np.isfinite(value)):
            raise PlannerError(f"cached {name} has shape {value.shape} (expected {shape}) or non-finite values")


def cached_grasps(
    part: PartModel,
    gripper: GripperSpec,
    settings: GraspSettings | None = None,
    cache: GraspCache | None = None,
) -> GraspSet:
    """`plan_grasps` through the cache when one is given; a miss computes and stores."""
    settings = settings or GraspSettings()
    if cache is None:
        return plan_grasps(part, gripper, settings)
    key = grasp_cache_key(part, gripper, settings)
    grasps = cache.load(key)
    if grasps is None:
        grasps = plan_grasps(part, gripper, settings)
        cache.store(key, grasps)
    return grasps
