"""Benchmark: stable placements and free-space grasps for the demo parts, cold and through the on-disk cache.

Run: `.venv/bin/python benchmarks/bench_grasps.py [--repeats N] [--cache-dir DIR]` (default: a fresh temp dir).
Target on the 2-core project machine: grasp planning < 1 s per part cold.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.cache import GraspCache, cached_grasps, grasp_cache_key
from planner.grasps import GraspSettings, plan_grasps
from planner.gripper import GripperSpec
from planner.parts import load_part
from planner.placements import stable_placements

PARTS = Path(__file__).resolve().parents[1] / "cell" / "assets" / "parts"


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per measurement (median reported)")
    ap.add_argument("--cache-dir", type=Path, default=None, help="grasp cache directory (default: temp dir)")
    args = ap.parse_args()
    gripper, settings = GripperSpec(), GraspSettings()
    with tempfile.TemporaryDirectory() as tmp:
        cache = GraspCache(args.cache_dir or tmp)
        rows = []
        for name in ("block", "peg"):
            part = load_part(PARTS / f"{name}.stl")
            placements_s = _median_s(lambda: stable_placements(part), args.repeats)
            n_placements = len(stable_placements(part))
            cold_s = _median_s(lambda: plan_grasps(part, gripper, settings), args.repeats)
            cache.path(grasp_cache_key(part, gripper, settings)).unlink(missing_ok=True)
            grasps = cached_grasps(part, gripper, settings, cache)  # fills the cache
            cached_s = _median_s(lambda: cached_grasps(part, gripper, settings, cache), args.repeats)
            rows.append((name, len(part.mesh.faces), n_placements, placements_s, len(grasps),
                         float(grasps.widths.min()), float(grasps.widths.max()), cold_s, cached_s))
    print(f"{'part':<6} {'faces':>5} {'placements':>10} {'place ms':>8} {'grasps':>6} {'width mm':>11} "
          f"{'cold ms':>8} {'cached ms':>9}")
    for name, faces, n_pl, pl_s, n_g, wmin, wmax, cold_s, cached_s in rows:
        print(f"{name:<6} {faces:>5} {n_pl:>10} {pl_s * 1e3:>8.1f} {n_g:>6} {wmin * 1e3:>5.1f}-{wmax * 1e3:<5.1f} "
              f"{cold_s * 1e3:>8.1f} {cached_s * 1e3:>9.2f}")
    print(f"settings: mu={settings.mu}, rotations={settings.n_rotations}, samples={settings.n_samples}, "
          f"spacing={settings.sample_spacing_m * 1e3:.1f} mm, edge margin={settings.edge_margin_m * 1e3:.1f} mm; "
          f"median of {args.repeats}")


if __name__ == "__main__":
    main()
