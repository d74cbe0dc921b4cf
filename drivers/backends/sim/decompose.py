"""Convex pieces of a part mesh for contact: the hull of a convex part; exact boxes for a part whose faces are all
axis-aligned (a union of boxes); exact prisms for a stack of extrusions along an axis (plates with round holes, bores,
collars); otherwise CoACD, cached on disk as .npz keyed by the mesh's content."""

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
PRISM_TOL = 1e-6       # |n . axis| within this of 0 or 1: a face is a side or a cap of a stack of prisms
MAX_PRISMS = 1000      # a stack needing more convex prisms than this goes to CoACD
VOLUME_RTOL = 1e-6     # exact pieces must hold the mesh's volume to this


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
    exact = box_pieces(mesh)
    if exact is None:
        exact = prism_pieces(mesh)
    if exact is not None:
        return exact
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
    if not out or abs(volume - abs(mesh.volume)) > VOLUME_RTOL * abs(mesh.volume):
        return None
    return out


def prism_pieces(mesh: trimesh.Trimesh) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """Exact disjoint convex prisms whose union is `mesh` when it is a stack of extrusions along x, y or z; else None.

    Along an axis where every face is a cap (normal along it) or a side (normal across it), the vertices' distinct
    heights cut the part into slabs of constant cross-section. Each slab's section (a polygon with holes) is
    triangulated and the triangles merged while the result stays convex (Hertel-Mehlhorn); each convex polygon is
    extruded over its slab. Accepted only when the prisms' total volume equals the mesh's."""
    c = np.abs(np.asarray(mesh.face_normals))
    for axis in range(3):
        if len(c) and np.all((c[:, axis] < PRISM_TOL) | (c[:, axis] > 1.0 - PRISM_TOL)):
            out = _stack_along(mesh, axis)
            if out is not None:
                return out
    return None


def _stack_along(mesh: trimesh.Trimesh, axis: int) -> list[tuple[np.ndarray, np.ndarray]] | None:
    import shapely

    u, v = (axis + 1) % 3, (axis + 2) % 3           # (u, v, axis) is right-handed
    to_2D = np.eye(4)[[u, v, axis, 3]]
    levels = np.unique(np.round(mesh.vertices[:, axis], 12))
    slabs: list[list] = []                          # [h0, h1, section]
    for h0, h1 in zip(levels[:-1], levels[1:]):
        section = _section(mesh, axis, (h0 + h1) / 2, to_2D)
        if section is None:
            return None
        if slabs and slabs[-1][1] == h0 and shapely.equals_exact(slabs[-1][2], section, 1e-9):
            slabs[-1][1] = h1                       # the same section goes on: one taller slab
        elif not section.is_empty:
            slabs.append([h0, h1, section])
    out, volume = [], 0.0
    for h0, h1, section in slabs:
        for poly in convex_partition(section):
            out.append(_prism(poly, h0, h1, axis))
            volume += float(_area(poly)) * (h1 - h0)
            if len(out) > MAX_PRISMS:
                return None
    if not out or abs(volume - abs(mesh.volume)) > VOLUME_RTOL * abs(mesh.volume):
        return None
    return out


def _section(mesh: trimesh.Trimesh, axis: int, h: float, to_2D: np.ndarray):
    """The solid cross-section of `mesh` at height h along `axis`, in (u, v) coordinates (a shapely geometry)."""
    import shapely

    origin = np.zeros(3)
    origin[axis] = h
    path = mesh.section(plane_normal=np.eye(3)[axis], plane_origin=origin)
    if path is None:
        return shapely.MultiPolygon()
    to_2D = to_2D.copy()
    to_2D[2, 3] = -h
    try:
        flat, _ = path.to_2D(to_2D=to_2D)
    except ValueError:
        return None
    polys = list(flat.polygons_full)
    return shapely.MultiPolygon(polys) if polys else None


def convex_partition(section) -> list[np.ndarray]:
    """Disjoint convex polygons (each (K,2), counter-clockwise) whose union is the polygon(s) `section`."""
    out = []
    for poly in getattr(section, "geoms", [section]):
        if not poly.interiors and poly.convex_hull.area <= poly.area * (1 + 1e-9):
            ring = np.asarray(poly.exterior.coords)[:-1]
            out.append(ring if _area(ring) > 0 else ring[::-1])
            continue
        verts, tris = trimesh.creation.triangulate_polygon(poly, engine="manifold")
        out.extend(verts[p] for p in _merge_convex(np.asarray(verts), np.asarray(tris)))
    return out


def _area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _merge_convex(verts: np.ndarray, tris: np.ndarray) -> list[list[int]]:
    """Hertel-Mehlhorn: merge triangles across shared edges while both ends of the edge stay convex."""
    pieces: dict[int, list[int]] = {}
    for k, t in enumerate(tris):
        t = [int(i) for i in t]
        pieces[k] = t if _area(verts[t]) > 0 else t[::-1]
    owner = {}
    for k, p in pieces.items():
        for a, b in zip(p, p[1:] + p[:1]):
            owner[(a, b)] = k

    def turn(a: int, b: int, c: int) -> float:
        (ax, ay), (bx, by), (cx, cy) = verts[a], verts[b], verts[c]
        return (bx - ax) * (cy - by) - (by - ay) * (cx - bx)

    merged = True
    while merged:
        merged = False
        for (a, b), k in list(owner.items()):
            j = owner.get((b, a))
            if j is None or j == k or k not in pieces or j not in pieces or owner.get((a, b)) != k:
                continue
            P, Q = pieces[k], pieces[j]
            i = P.index(b)
            P1 = P[i:] + P[:i]                      # b ... a
            i = Q.index(a)
            Q1 = Q[i:] + Q[:i]                      # a ... b
            new = P1 + Q1[1:-1]                     # b ... a ... (back to b)
            if turn(P1[-2], a, Q1[1]) < -1e-18 or turn(Q1[-2], b, P1[1]) < -1e-18:
                continue
            pieces[k] = new
            del pieces[j]
            owner.pop((a, b)), owner.pop((b, a))
            for e in zip(new, new[1:] + new[:1]):
                if e in owner:
                    owner[e] = k
            merged = True
    return list(pieces.values())


def _prism(poly: np.ndarray, h0: float, h1: float, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """The convex counter-clockwise polygon (K,2) in (u, v) extruded from h0 to h1 along `axis`: vertices (2K,3)
    and outward-facing triangles."""
    prev, nxt = np.roll(poly, 1, axis=0), np.roll(poly, -1, axis=0)
    turn = (poly[:, 0] - prev[:, 0]) * (nxt[:, 1] - poly[:, 1]) - (poly[:, 1] - prev[:, 1]) * (nxt[:, 0] - poly[:, 0])
    poly = poly[np.abs(turn) > 1e-12 * np.ptp(poly, axis=0).max() ** 2]      # drop collinear vertices
    k = len(poly)
    u, v = (axis + 1) % 3, (axis + 2) % 3
    verts = np.zeros((2 * k, 3))
    verts[:, u], verts[:, v] = np.tile(poly[:, 0], 2), np.tile(poly[:, 1], 2)
    verts[:k, axis], verts[k:, axis] = h0, h1
    i = np.arange(1, k - 1)
    bottom = np.column_stack([np.zeros_like(i), i + 1, i])
    top = np.column_stack([np.full_like(i, k), k + i, k + i + 1])
    j, j1 = np.arange(k), (np.arange(k) + 1) % k
    sides = np.concatenate([np.column_stack([j, j1, k + j1]), np.column_stack([j, k + j1, k + j])])
    return verts, np.concatenate([bottom, top, sides]).astype(np.int64)
