"""The demo variants executed in the MuJoCo cell, closed loop; prints one row per case.

Per case: planned (first plan solved), outcome, physically assembled (the physics' own X_AB error, judged
against the 2 mm / 2 deg tolerance), the camera's measurement of it, re-plans, sim real-time factor while the
physics moved (sim s per wall s of stepping; 0 pacing = as fast as possible), and the wall time of the run.

Then the parts catalogue (scripts/make_catalogue.py, the cases expected solvable): each is planned from its cell
file and executed in the sim open loop (their parts carry no markers, so there is nothing to re-perceive), and
judged by the physics' own X_AB against the cell's CAD X_AB (2 mm / 2 deg), and by how far B's surface lies from
where X_AB puts it (a turn about B's own axis of symmetry moves no surface). Cases made of the demo's block and
peg get the demo's markers and camera and run closed loop. Last, the cold and cached model
generation time of the demo cell (and, with --generation-catalogue, of every catalogue cell).

Run: .venv/bin/python benchmarks/bench_sim.py [--quick] [--demo-only | --catalogue-only] [CASE ...]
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
sys.path[:0] = [str(REPO), str(REPO / "scripts")]

from cell.demo import ASSETS, write_demo_cell  # noqa: E402
from cell.demo_sim import SIM_LEASE_MS, sim_demo  # noqa: E402

# (name, cell source, initial pose overrides, fault switches); the peg-first cell runs on its CAD X_AB (the sim
# teaches by letting the second part settle onto the first, the block cannot settle onto the peg)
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


def demo_rows(cases) -> list[tuple]:
    """One row per demo variant, closed loop."""
    rows = []
    for name, source, poses, faults in cases:
        with tempfile.TemporaryDirectory(prefix="bench-sim-") as tmp:
            out = Path(tmp)
            t = time.perf_counter()
            try:
                cell = write_demo_cell(out, lease_ms=SIM_LEASE_MS, source=source, initial_poses=poses)
                s = sim_demo(out, quiet=True, faults=faults, cell_path=cell,
                             teach_in_sim="peg_first" not in source.name)
            except Exception as exc:  # a case that cannot run is a row, not the end of the benchmark
                rows.append((name, "-", f"error: {exc}"[:60], "-", "-", "-", "-", f"{time.perf_counter() - t:.0f}"))
                continue
            loop = s.get("closed_loop") or {}
            planned = s["base"] is not None
            phys = _judged(s["physics_relative_pose_error_mm"], s["physics_relative_pose_error_deg"])
            cam = ("-" if loop.get("assembled_error_mm") is None
                   else f"{loop['assembled_error_mm']:.2f} mm / {loop['assembled_error_deg']:.2f} deg")
            rows.append((name, "yes" if planned else "no", s["status"], phys, cam, str(len(loop.get("replans", []))),
                         f"{s['sim_real_time_factor']:.1f}x", f"{time.perf_counter() - t:.0f}"))
    return rows


def _judged(mm: float, deg: float) -> str:
    return f"{'yes' if mm <= 2 and deg <= 2 else 'no'} ({mm:.2f} mm / {deg:.2f} deg)"


def catalogue_cell(case, out: Path) -> Path:
    """The case's cell file with a free bridge port and the sim's lease, beside its meshes; a case made of the
    demo's block and peg gets the demo's markers and camera (so it runs closed loop)."""
    import yaml

    from cell.demo import free_port

    doc = yaml.safe_load(case.cell.read_text())
    doc.setdefault("driver", {})["zenoh"] = {"bridge_endpoint": f"tcp/127.0.0.1:{free_port()}",
                                             "lease_ms": SIM_LEASE_MS}
    if tuple(case.names) == ("block", "peg"):
        demo = yaml.safe_load(write_demo_cell(out / case.name, lease_ms=SIM_LEASE_MS).read_text())
        doc["perception"] = demo["perception"]
        for name in case.names:
            doc["parts"][name]["markers"] = demo["parts"][name]["markers"]
    path = out / case.name / "cell_sim.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def run_catalogue_case(case, out: Path) -> dict:
    """Plan one catalogue case, execute it in the sim (closed loop if its parts carry markers, else open loop)
    and measure the physics' X_AB."""
    import numpy as np

    from cell.build import Cell
    from perception.parts import pose_error
    from cell.robot_link import bridge_process, connect_driver
    from cell.sim_cell import SimCamera, observer
    from cell.workflow import run_cell

    cell = Cell.load(catalogue_cell(case, out))
    row = {"case": case.name, "planned": False, "outcome": "-", "error": None, "rtf": None, "replans": "0 (open loop)"}
    with bridge_process(cell, "sim", log_path=out / case.name / "bridge.log") as proc:
        driver = connect_driver(cell, timeout_s=400.0, proc=proc)    # CoACD may run at bridge start (then cached)
        with driver, observer(cell) as obs:
            if cell.config.perception is not None:
                camera = SimCamera(cell, obs)
                outcome = run_cell(cell, driver, scene=camera.source(4), time_factor=None, look=camera.source)
            else:
                outcome = run_cell(cell, driver, time_factor=None)
            final = obs.parts_msg()
    loop = outcome.summary.get("closed_loop")
    if loop is not None:
        row["replans"] = str(len(loop["replans"]))
    row["planned"] = outcome.plan is not None and outcome.plan.solved
    row["outcome"] = outcome.status if outcome.ok else f"{outcome.status} at {outcome.stage}: {outcome.message}"[:70]
    a, b = cell.part_names
    X = {n: np.asarray(v) for n, v in final.poses.items()}
    X_AB = np.linalg.inv(X[a]) @ X[b]
    dt, dr = pose_error(cell.relative_pose(), X_AB)
    row["error"] = (1000 * dt, dr)
    row["shape_mm"] = 1000 * shape_error(cell.parts[b].mesh, cell.relative_pose(), X_AB)
    row["rtf"] = final.busy_sim_s / max(final.busy_wall_s, 1e-9)
    return row


