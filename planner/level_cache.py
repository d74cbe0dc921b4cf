"""Optional on-disk cache of the assembly level (candidates + their accessible grasps).

The assembly level does not depend on the parts' initial poses, so every `cell plan` / `cell run` of the same cell
asks the same question again. The key is a digest of everything the answer depends on — the robot's URDF bytes,
arms and gripper, the table and obstacles, the contact tolerance, each part's mesh, centre of mass and mass, the
grasp sets, X_AB and the assembly/accessibility settings (with the rest configuration) — plus a version to bump
whenever the algorithm changes. A miss or an unreadable entry just recomputes, with a log line.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np

from planner.collision import CollisionWorld
from planner.grasps import GraspSet
from planner.parts import PartModel

log = logging.getLogger(__name__)

LEVEL_CACHE_VERSION = 2


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return np.round(obj.astype(float), 12).tolist()
    if dataclasses.is_dataclass(obj):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "value"):          # enums
        return obj.value
    return obj


def assembly_level_key(parts: dict[str, PartModel], X_AB: np.ndarray, world: CollisionWorld,
                       grasps: dict[str, GraspSet], settings) -> str:
    """Hex digest of every input of `plan_assembly_level`."""
    robot = world.robot
    payload = {
        "version": LEVEL_CACHE_VERSION,
        "urdf": hashlib.sha256(Path(robot.urdf_path).read_bytes()).hexdigest(),
        "arms": {a.value: [list(s.joint_names), s.tip_link, s.torso_joint] for a, s in robot.arms.items()},
        "gripper": _jsonable(robot.gripper),
        "table": _jsonable(world.table),
        "obstacles": [[o.name, list(o.size_m), _jsonable(np.asarray(o.X_WO))] for o in world.obstacles],
        "contact_tolerance_m": world.contact_tolerance_m,
        "parts": [[n, p.content_hash, _jsonable(p.com), p.mass_kg] for n, p in parts.items()],
        "world_parts": {n: hashlib.sha256(np.ascontiguousarray(m.vertices, dtype=np.float64).tobytes()).hexdigest()
                        for n, m in world.part_meshes.items()},
        "grasps": {n: hashlib.sha256(b"".join(np.ascontiguousarray(a, dtype=np.float64).tobytes()
                                              for a in (g.ids, g.X_PG, g.widths))).hexdigest()
                   for n, g in grasps.items()},
        "X_AB": _jsonable(np.asarray(X_AB)),
        "settings": _jsonable(settings),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


class AssemblyLevelCache:
    """A directory of `level-<key>.pickle` files written by this program; unreadable entries are misses."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)

    def path(self, key: str) -> Path:
        return self.directory / f"level-{key}.pickle"

    def load(self, key: str):
        path = self.path(key)
        if not path.is_file():
            log.info("assembly-level cache miss: %s", path)
            return None
        try:
            with open(path, "rb") as f:
                level = pickle.load(f)
            if not hasattr(level, "candidates") or not hasattr(level, "report"):
                raise ValueError("not an assembly-level result")
        except Exception as exc:  # noqa: BLE001 - any unreadable entry is a miss
            log.warning("assembly-level cache entry %s is unreadable (%s); recomputing", path, exc)
            return None
        log.info("assembly-level cache hit: %s", path)
        return level

    def store(self, key: str, level) -> Path:
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.path(key)
        fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=path.name, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(level, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
        return path
