"""A rigid part as the planner sees it: mesh in metres (part frame P), mass, centre of mass, hull, content hash."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from planner.errors import PlannerError


@dataclass(frozen=True)
class PartModel:
    """Immutable part model; every vector is in the part frame P, lengths in m, mass in kg."""

    name: str
    mesh: trimesh.Trimesh
    com: np.ndarray
    mass_kg: float
    content_hash: str
    hull: trimesh.Trimesh = field(repr=False)

    @classmethod
    def from_mesh(
        cls,
        name: str,
        mesh: trimesh.Trimesh,
        *,
        com: np.ndarray | None = None,
        mass_kg: float | None = None,
        density_kg_m3: float = 1000.0,
    ) -> PartModel:
        """Build a part from a mesh already in metres; COM and mass default to a uniform solid of `density_kg_m3`."""
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise PlannerError(f"part {name!r}: need a non-empty trimesh.Trimesh, got {type(mesh).__name__}")
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        if not np.all(np.isfinite(vertices)):
            raise PlannerError(f"part {name!r}: mesh has non-finite vertices; every coordinate must be finite (m)")
        extent = float(np.max(mesh.extents))
        if not 1e-4 <= extent <= 5.0:
            raise PlannerError(
                f"part {name!r}: largest extent {extent:.4g} m is outside [1e-4, 5] m; "
                "was the mesh left in millimetres? (scale by 0.001 at load)"
            )
        if com is None:
            if not mesh.is_volume:
                raise PlannerError(
                    f"part {name!r}: mesh is not a closed volume (watertight, consistent winding), so its centre of "
                    "mass is undefined; repair the mesh or pass com explicitly"
                )
            com = np.asarray(mesh.center_mass, dtype=np.float64)
        com = np.asarray(com, dtype=np.float64).reshape(-1)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise PlannerError(f"part {name!r}: com must be 3 finite numbers in m, got {com!r}")
        if mass_kg is None:
            mass_kg = float(abs(mesh.volume) * density_kg_m3) if mesh.is_volume else 1.0
        if not (np.isfinite(mass_kg) and mass_kg > 0):
            raise PlannerError(f"part {name!r}: mass_kg = {mass_kg!r} must be finite and > 0")
        return cls(
            name=name,
            mesh=mesh,
            com=com,
            mass_kg=float(mass_kg),
            content_hash=mesh_hash(mesh),
            hull=mesh.convex_hull,
        )

    def with_com(self, com: np.ndarray) -> PartModel:
        """Same part with a different centre of mass (m, part frame), e.g. for a part with a heavy insert."""
        return PartModel.from_mesh(self.name, self.mesh, com=com, mass_kg=self.mass_kg)


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """SHA-256 of the vertex (float64) and face (int64) arrays: identical geometry gives an identical key."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def load_part(path: str | Path, *, scale: float = 0.001, name: str | None = None) -> PartModel:
    """Load a mesh file and scale it to metres (`scale` = 0.001 for files in millimetres)."""
    path = Path(path)
    if not path.is_file():
        raise PlannerError(f"part mesh {str(path)!r} does not exist; give a path to an STL/OBJ/PLY file")
    if not (np.isfinite(scale) and scale > 0):
        raise PlannerError(f"mesh scale {scale!r} must be finite and > 0 (0.001 for millimetres)")
    loaded = trimesh.load(path, force="mesh")
    mesh = loaded.copy()
    mesh.apply_scale(scale)
    return PartModel.from_mesh(name or path.stem, mesh)