def shape_error(mesh, X_AB_goal, X_AB_seen, n: int = 2000) -> float:
    """How far (m) B's surface at X_AB_seen lies from B's surface at X_AB_goal at worst (both ways, sampled):
    zero for a turn of a part about its own axis of symmetry, which the pose error counts."""
    import numpy as np
    import trimesh

    pts = trimesh.sample.sample_surface_even(mesh, n, seed=0)[0]
    worst = 0.0
    for X_from, X_to in ((X_AB_seen, X_AB_goal), (X_AB_goal, X_AB_seen)):
        T = np.linalg.inv(X_to) @ X_from          # B's points placed by X_from, seen in B's frame placed by X_to
        moved = pts @ T[:3, :3].T + T[:3, 3]
        worst = max(worst, float(np.abs(trimesh.proximity.signed_distance(mesh, moved)).max()))
    return worst


def catalogue_rows(names: list[str] | None) -> tuple[list[tuple], int, int, int]:
    """One row per solvable catalogue case; (rows, solved plans, of them assembled by the pose, by the shape)."""
    from make_catalogue import write_catalogue

    rows, solved, assembled, shape_ok = [], 0, 0, 0
    with tempfile.TemporaryDirectory(prefix="bench-sim-cat-") as tmp:
        out = Path(tmp)
        for case in write_catalogue(out, names):
            if case.expect != "solved":
                continue
            t = time.perf_counter()
            try:
                r = run_catalogue_case(case, out)
            except Exception as exc:  # a case that cannot run is a row, not the end of the benchmark
                rows.append((case.name, "-", f"error: {exc}"[:70], "-", "-", "-", "-",
                             f"{time.perf_counter() - t:.0f}"))
                continue
            ok = r["error"] is not None and r["error"][0] <= 2 and r["error"][1] <= 2
            solved += r["planned"]
            assembled += r["planned"] and ok
            shape_ok += r["planned"] and r["shape_mm"] <= 2
            rows.append((case.name, "yes" if r["planned"] else "no", r["outcome"],
                         _judged(*r["error"]) if r["planned"] else "-", f"{r['shape_mm']:.2f}", r["replans"],
                         f"{r['rtf']:.1f}x" if r["rtf"] else "-", f"{time.perf_counter() - t:.0f}"))
            print("  " + " | ".join(rows[-1]), flush=True)
    return rows, solved, assembled, shape_ok


