"""Convex pieces of a part mesh for contact: the hull of a convex part; exact boxes for a part whose faces are all
axis-aligned (a union of boxes); otherwise CoACD, cached on disk as .npz keyed by the mesh's content."""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

import numpy as np
import trimesh

log = logging.getLogger(__name__)
# CoACD settings: fast, and tight enough that the demo block's 28 mm pocket stays open (tests/sim checks it)
COACD_SETTINGS = {"threshold": 0.02, "mcts_iterations": 30, "mcts_nodes": 10, "mcts_max_depth": 2,
                  "resolution": 500, "preprocess_mode": "off", "seed": 0}
CONVEX_TOL = 1e-3      # hull volume / mesh volume - 1 below this: the mesh is convex, one piece
AXIS_TOL = 1e-9        # a face normal this close to a unit axis is axis-aligned
MAX_GRID_CELLS = 20000  # a rectilinear mesh with a finer grid than this goes to CoACD


def cache_dir() -> Path:
    """Where decompositions are kept: $XDG_CACHE_HOME/assembly-cell/sim (or ~/.cache/...)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "assembly-cell" / "sim"


def _key(mesh: trimesh.Trimesh) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(repr(sorted(COACD_SETTINGS.items())).encode())
    return h.hexdigest()[:24]


def convex_pieces(mesh: trimesh.Trimesh, cache: Path | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Convex pieces (vertices (N,3) m, faces (M,3)) covering `mesh`; one piece when it is already convex."""
    if mesh.convex_hull.volume <= mesh.volume * (1.0 + CONVEX_TOL):
        hull = mesh.convex_hull
        return [(np.asarray(hull.vertices), np.asarray(hull.faces))]
    boxes = box_pieces(mesh)
    if boxes is not None:
        return boxes
    path = (cache or cache_dir()) / f"coacd-{_key(mesh)}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            n = int(z["n"])
            return [(z[f"v{i}"], z[f"f{i}"]) for i in range(n)]
    import coacd

    coacd.set_log_level("error")
    pieces = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), **COACD_SETTINGS)
    out = [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in pieces]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, n=len(out), **{f"v{i}": v for i, (v, _) in enumerate(out)},
                 **{f"f{i}": f for i, (_, f) in enumerate(out)})
        tmp.replace(path)
    except OSError as exc:       # a read-only cache only costs time
        log.warning("convex decomposition not cached at %s: %s", path, exc)
    return out


def box_pieces(mesh: trimesh.Trimesh) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """Exact disjoint boxes whose union is `mesh` when every face is axis-aligned; None otherwise.

    The vertices' distinct coordinates cut space into a grid; a cell is solid when its centre is inside the mesh;
    runs of solid cells are merged greedily (x, then y, then z) into boxes. The boxes' total volume must equal the
    mesh's, else None (the caller decomposes it another way)."""
    n = np.abs(np.asarray(mesh.face_normals))
    if len(n) == 0 or not np.all(np.abs(n.max(axis=1) - 1.0) < AXIS_TOL):
        return None
    ticks = [np.unique(np.round(mesh.vertices[:, k], 12)) for k in range(3)]
    shape = tuple(len(t) - 1 for t in ticks)
    if min(shape) < 1 or int(np.prod(shape)) > MAX_GRID_CELLS:
        return None
    mids = [(t[:-1] + t[1:]) / 2 for t in ticks]
    centres = np.stack(np.meshgrid(*mids, indexing="ij"), axis=-1).reshape(-1, 3)
    solid = mesh.contains(centres).reshape(shape)
    free = solid.copy()
    out, volume = [], 0.0
    for i, j, k in zip(*np.nonzero(solid)):
        if not free[i, j, k]:
            continue
        i1 = i + 1
        while i1 < shape[0] and free[i1, j, k]:
            i1 += 1
        j1 = j + 1
        while j1 < shape[1] and free[i:i1, j1, k].all():
            j1 += 1
        k1 = k + 1
        while k1 < shape[2] and free[i:i1, j:j1, k1].all():
            k1 += 1
        free[i:i1, j:j1, k:k1] = False
        lo = np.array([ticks[0][i], ticks[1][j], ticks[2][k]])
        hi = np.array([ticks[0][i1], ticks[1][j1], ticks[2][k1]])
        b = trimesh.creation.box(extents=hi - lo)
        b.apply_translation((lo + hi) / 2)
        out.append((np.asarray(b.vertices, dtype=np.float64), np.asarray(b.faces, dtype=np.int64)))
        volume += float(np.prod(hi - lo))
    if not out or abs(volume - abs(mesh.volume)) > 1e-6 * abs(mesh.volume):
        return None
    return out
