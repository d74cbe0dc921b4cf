"""`cell demo --backend sim`: teach from the teach recording, then run closed-loop in the MuJoCo cell.

The sim bridge runs as a separate process (as fast as possible); the camera renders the simulated parts with the
synthetic renderer; the workflow perceives, plans, executes in physics, re-perceives before each pick and after
each lift, and measures the assembled pair. The physics' own relative pose (sim-only key) is reported beside it.
"""

from __future__ import annotations

import json
import sys
from types import SimpleNamespace
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from cell.build import Cell
from perception.parts import pose_error
from cell.demo import RECORDINGS, TEACH_RECORDING, demo_summary, write_demo_cell
from cell.errors import CellError

SIM_LEASE_MS = 3000     # the physics bridge shares a small machine's CPU with perception and planning


def run_sim_demo(out_dir: Path | None = None, as_json: bool = False, faults: tuple[str, ...] = (),
                 cell_path: Path | None = None) -> int:
    """The demo in physics; exit code 0 only when the pair is assembled within tolerance."""
    summary = sim_demo(out_dir, as_json, faults, cell_path)
    print(json.dumps(summary, indent=2) if as_json else format_sim_summary(summary))
    return 0 if summary["status"] == "assembled" else 1


def sim_demo(out_dir: Path | None = None, quiet: bool = False, faults: tuple[str, ...] = (),
             cell_path: Path | None = None, teach_recording: bool = True) -> dict:
    """The sim demo's summary. `cell_path`: a cell file whose teach file may be written (default: a copy of the
    demo cell in out_dir); `teach_recording` False uses the cell's own X_AB instead of teaching it."""
    """Run the sim demo and return its summary (also what the tests and the benchmark read)."""
    from cell.robot_link import bridge_process, connect_driver
    from cell.runlog import TEACH_TOPIC, RunLog
    from cell.sim_cell import SimCamera, observer
    from cell.vision import open_source, teach
    from cell.workflow import run_cell

    t0 = time.perf_counter()
    out_dir = Path(out_dir or Path("demo-out") / datetime.now().strftime("sim-%Y%m%d-%H%M%S")).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    if not (RECORDINGS / TEACH_RECORDING).is_file():
        raise CellError(f"demo recording {RECORDINGS / TEACH_RECORDING} is missing; regenerate it with "
                        f"`python scripts/make_test_data.py` from a clone of the repository")
    cell = Cell.load(write_demo_cell(out_dir, lease_ms=SIM_LEASE_MS) if cell_path is None else cell_path)

    def say(stage: str, message: str, data: dict | None = None) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - t0:5.1f} s] {stage:<8} {message}", file=sys.stderr, flush=True)

    with RunLog(out_dir / "run.mcap", {"cell": str(cell.path), "demo": "sim"}) as log, \
            bridge_process(cell, "sim", log_path=out_dir / "bridge.log", faults=faults,
                           enable_fault_key=True) as proc:
        log.event("start", f"sim demo in {out_dir}")
        if teach_recording:
            say("teach", f"teaching X_AB from {TEACH_RECORDING}")
            taught = teach(cell, open_source(cell, RECORDINGS / TEACH_RECORDING), source_name=TEACH_RECORDING)
            log.json(TEACH_TOPIC, {"X_AB": taught.X_AB, "info": taught.info, "path": str(taught.path)})
            log.event("teach", f"taught X_AB from {taught.n_used} of {taught.n_frames} frames", **taught.info)
        else:
            taught = SimpleNamespace(X_AB=cell.relative_pose(), n_used=0)
        driver = connect_driver(cell, timeout_s=60.0, proc=proc)      # the model is generated at bridge start
        with driver, observer(cell) as obs:
            camera = SimCamera(cell, obs)
            _, sim_t0 = obs.part_poses()
            wall0 = time.perf_counter()
            outcome = run_cell(cell, driver, runlog=log, scene=camera.source(4), X_AB=taught.X_AB,
                               time_factor=None, on_event=say, look=camera.source)
            wall = time.perf_counter() - wall0
            final = obs.parts_msg()
            true_poses, sim_t1 = {n: np.asarray(X) for n, X in final.poses.items()}, final.sim_time_s
            contacts = sorted({f"{c.a}-{c.b}" for c in obs.contacts if c.kind == "begin"})
    a, b = cell.part_names
    dt, dr = pose_error(taught.X_AB, np.linalg.inv(true_poses[a]) @ true_poses[b])
    summary = demo_summary(outcome, taught, cell, time.perf_counter() - t0, out_dir)
    summary.pop("storyboard", None)
    summary.update(
        closed_loop=outcome.summary.get("closed_loop"),
        physics_relative_pose_error_mm=round(1000 * dt, 3), physics_relative_pose_error_deg=round(dr, 3),
        physics_true_poses={n: np.round(X, 5).tolist() for n, X in true_poses.items()},
        sim_time_s=round(sim_t1 - sim_t0, 2), run_wall_time_s=round(wall, 2),
        sim_real_time_factor=round(final.busy_sim_s / max(final.busy_wall_s, 1e-9), 2),
        sim_contacts_begun=contacts, faults=list(faults))
    return summary


def format_sim_summary(s: dict) -> str:
    loop = s.get("closed_loop") or {}
    lines = [f"sim demo {s['status']}: {s['message']}",
             f"  taught X_AB = {s['taught_X_AB_mm']} mm from {s['teach_frames_used']} frames; base {s['base']}",
             f"  re-plans: {len(loop.get('replans', []))}, looks: {loop.get('looks')}",
             f"  camera-measured X_AB error: {loop.get('assembled_error_mm')} mm / "
             f"{loop.get('assembled_error_deg')} deg",
             f"  physics X_AB error:         {s['physics_relative_pose_error_mm']} mm / "
             f"{s['physics_relative_pose_error_deg']} deg",
             f"  sim time {s['sim_time_s']} s in {s['run_wall_time_s']} s of wall time (perceive, plan, execute); "
             f"demo wall time {s['wall_time_s']} s; physics {s['sim_real_time_factor']}x real time while moving",
             f"  run log: {s['run_log']}"]
    return "\n".join(lines)