def generation_rows(names: list[str] | None, demo: bool, catalogue: bool) -> list[tuple]:
    """Model generation (sim world + decomposition + compile) per cell, with an empty cache, then cached."""
    from cell.build import Cell
    from cell.demo import ASSETS
    from cell.sim_cell import sim_world
    from drivers.backends.sim.model import build_model
    from drivers.limits import CONTROLLER_ORDER
    from make_catalogue import write_catalogue

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-sim-gen-") as tmp:
        cells = [("demo", ASSETS / "demo_cell.yaml")] if demo else []
        if catalogue:
            cells += [(c.name, c.cell) for c in write_catalogue(Path(tmp), names) if c.expect == "solved"]
        for name, path in cells:
            cell = Cell.load(path)
            world = sim_world(cell)
            old = os.environ.get("XDG_CACHE_HOME")
            os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="gen-", dir=tmp)
            try:
                t = time.perf_counter()
                sm = build_model(world, CONTROLLER_ORDER)
                cold = time.perf_counter() - t
                t = time.perf_counter()
                build_model(world, CONTROLLER_ORDER)
                warm = time.perf_counter() - t
            finally:
                os.environ["XDG_CACHE_HOME"] = old or ""
            names = [sm.model.geom(g).name for g in range(sm.model.ngeom)]     # the table hull is no piece
            pieces = {p.name: sum(1 for g in range(sm.model.ngeom) if sm.model.geom_bodyid[g] == b
                                  and not names[g].endswith("_table_hull"))
                      for p, b in zip(world.parts, sm.part_bodies.values())}
            rows.append((name, f"{cold:.2f}", f"{warm:.2f}", ", ".join(f"{n} {k}" for n, k in pieces.items())))
    return rows


def _table(head: tuple, rows: list[tuple]) -> None:
    widths = [max(len(str(r[i])) for r in rows + [head]) for i in range(len(head))]
    for r in [head, tuple("-" * w for w in widths)] + rows:
        print(" | ".join(str(c).ljust(w) for c, w in zip(r, widths)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first three demo cases only")
    ap.add_argument("--cases", type=int, default=None, help="the first N demo cases only")
    ap.add_argument("--demo-only", action="store_true")
    ap.add_argument("--catalogue-only", action="store_true")
    ap.add_argument("--generation-catalogue", action="store_true",
                    help="also time every catalogue cell's cold model generation")
    ap.add_argument("catalogue", nargs="*", metavar="CASE",
                    help="catalogue cases to run (default: every solvable one)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    os.environ.setdefault("XDG_CACHE_HOME", tempfile.mkdtemp(prefix="bench-sim-cache-"))
    names = args.catalogue or None
    print(f"load before: {os.getloadavg()}  (2-core machine shared with other jobs)")
    if not args.catalogue_only:
        rows = demo_rows(CASES[:args.cases] if args.cases else CASES[:3] if args.quick else CASES)
        _table(("case", "planned", "outcome", "physically assembled (X_AB error)", "camera X_AB error", "re-plans",
                "sim RTF", "wall s"), rows)
        print(f"load: {os.getloadavg()}")
    if not args.demo_only:
        rows, solved, assembled, shape_ok = catalogue_rows(names)
        _table(("catalogue case", "planned", "outcome", "physically assembled (X_AB error)", "B shape error mm",
                "re-plans", "sim RTF", "wall s"), rows)
        pct = (lambda k: f" ({100 * k / solved:.0f} %)" if solved else "")  # noqa: E731
        print(f"solved catalogue plans assembled in physics (X_AB within 2 mm / 2 deg): {assembled} of {solved}"
              f"{pct(assembled)}; B's shape within 2 mm of its assembled place: {shape_ok} of {solved}{pct(shape_ok)}")
        print(f"load: {os.getloadavg()}")
    _table(("cell", "model generation cold s", "cached s", "convex pieces"),
           generation_rows(names, not args.catalogue_only, args.generation_catalogue))
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
