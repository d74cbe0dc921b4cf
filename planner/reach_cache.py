"""Optional on-disk cache of reach tables (a part's grasps at one pose with no other part in the scene) and of the
arms' roadmaps of the static cell.

A reach table (`planner.accessible.ReachTable`) does not depend on where the other parts are, so the tables of
the intermediate placements (fixed regrasp spots) and of unchanged start poses serve every later `cell plan` of
the same cell. The key digests the collision world (robot URDF bytes, arms, gripper, table, obstacles, part
meshes), the rest configuration, the accessibility settings and IK options, the part, its pose and its grasp set,
plus a version to bump whenever the algorithm changes. A roadmap's key digests the world, the arm, the other
joints and the roadmap settings. Entries are plain `.npz` arrays (no pickle); a miss or an unreadable entry just
recomputes, with a log line.
"""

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

from planner.accessible import GraspAccessibility, ReachTable
from planner.errors import PlannerError
from planner.grasps import GraspSet
from planner.level_cache import _jsonable, grasp_set_digest, world_payload
from planner.roadmap import ROADMAP_VERSION, Roadmap

log = logging.getLogger(__name__)

REACH_CACHE_VERSION = 2       # 2: the table test covers the fingers closing and the cell's hand opening


def reach_context_key(access: GraspAccessibility) -> str:
    """Digest of what every reach table of one accessibility tester depends on besides part, pose and grasps."""
    payload = {"version": REACH_CACHE_VERSION, "world": world_payload(access.world),
               "q_rest": _jsonable(access.q_rest), "settings": _jsonable(dataclasses.asdict(access.settings)),
               "ik": {arm.value: [_jsonable(dataclasses.asdict(access.ik(arm).options)), access.ik(arm).LIBRARY_SIZE,
                                  access.ik(arm).SEEDS_FROM_LIBRARY] for arm in access.settings.arms}}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def reach_key(context_key: str, part: str, part_hash: str, X_WP: np.ndarray, grasps: GraspSet,
              approach: bool) -> str:
    """Digest of one reach table's inputs (`context_key` from `reach_context_key`)."""
    h = hashlib.sha256()
    for item in (context_key, part, part_hash, grasp_set_digest(grasps), str(bool(approach))):
        h.update(item.encode() + b"|")
    h.update(np.ascontiguousarray(X_WP, dtype=np.float64).tobytes())
    return h.hexdigest()


def roadmap_key(world, arm, q_fixed: np.ndarray, settings) -> str:
    """Digest of one roadmap's inputs (world geometry, arm, the other joints, `RoadmapSettings`)."""
    payload = {"version": [REACH_CACHE_VERSION, ROADMAP_VERSION], "world": world_payload(world), "arm": arm.value,
               "q_fixed": _jsonable(np.asarray(q_fixed)), "settings": _jsonable(dataclasses.asdict(settings))}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class ReachCache:
    """A directory of `reach-<key>.npz` and `roadmap-<key>.npz` files written by this program; unreadable entries
    are misses."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)

    def path(self, key: str) -> Path:
        """File that holds (or would hold) the entry `key`."""
        return self.directory / f"reach-{key}.npz"

    def load(self, key: str, part: str, arms: tuple, n_grasps: int, nq: int) -> ReachTable | None:
        """The cached table, or None on a miss or an unreadable entry (logged)."""
        path = self.path(key)
        if not path.is_file():
            log.debug("reach cache miss: %s", path)
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return ReachTable.from_arrays(part, data, tuple(arms), n_grasps, nq)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, PlannerError) as exc:
            log.warning("reach cache file %s is unreadable (%s); recomputing", path, exc)
            return None

    def store(self, key: str, table: ReachTable) -> Path:
        """Write the entry atomically (temp file + rename)."""
        path = self._write(self.path(key), table.arrays())
        table.dirty = False
        return path

    def load_roadmap(self, key: str) -> Roadmap | None:
        """The cached roadmap, or None on a miss or an unreadable entry (logged)."""
        path = self.directory / f"roadmap-{key}.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return Roadmap.from_arrays(data)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, PlannerError) as exc:
            log.warning("roadmap cache file %s is unreadable (%s); rebuilding", path, exc)
            return None

    def store_roadmap(self, key: str, roadmap: Roadmap) -> Path:
        """Write a roadmap atomically."""
        return self._write(self.directory / f"roadmap-{key}.npz", roadmap.arrays())

    def _write(self, path: Path, arrays: dict) -> Path:
        self.directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.directory, suffix=".npz.tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path
