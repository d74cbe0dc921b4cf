"""Optional on-disk cache of the assembly level (candidates + their accessible grasps).

The assembly level does not depend on the parts' initial poses, so every `cell plan` / `cell run` of the same cell
asks the same question again. The key is a digest of everything the answer depends on — the robot's URDF bytes,
arms and gripper, the table and obstacles, the contact tolerance, each part's mesh, centre of mass and mass, the
grasp sets, X_AB and the assembly/accessibility settings (with the rest configuration) — plus a version to bump
whenever the algorithm changes. A miss or an unreadable entry just recomputes, with a log line.

Entries are data only — one `.npz` (loaded with allow_pickle=False) holding the arrays and a JSON description of
the result's dataclasses, decoded against a fixed list of our own types — so a crafted file can never run code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import enum
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from planner.accessible import AccessibleGrasps, InsertionGrasps
from planner.assembly import AssemblyLevelResult, Candidate, Reason
from planner.collision import CollisionWorld
from planner.grasps import GraspSet
from planner.parts import PartModel
from planner.robot import Arm

log = logging.getLogger(__name__)

LEVEL_CACHE_VERSION = 3       # 2: data-only npz entries (1 was pickle); 3: grasps that can close, hand opening
_TYPES = {t.__name__: t for t in (AssemblyLevelResult, Candidate, AccessibleGrasps, InsertionGrasps)}
_ENUMS = {t.__name__: t for t in (Reason, Arm)}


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
    payload = {
        "version": LEVEL_CACHE_VERSION,
        "world": world_payload(world),
        "parts": [[n, p.content_hash, _jsonable(p.com), p.mass_kg] for n, p in parts.items()],
        "grasps": {n: grasp_set_digest(g) for n, g in grasps.items()},
        "X_AB": _jsonable(np.asarray(X_AB)),
        "settings": _jsonable(settings),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def world_payload(world: CollisionWorld) -> dict:
    """JSON-ready digest of a collision world: robot URDF bytes, arms, gripper, table, obstacles, part meshes."""
    robot = world.robot
    return {
        "urdf": hashlib.sha256(Path(robot.urdf_path).read_bytes()).hexdigest(),
        "arms": {a.value: [list(s.joint_names), s.tip_link, s.torso_joint] for a, s in robot.arms.items()},
        "gripper": _jsonable(robot.gripper),
        "table": _jsonable(world.table),
        "obstacles": [[o.name, list(o.size_m), _jsonable(np.asarray(o.X_WO))] for o in world.obstacles],
        "contact_tolerance_m": world.contact_tolerance_m,
        "world_parts": {n: hashlib.sha256(np.ascontiguousarray(m.vertices, dtype=np.float64).tobytes()).hexdigest()
                        for n, m in world.part_meshes.items()},
    }


def grasp_set_digest(g: GraspSet) -> str:
    """sha256 of a grasp set's ids, poses and widths."""
    return hashlib.sha256(b"".join(np.ascontiguousarray(a, dtype=np.float64).tobytes()
                                   for a in (g.ids, g.X_PG, g.widths))).hexdigest()


def _encode(obj, arrays: dict[str, np.ndarray]):
    """JSON-ready form of a level result; arrays go to `arrays` under generated names."""
    if isinstance(obj, np.ndarray):
        name = f"a{len(arrays)}"
        arrays[name] = obj
        return {"__array__": name}
    if isinstance(obj, enum.Enum):
        return {"__enum__": type(obj).__name__, "value": obj.value}
    if dataclasses.is_dataclass(obj):
        if type(obj).__name__ not in _TYPES:
            raise TypeError(f"cannot store a {type(obj).__name__}")
        return {"__type__": type(obj).__name__,
                "fields": {f.name: _encode(getattr(obj, f.name), arrays) for f in dataclasses.fields(obj)}}
    if isinstance(obj, dict):
        return {"__dict__": [[_encode(k, arrays), _encode(v, arrays)] for k, v in obj.items()]}
    if isinstance(obj, (list, tuple)):
        return [_encode(v, arrays) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot store a {type(obj).__name__}")


def _decode(obj, arrays):
    """Inverse of _encode, accepting only our own dataclasses and enums."""
    if isinstance(obj, list):
        return [_decode(v, arrays) for v in obj]
    if not isinstance(obj, dict):
        return obj
    if "__array__" in obj:
        return np.array(arrays[obj["__array__"]])
    if "__enum__" in obj:
        return _ENUMS[obj["__enum__"]](obj["value"])
    if "__type__" in obj:
        return _TYPES[obj["__type__"]](**{k: _decode(v, arrays) for k, v in obj["fields"].items()})
    if "__dict__" in obj:
        return {_decode(k, arrays): _decode(v, arrays) for k, v in obj["__dict__"]}
    raise ValueError(f"unexpected entry {sorted(obj)[:5]}")


class AssemblyLevelCache:
    """A directory of `level-<key>.npz` files (data only); unreadable entries are misses."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)

    def path(self, key: str) -> Path:
        return self.directory / f"level-{key}.npz"

    def load(self, key: str):
        path = self.path(key)
        if not path.is_file():
            log.info("assembly-level cache miss: %s", path)
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            tree = json.loads(arrays.pop("__tree__").tobytes().decode())
            level = _decode(tree, arrays)
            if not isinstance(level, AssemblyLevelResult):
                raise ValueError("not an assembly-level result")
        except (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile, UnicodeDecodeError) as exc:
            log.warning("assembly-level cache entry %s is unreadable (%s); recomputing", path, exc)
            return None
        log.info("assembly-level cache hit: %s", path)
        return level

    def store(self, key: str, level) -> Path:
        arrays: dict[str, np.ndarray] = {}
        tree = _encode(level, arrays)
        arrays["__tree__"] = np.frombuffer(json.dumps(tree).encode(), dtype=np.uint8)
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.path(key)
        fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path
