"""`cell demo`: teach-then-run on the bundled demo cell with its recorded camera data and the simulated robot.

It works on a copy of the demo cell written into the output folder (so the teach file lands there, not in the
installed package), on a free loopback port. The mock bridge runs as a separate process and is always ended.
"""

from __future__ import annotations

import json
import socket
import sys
import time
from datetime import datetime
from pathlib import Path

import yaml

from cell.build import Cell
from cell.config import _resolve
from cell.errors import CellError

ASSETS = Path(__file__).resolve().parent / "assets"
DEMO_CELL = ASSETS / "demo_cell.yaml"
RECORDINGS = Path(__file__).resolve().parents[1] / "tests" / "data"
TEACH_RECORDING = "teach.mcap"
SCENE_RECORDING = "scene_regrasp.mcap"
DEMO_TIME_FACTOR = 8.0      # the simulated robot runs 8x faster than real time


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_demo_cell(out_dir: Path, port: int | None = None, lease_ms: int | None = None, source: Path = DEMO_CELL,
                    initial_poses: dict[str, dict] | None = None) -> Path:
    """A copy of a bundled cell (default the demo cell) with absolute asset paths, its teach file in `out_dir`,
    the bridge on `port`; `initial_poses` ({part: {xyz_m, rpy_deg}}) replaces parts' initial poses."""
    doc = _resolve(yaml.safe_load(Path(source).read_text()), ASSETS)
    for name, pose in (initial_poses or {}).items():
        doc["parts"][name]["initial_pose"] = pose
    doc["assembly"]["teach_file"] = str(out_dir / "teach.yaml")
    doc.setdefault("driver", {}).setdefault("zenoh", {})["bridge_endpoint"] = f"tcp/127.0.0.1:{port or free_port()}"
    if lease_ms is not None:
        doc["driver"]["zenoh"]["lease_ms"] = lease_ms
    path = out_dir / "demo_cell.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def demo_summary(outcome, teach, cell: Cell, wall_s: float, out_dir: Path) -> dict:
    plan = outcome.plan
    tried = [{"base": t.base, "candidate": t.candidate, "part": t.part, "arm": t.arm, "outcome": t.outcome,
              "reason": t.reason}
             for t in (plan.trace if plan else []) if t.outcome in ("rejected", "failed", "repair")]
    return {
        "status": outcome.status, "message": outcome.message,
        "taught_X_AB_mm": [round(float(1000 * v), 2) for v in teach.X_AB[:3, 3]],
        "teach_frames_used": teach.n_used,
        "base": plan.base if plan else None,
        "candidates_tried_and_failed": tried,
        "parts": outcome.summary.get("parts", {}),
        "planning_time_s": round(outcome.timings_s.get("plan", 0.0), 2),
        "robot_cycle_time_s": outcome.summary.get("cycle_time_s"),
        "wall_time_s": round(wall_s, 1),
        "run_log": str(out_dir / "run.mcap"), "storyboard": str(out_dir / "storyboard.png"),
    }


def format_demo_summary(s: dict) -> str:
    lines = [f"demo {s['status']}: {s['message']}",
             f"  taught X_AB = {s['taught_X_AB_mm']} mm from {s['teach_frames_used']} frames",
             f"  base: {s['base']}"]
    rejected = [t for t in s["candidates_tried_and_failed"] if t["outcome"] == "rejected"]
    others = [t for t in s["candidates_tried_and_failed"] if t["outcome"] != "rejected"]
    if rejected:
        by_reason: dict[str, int] = {}
        for t in rejected:
            by_reason[t["reason"].split(" ")[0]] = by_reason.get(t["reason"].split(" ")[0], 0) + 1
        lines.append("  candidates rejected at the assembly level: "
                     + ", ".join(f"{n} {r}" for r, n in sorted(by_reason.items())))
    for t in others:
        lines.append(f"  tried base {t['base']} candidate {t['candidate']}, {t['part']} with the {t['arm']} arm: "
                     f"{t['outcome']} ({t['reason']})")
    for name, p in s["parts"].items():
        lines.append(f"  {name:<6} {p['arm']} arm, {p['regrasps']} regrasp(s) via {' -> '.join(p['placements'])}")
    lines += [f"  planning time {s['planning_time_s']} s, robot cycle time {s['robot_cycle_time_s']} s, "
              f"demo wall time {s['wall_time_s']} s",
              f"  run log:    {s['run_log']}", f"  storyboard: {s['storyboard']}"]
    return "\n".join(lines)


def run_demo(out_dir: Path | None = None, as_json: bool = False, backend: str = "mock") -> int:
    """Teach from the teach recording, perceive a scene that needs a regrasp, plan, time and run on the mock
    (recorded scene) or in the MuJoCo sim (the camera renders the simulated parts; closed loop)."""
    if backend == "sim":
        from cell.demo_sim import run_sim_demo

        return run_sim_demo(out_dir, as_json)
    from cell.pictures import plan_storyboard
    from cell.robot_link import bridge_process, connect_driver
    from cell.runlog import TEACH_TOPIC, RunLog
    from cell.vision import open_source, teach
    from cell.workflow import run_cell

    t0 = time.perf_counter()
    out_dir = Path(out_dir or Path("demo-out") / datetime.now().strftime("%Y%m%d-%H%M%S")).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in (TEACH_RECORDING, SCENE_RECORDING):
        if not (RECORDINGS / name).is_file():
            raise CellError(f"demo recording {RECORDINGS / name} is missing; regenerate it with "
                            f"`python scripts/make_test_data.py` from a clone of the repository")
    cell = Cell.load(write_demo_cell(out_dir))

    def say(stage: str, message: str, data: dict | None = None) -> None:
        if not as_json:
            print(f"[{time.perf_counter() - t0:5.1f} s] {stage:<8} {message}", file=sys.stderr, flush=True)

    with RunLog(out_dir / "run.mcap", {"cell": str(cell.path), "demo": "true"}) as log, \
            bridge_process(cell, "mock", time_factor=DEMO_TIME_FACTOR, log_path=out_dir / "bridge.log") as proc:
        log.event("start", f"demo in {out_dir}")
        say("teach", f"teaching X_AB from {TEACH_RECORDING}")
        log.reference("/recordings/teach", RECORDINGS / TEACH_RECORDING)
        taught = teach(cell, open_source(cell, RECORDINGS / TEACH_RECORDING), source_name=TEACH_RECORDING)
        log.json(TEACH_TOPIC, {"X_AB": taught.X_AB, "info": taught.info, "path": str(taught.path)})
        log.event("teach", f"taught X_AB from {taught.n_used} of {taught.n_frames} frames", **taught.info)
        say("teach", f"X_AB translation {[round(float(1000 * v), 2) for v in taught.X_AB[:3, 3]]} mm "
                     f"({taught.n_used} frames)")
        log.reference("/recordings/scene", RECORDINGS / SCENE_RECORDING)
        driver = connect_driver(cell, proc=proc)
        with driver:
            outcome = run_cell(cell, driver, runlog=log, scene=open_source(cell, RECORDINGS / SCENE_RECORDING),
                               X_AB=taught.X_AB, time_factor=DEMO_TIME_FACTOR, on_event=say)
        if outcome.plan is not None and outcome.plan.solved:
            plan_storyboard(cell, outcome.plan, out_dir / "storyboard.png")
    summary = demo_summary(outcome, taught, cell, time.perf_counter() - t0, out_dir)
    print(json.dumps(summary, indent=2) if as_json else format_demo_summary(summary))
    return 0 if outcome.ok else 1
