"""Teach the assembled relative pose X_AB from frames showing both parts assembled, with optional contact refinement.

Per frame X_AB = inv(X_CA) @ X_CB (camera frame C cancels, so no extrinsic calibration is needed); frames are fused
with the robust SE(3) mean of perception.parts. Lengths in metres, angles in radians. The contact refinement asks
an overlap test it is given (the cell passes the planner's collision check), so perception needs no collision
library of its own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from perception.errors import PerceptionError
from perception.parts import PartPose, fuse_poses


@dataclass
class TeachResult:
    """The taught X_AB, the frames used out of those seen, the spreads (m, rad) and per-frame rejections."""

    X_AB: np.ndarray
    n_used: int
    n_frames: int
    spread_t_m: float
    spread_r_rad: float
    rejected: list[str] = field(default_factory=list)
    contact_shift_m: float = 0.0


def teach_relative_pose(per_frame: list[dict[str, PartPose]], part_a: str, part_b: str, min_frames: int = 5,
                        max_spread_t_m: float = 0.002, max_spread_r_rad: float = np.radians(1.0)) -> TeachResult:
    """X_AB from per-frame part poses (PartPose by part name); refuses with the reason if too few agree."""
    X_AB, frames, rejected = [], [], []
    for i, poses in enumerate(per_frame):
        a, b = poses.get(part_a), poses.get(part_b)
        missing = [p for p, est in ((part_a, a), (part_b, b)) if est is None or not est.found]
        if missing:
            why = "; ".join(f"{p}: {poses[p].reason if p in poses else 'not in layouts'}" for p in missing)
            rejected.append(f"frame {i}: {why}")
            continue
        X_AB.append(np.linalg.inv(a.X_CP) @ b.X_CP)
        frames.append(i)
    if len(X_AB) < min_frames:
        raise PerceptionError(f"cannot teach X_{part_a}{part_b}: only {len(X_AB)} of {len(per_frame)} frames show "
                              f"both parts (need {min_frames}); " + ("; ".join(rejected[:3]) or "no frames"))
    fused = fuse_poses(np.array(X_AB))
    if fused.n_used < min_frames:
        raise PerceptionError(f"cannot teach X_{part_a}{part_b}: only {fused.n_used} of the {len(X_AB)} frames showing "
                              f"both parts agree (need {min_frames}; agreeing frames "
                              f"{[frames[i] for i in np.flatnonzero(fused.inliers)]}); the parts may have moved "
                              f"relative to each other")
    if fused.spread_t_m > max_spread_t_m or fused.spread_r_rad > max_spread_r_rad:
        raise PerceptionError(f"cannot teach X_{part_a}{part_b}: the consistent frames still spread "
                              f"{1000 * fused.spread_t_m:.2f} mm / {np.degrees(fused.spread_r_rad):.2f} deg, limits "
                              f"{1000 * max_spread_t_m:.1f} mm / {np.degrees(max_spread_r_rad):.1f} deg")
    rejected += [f"frame {frames[i]}: X_{part_a}{part_b} disagrees with the other frames"
                 for i in np.flatnonzero(~fused.inliers)]
    return TeachResult(fused.X, fused.n_used, len(per_frame), fused.spread_t_m, fused.spread_r_rad, rejected)


# overlap(mesh_a, mesh_b) -> overlaps(X_AB): whether B at X_AB (4x4, A's frame) overlaps A (A at the identity);
# made once per pair of meshes, then asked for many poses
OverlapTest = Callable[[trimesh.Trimesh, trimesh.Trimesh], Callable[[np.ndarray], bool]]


def refine_to_contact(mesh_a: trimesh.Trimesh, mesh_b: trimesh.Trimesh, X_AB: np.ndarray, overlap: OverlapTest,
                      direction_A=(0.0, 0.0, 1.0), max_shift_m: float = 0.005,
                      tol_m: float = 1e-5) -> tuple[np.ndarray, float]:
    """Shift B along direction_A (unit, frame A: B's insertion axis, away from A) to just touch A without overlap.

    Returns (X_AB refined, signed shift in metres). Raises when no contact lies within max_shift_m either way.
    """
    overlaps = overlap(mesh_a, mesh_b)
    d = np.asarray(direction_A, float)
    d = d / np.linalg.norm(d)

    def shifted(s: float) -> np.ndarray:
        X = X_AB.copy()
        X[:3, 3] += s * d
        return X

    def hits(s: float) -> bool:
        return bool(overlaps(shifted(s)))

    # bracket [lo, hi] with lo colliding and hi free; the contact is at hi once the bracket is tight
    if hits(0.0):
        lo, hi = 0.0, None
        for s in (5e-4, 1e-3, 2e-3, max_shift_m):
            if not hits(s):
                hi = s
                break
            lo = s
        if hi is None:
            raise PerceptionError(f"X_AB penetrates by more than {1000 * max_shift_m:.1f} mm along {d.tolist()}; "
                                  f"re-teach or give X_AB from CAD")
    else:
        hi, lo = 0.0, None
        for s in (-5e-4, -1e-3, -2e-3, -max_shift_m):
            if hits(s):
                lo = s
                break
            hi = s
        if lo is None:
            raise PerceptionError(f"the parts do not touch within {1000 * max_shift_m:.1f} mm along {d.tolist()} "
                                  f"at the taught X_AB; re-teach or give X_AB from CAD")
    while abs(hi - lo) > tol_m:
        mid = 0.5 * (lo + hi)
        if hits(mid):
            lo = mid
        else:
            hi = mid
    return shifted(hi), float(hi)


@dataclass
class AssemblyTeachResult:
    """Every part's taught pose X_1P in the first part's frame (the first's is the identity), per-part results."""

    poses: dict[str, np.ndarray]
    per_part: dict[str, TeachResult]
    contact_shift_m: dict[str, float] = field(default_factory=dict)

    @property
    def n_used(self) -> int:
        """Frames that showed every part (the fewest over the parts)."""
        return min(r.n_used for r in self.per_part.values())


def teach_assembled_poses(per_frame: list[dict[str, PartPose]], parts: list[str], **limits) -> AssemblyTeachResult:
    """X_1P of every part from per-frame part poses of the whole assembly in one view, each fused over the frames
    (`teach_relative_pose` against the first part, with its limits); refuses naming the part that fails."""
    if len(parts) < 2:
        raise PerceptionError(f"need at least two parts to teach; got {parts}")
    first = parts[0]
    per_part = {p: teach_relative_pose(per_frame, first, p, **limits) for p in parts[1:]}
    poses = {first: np.eye(4), **{p: r.X_AB for p, r in per_part.items()}}
    return AssemblyTeachResult(poses, per_part)


def refine_assembly_to_contact(meshes: dict[str, trimesh.Trimesh], poses: dict[str, np.ndarray],
                               overlap: OverlapTest, direction_1=(0.0, 0.0, 1.0), max_shift_m: float = 0.005,
                               tol_m: float = 1e-5) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Nudge the parts one by one along direction_1 (the first part's frame) to touch the ones below them.

    The parts settle in the order of their highest point along direction_1, lowest first (a stack settles from
    the bottom: a pin whose head rests on a spacer settles after the spacer, though its shaft reaches lower);
    each is shifted onto the union of the first part and those already settled, with `refine_to_contact`.
    Returns (poses, shift per part, m).
    """
    names = list(poses)
    first = names[0]
    d = np.asarray(direction_1, float) / np.linalg.norm(direction_1)
    out, shifts = {first: np.asarray(poses[first], float)}, {}

    def top(n: str) -> float:
        X = np.asarray(poses[n], float)
        return float(np.max((meshes[n].vertices @ X[:3, :3].T + X[:3, 3]) @ d))

    for name in sorted(names[1:], key=top):
        below = trimesh.util.concatenate([meshes[n].copy().apply_transform(X) for n, X in out.items()])
        try:
            out[name], shifts[name] = refine_to_contact(below, meshes[name], np.asarray(poses[name], float), overlap,
                                                        d, max_shift_m, tol_m)
        except PerceptionError as exc:
            raise PerceptionError(f"part {name}: {exc}") from exc
    return {n: out[n] for n in names}, shifts
