"""Assembly by disassembly for N parts: which orders can be assembled by straight insertions, with the reasons.

Frames: the assembly frame is the first part's frame (`X_1P` = part P in it, the CAD or taught values); W the robot
base with the table plane z = h_t. From the whole assembly a part is removable along a direction d when it sweeps
along d until it clears the rest (its extent along d beyond theirs) without touching them: the eroded part against
the exact meshes, at `sweep_step_m` (the assembly level's test V, generalised to any direction and distance).
The sampled directions are the six axes of the part, the normals of its contacts with the rest (away from them)
and the up directions of the candidate bases' stable placements. Removal recurses; the reversed removal order is
an assembly order.

The cell inserts along -n_t into a subassembly that rests on the table and does not move after the base is placed,
so an order is executable with base b in stable placement k when every step's part is removable from its
subassembly along the placement's up direction u (in the assembly frame), and every subassembly on the way is
clear of the table and stable: each part's COM over its horizontal contacts (with the other parts or the table),
the combined COM over the base's support polygon.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.assembly import (
    AssemblyError,
    _collide,
    _contact_points,
    _first_hit,
    _horizontal_triangles,
    _margin,
    _obstacles,
    check_relative_pose,
)
from planner.checks import check_pose
from planner.collision import CollisionWorld, eroded, mesh_to_bvh
from planner.parts import PartModel
from planner.placements import Placement, stable_placements

AXES = np.vstack([np.eye(3), -np.eye(3)])


@dataclass(frozen=True)
class SequenceSettings:
    """Knobs of the sequence level (m, rad)."""

    assembly_xy_m: tuple[float, float] = (0.45, 0.0)
    sweep_step_m: float = 0.001
    contact_tolerance_m: float | None = None      # None: the collision world's tolerance
    stability_ratio: float = 0.1
    support_angle_rad: float = math.radians(5.0)
    com_margin_m: float = 0.001
    direction_tol_rad: float = math.radians(1.0)  # a sampled free direction this close to u counts as u
    regrasp_angle_rad: tuple[float, float] = (math.radians(30.0), math.radians(120.0))

    def __post_init__(self) -> None:
        if not (np.isfinite(self.sweep_step_m) and self.sweep_step_m > 0):
            raise AssemblyError(f"sweep_step_m = {self.sweep_step_m!r} must be finite and > 0 (e.g. 0.001 m)")


@dataclass
class Step:
    """One insertion of an executable order: `part` goes into the subassembly `into` (already placed)."""

    part: str
    into: tuple[str, ...]
    X_WP: np.ndarray                  # the part assembled, in W
    margin_m: float                   # stability margin of the subassembly after this step


@dataclass
class SequenceCandidate:
    """An executable order: base, its placement and pose, the insertion steps, and its ranking terms."""

    base: str
    placement_id: int
    X_WB: np.ndarray                  # the base at the assembly position
    order: tuple[str, ...]            # base first
    steps: list[Step]
    expected_regrasps: int = 0
    min_margin_m: float = 0.0
    base_mass_kg: float = 0.0
    rank: int = -1

    @property
    def key(self) -> tuple:
        """Ranking key: fewest regrasps expected, most stable subassemblies (mm), heaviest base."""
        return (self.expected_regrasps, -round(self.min_margin_m * 1e3), -self.base_mass_kg, self.order,
                self.placement_id)

    def describe(self) -> str:
        return f"({', '.join(self.order)}) with {self.base} in placement {self.placement_id}"


@dataclass
class Rejection:
    """An order (or every order with this base placement) that cannot be assembled, and why."""

    base: str
    placement_id: int
    order: tuple[str, ...]            # the assembly order, base first; "*" for parts not yet decided
    reason: str

    def to_dict(self) -> dict:
        return {"base": self.base, "placement_id": self.placement_id, "order": list(self.order),
                "reason": self.reason}


@dataclass
class SequenceLevel:
    """The executable orders, ranked (best first), and every rejected order with its reason."""

    candidates: list[SequenceCandidate]
    rejected: list[Rejection]
    removal: dict[str, list[dict]] = field(default_factory=dict)   # "{subassembly} - part" -> free directions

    def report(self) -> dict:
        """JSON-ready: the ranked orders and the rejected ones with reasons."""
        return {"candidates": [{"rank": c.rank, "order": list(c.order), "base": c.base,
                                "placement_id": c.placement_id, "expected_regrasps": c.expected_regrasps,
                                "min_margin_mm": round(c.min_margin_m * 1e3, 2),
                                "base_mass_kg": round(c.base_mass_kg, 4)} for c in self.candidates],
                "rejected": [r.to_dict() for r in self.rejected], "removal_directions": self.removal}


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _dedupe(dirs: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    out: list[np.ndarray] = []
    for d in dirs:
        if all(np.dot(d, e) < 1 - tol for e in out):
            out.append(d)
    return np.array(out)


class Disassembly:
    """Removal tests on one assembly (parts and their poses in the assembly frame); results are memoized."""

    def __init__(self, parts: dict[str, PartModel], X_1P: dict[str, np.ndarray], world: CollisionWorld,
                 settings: SequenceSettings = SequenceSettings()):
        missing = [n for n in parts if n not in X_1P]
        if missing:
            raise AssemblyError(f"no assembled pose for part(s) {missing}; give every part's pose relative to the "
                                f"first part {next(iter(parts))!r}")
        self.parts, self.world, self.s = parts, world, settings
        self.X_1P = {n: check_pose(X_1P[n], f"assembled pose of part {n!r}") for n in parts}
        self.tol = world.contact_tolerance_m if settings.contact_tolerance_m is None else settings.contact_tolerance_m
        names = list(parts)
        for i, a in enumerate(names):   # no pair may interpenetrate beyond the contact tolerance
            for b in names[i + 1:]:
                check_relative_pose(parts[a], parts[b], np.linalg.inv(self.X_1P[a]) @ self.X_1P[b], self.tol)
        self.bvh = {n: mesh_to_bvh(p.mesh) for n, p in parts.items()}
        self.bvh_contact = {n: mesh_to_bvh(eroded(p.mesh, self.tol)) for n, p in parts.items()}
        self.verts = {n: p.mesh.vertices @ self.X_1P[n][:3, :3].T + self.X_1P[n][:3, 3] for n, p in parts.items()}
        self.env = _obstacles(world)
        self._free: dict[tuple, str | None] = {}
        self.extra_directions = np.zeros((0, 3))

    # -- removal along a direction ----------------------------------------------------------------------------
    def sweep(self, part: str, rest: frozenset[str], d: np.ndarray) -> str | None:
        """Why `part` cannot leave `rest` along d (unit, assembly frame), or None when it sweeps free."""
        d = np.asarray(d, float) / np.linalg.norm(d)
        key = (part, rest, tuple(np.round(d, 9)))
        if key in self._free:
            return self._free[key]
        others = [n for n in rest if n != part]
        reason = None
        if others:
            top = max(float(np.max(self.verts[n] @ d)) for n in others)
            distance = max(self.s.sweep_step_m, top - float(np.min(self.verts[part] @ d)))
            n_steps = max(1, math.ceil(distance / self.s.sweep_step_m))
            X = self.X_1P[part].copy()
            for s in np.linspace(distance / n_steps, distance, n_steps):
                X[:3, 3] = self.X_1P[part][:3, 3] + s * d
                hit = next((n for n in sorted(others)
                            if _collide(self.bvh_contact[part], X, self.bvh[n], self.X_1P[n])), None)
                if hit is not None:
                    reason = f"hits {hit} after {s * 1e3:.0f} mm"
                    break
        self._free[key] = reason
        return reason

    def candidate_directions(self, part: str, rest: frozenset[str]) -> np.ndarray:
        """The sampled removal directions (assembly frame): the part's axes, its contact normals, the extras."""
        R = self.X_1P[part][:3, :3]
        dirs = [AXES @ R.T]
        mesh = self.parts[part].mesh
        tri = mesh.triangles @ R.T + self.X_1P[part][:3, 3]
        normals = mesh.face_normals @ R.T
        probes = np.concatenate([tri.mean(axis=1), tri[:, 0], tri[:, 1], tri[:, 2]])
        owner = np.tile(np.arange(len(tri)), 4)
        for n in sorted(rest):
            if n == part:
                continue
            other = self.parts[n].mesh
            X = self.X_1P[n]
            local = (probes - X[:3, 3]) @ X[:3, :3]
            _, dist, _ = other.nearest.on_surface(local)
            touching = np.unique(owner[dist <= self.tol + 1e-6])
            if len(touching):
                dirs.append(-normals[touching])          # away from the contact
        if len(self.extra_directions):
            dirs.append(self.extra_directions)
        return _dedupe(_unit_rows(np.vstack(dirs)))

    def free_directions(self, part: str, rest: frozenset[str]) -> list[np.ndarray]:
        """The sampled directions along which `part` leaves `rest` free."""
        return [d for d in self.candidate_directions(part, rest) if self.sweep(part, rest, d) is None]

    # -- a subassembly on the table -----------------------------------------------------------------------------
    def world_poses(self, X_WB: np.ndarray, base: str, subset) -> dict[str, np.ndarray]:
        """Poses in W of `subset` when the base is at X_WB."""
        X_W1 = X_WB @ np.linalg.inv(self.X_1P[base])
        return {n: X_W1 @ self.X_1P[n] for n in subset}

    def resting(self, base: str, placement: Placement, X_WB: np.ndarray, subset) -> tuple[float, str]:
        """(stability margin m, "") of a subassembly on the table, or (-inf, why it cannot stand there)."""
        subset = sorted(subset)           # a fixed order: the first reason found does not depend on hashing
        poses = self.world_poses(X_WB, base, subset)
        h_t = self.world.table.height_m
        for n in subset:
            if n == base:
                continue
            hit = _first_hit(self.bvh[n], self.bvh_contact[n], poses[n], self.env)
            if hit is not None:
                return -math.inf, f"{n} intersects {hit}"
        cos_tol = math.cos(self.s.support_angle_rad)
        up = {n: _horizontal_triangles(self.parts[n], poses[n], True, cos_tol) for n in subset}
        margin = math.inf
        total_m, total = 0.0, np.zeros(3)
        table_contacts = []
        for n in subset:
            part, X = self.parts[n], poses[n]
            com = X[:3, :3] @ part.com + X[:3, 3]
            total_m += part.mass_kg
            total += part.mass_kg * com
            if n == base:
                continue
            down, h_down = _horizontal_triangles(part, X, False, cos_tol)
            support = [p for m in subset if m != n for p in _contact_points(down, h_down, *up[m], self.tol)]
            on_table = [t for t, h in zip(down, h_down) if abs(h - h_t) <= self.tol]
            table_contacts += on_table
            m = _margin(support + on_table, com[:2])
            if m == -math.inf:
                return m, f"{n} has no horizontal support"
            if m < self.s.com_margin_m:
                return -math.inf, f"{n}'s COM is {-m * 1e3:.1f} mm outside its support polygon"
            margin = min(margin, m)
        base_part = self.parts[base]
        com_b = X_WB[:3, :3] @ base_part.com + X_WB[:3, 3]
        m = _margin([placement.support_polygon_T + com_b[:2]] + table_contacts, (total / total_m)[:2])
        if m < self.s.com_margin_m:
            return -math.inf, f"combined COM is {-m * 1e3:.1f} mm outside the support polygon of {base}"
        return min(margin, m), ""


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1)))


