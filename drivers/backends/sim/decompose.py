"""Convex pieces of a part mesh for contact (CoACD for concave parts), cached on disk as .npz keyed by content."""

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
