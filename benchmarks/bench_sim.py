"""The demo variants executed in the MuJoCo cell, closed loop; prints one row per case.

Per case: planned (first plan solved), outcome, physically assembled (the physics' own X_AB error, judged
against the 2 mm / 2 deg tolerance), the camera's measurement of it, re-plans, sim real-time factor while the
physics moved (sim s per wall s of stepping; 0 pacing = as fast as possible), and the wall time of the run.
There is no parts catalogue in the repository yet; its rows would go here.

Run: .venv/bin/python benchmarks/bench_sim.py [--quick]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cell.demo import ASSETS, write_demo_cell  # noqa: E402
from cell.demo_sim import SIM_LEASE_MS, sim_demo  # noqa: E402

# (name, cell source, initial pose overrides, fault switches); the peg-first cell runs on its CAD X_AB (teaching
# it from the recording fails: perception's contact refinement assumes B sits on A)
CASES = [
    ("demo", ASSETS / "demo_cell.yaml", None, ()),
    ("demo peg-first (CAD X_AB)", ASSETS / "demo_cell_peg_first.yaml", None, ()),
    ("demo, peg nudged 2 cm", ASSETS / "demo_cell.yaml", None, ("nudge=peg@0.02,0@0",)),
    ("demo, block nudged 2 cm", ASSETS / "demo_cell.yaml", None, ("nudge=block@0,-0.02@0",)),
    ("demo, block yawed 0 deg", ASSETS / "demo_cell.yaml",
     {"block": {"xyz_m": [0.42, -0.27, -0.15], "rpy_deg": [0, 0, 0]}}, ()),
    ("demo, peg at (0.45, 0.25)", ASSETS / "demo_cell.yaml",
     {"peg": {"xyz_m": [0.45, 0.25, -0.12], "rpy_deg": [0, -90, 0]}}, ()),
    ("demo, peg topples when set down", ASSETS / "demo_cell.yaml", None, ("topple=peg",)),
    ("demo, low friction (mu 0.03)", ASSETS / "demo_cell.yaml", None, ("friction=0.03",)),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first three cases only")
    ap.add_argument("--cases", type=int, default=None, help="the first N cases only")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    os.environ.setdefault("XDG_CACHE_HOME", tempfile.mkdtemp(prefix="bench-sim-cache-"))
    print(f"load before: {os.getloadavg()}  (2-core machine shared with other jobs)")
    rows = []
    cases = CASES[:args.cases] if args.cases else CASES[:3] if args.quick else CASES
    for name, source, poses, faults in cases:
        with tempfile.TemporaryDirectory(prefix="bench-sim-") as tmp:
            out = Path(tmp)
            t = time.perf_counter()
            try:
                cell = write_demo_cell(out, lease_ms=SIM_LEASE_MS, source=source, initial_poses=poses)
                s = sim_demo(out, quiet=True, faults=faults, cell_path=cell,
                             teach_recording="peg_first" not in source.name)
            except Exception as exc:  # a case that cannot run is a row, not the end of the benchmark
                rows.append((name, "-", f"error: {exc}"[:60], "-", "-", "-", "-", f"{time.perf_counter() - t:.0f}"))
                continue
            loop = s.get("closed_loop") or {}
            planned = s["base"] is not None
            phys_ok = s['physics_relative_pose_error_mm'] <= 2 and s['physics_relative_pose_error_deg'] <= 2
            phys = (f"{'yes' if phys_ok else 'no'} "
                    f"({s['physics_relative_pose_error_mm']:.2f} mm / {s['physics_relative_pose_error_deg']:.2f} deg)")
            cam = ("-" if loop.get("assembled_error_mm") is None
                   else f"{loop['assembled_error_mm']:.2f} mm / {loop['assembled_error_deg']:.2f} deg")
            rows.append((name, "yes" if planned else "no", s["status"], phys, cam, str(len(loop.get("replans", []))),
                         f"{s['sim_real_time_factor']:.1f}x", f"{time.perf_counter() - t:.0f}"))
    head = ("case", "planned", "outcome", "physically assembled (X_AB error)", "camera X_AB error", "re-plans",
            "sim RTF", "wall s")
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    for r in [head, tuple("-" * w for w in widths)] + rows:
        print(" | ".join(str(c).ljust(w) for c, w in zip(r, widths)))
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