def expected_regrasps(X_start: np.ndarray, X_goal: np.ndarray, settings: SequenceSettings) -> int:
    """Regrasps a part is expected to need: 0 if it keeps its up direction, 1 beyond 30 deg, 2 beyond 120 deg."""
    a = _angle(X_start[2, :3], X_goal[2, :3])      # the world's z in each part frame
    return int(a > settings.regrasp_angle_rad[0]) + int(a > settings.regrasp_angle_rad[1])


def assembly_sequences(parts: dict[str, PartModel], X_1P: dict[str, np.ndarray], world: CollisionWorld,
                       settings: SequenceSettings = SequenceSettings(),
                       initial_poses: dict[str, np.ndarray] | None = None) -> SequenceLevel:
    """Every executable (order, base placement) ranked best first, and every rejected order with its reason.

    `initial_poses` (X_WP on the table) feed the regrasp estimate of the ranking; without them it counts zero.
    """
    if len(parts) < 2:
        raise AssemblyError(f"need at least two parts to sequence; got {list(parts)}")
    dis = Disassembly(parts, X_1P, world, settings)
    placements = {n: stable_placements(p, ratio=settings.stability_ratio) for n, p in parts.items()}
    # the up direction of each candidate base placement, in the assembly frame, is sampled too
    ups = [X_1P[n][:3, :3] @ (-pl.normal_P) for n in parts for pl in placements[n]]
    dis.extra_directions = _dedupe(_unit_rows(np.array(ups)))
    h_t = world.table.height_m
    found: list[SequenceCandidate] = []
    rejected: list[Rejection] = []
    names = tuple(parts)
    for base in names:
        for pl in placements[base]:
            X_WT = np.eye(4)
            X_WT[:3, 3] = (*settings.assembly_xy_m, h_t)
            X_WB = X_WT @ pl.X_TP
            u = X_1P[base][:3, :3] @ (-pl.normal_P)           # up (+z_W) in the assembly frame
            _search(dis, base, pl, X_WB, u, frozenset(names), (), found, rejected, {})
    for c in found:
        poses = dis.world_poses(c.X_WB, c.base, c.order)
        c.base_mass_kg = parts[c.base].mass_kg
        c.min_margin_m = min(s.margin_m for s in c.steps)
        if initial_poses is not None:
            c.expected_regrasps = sum(expected_regrasps(np.asarray(initial_poses[n]), poses[n], settings)
                                      for n in c.order)
    found.sort(key=lambda c: c.key)
    for i, c in enumerate(found):
        c.rank = i
    removal = {}
    for (part, rest, d), why in sorted(dis._free.items(), key=lambda kv: (sorted(kv[0][1]), kv[0][0])):
        if why is None:
            removal.setdefault(f"{{{', '.join(sorted(rest))}}} - {part}", []).append(np.round(d, 4).tolist())
    return SequenceLevel(found, rejected, removal)


def _search(dis: Disassembly, base: str, pl: Placement, X_WB: np.ndarray, u: np.ndarray, S: frozenset,
            removed: tuple[str, ...], found: list, rejected: list, stable_memo: dict) -> None:
    """Depth-first disassembly of S (removing along u only) with the base fixed in its placement."""
    if S not in stable_memo:
        stable_memo[S] = dis.resting(base, pl, X_WB, S)
    margin, why = stable_memo[S]
    if margin == -math.inf:
        rejected.append(Rejection(base, pl.id, _order(base, S, removed), f"{_set(S)} cannot stand on the table: {why}"))
        return
    if S == frozenset([base]):
        order = (base,) + tuple(reversed(removed))
        steps, X_W = [], dis.world_poses(X_WB, base, order)
        placed = [base]
        for n in order[1:]:
            placed_set = frozenset(placed + [n])
            steps.append(Step(n, tuple(placed), X_W[n], stable_memo[placed_set][0]))
            placed.append(n)
        found.append(SequenceCandidate(base, pl.id, X_WB, order, steps))
        return
    for p in sorted(S - {base}):
        free = [d for d in dis.free_directions(p, S) if _angle(d, u) <= dis.s.direction_tol_rad]
        if not free:
            blocked = dis.sweep(p, S, u)
            why = blocked or "up is not among its free directions"
            rejected.append(Rejection(base, pl.id, _order(base, S - {p}, removed + (p,)),
                                      f"{p} cannot be inserted into {_set(S - {p})} from above: {why}"))
            continue
        _search(dis, base, pl, X_WB, u, S - {p}, removed + (p,), found, rejected, stable_memo)


def _order(base: str, S: frozenset, removed: tuple[str, ...]) -> tuple[str, ...]:
    """The assembly order known so far: the base, the undecided parts of S as "*", then the removed parts reversed."""
    undecided = len(S - {base})
    if undecided == 1:   # one part left between the base and the decided tail: the order is complete
        return (base, *sorted(S - {base}), *reversed(removed))
    return (base, *("*",) * undecided, *reversed(removed))


def _set(S) -> str:
    return "{" + ", ".join(sorted(S)) + "}"
