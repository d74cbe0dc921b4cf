"""`cell view CELL | PLAN.json | RUN.mcap`: the 3-D viewer in the browser (viser, loopback only)."""

from __future__ import annotations

from pathlib import Path

from cell.build import Cell
from cell.errors import CellError

DEMO_CELL = Path(__file__).resolve().parents[1] / "assets" / "demo_cell.yaml"


def load_timeline(target: str | Path, cell_path: str | Path | None = None):
    """(CellScene, Timeline) for a cell file (at rest, parts at their initial poses), a saved plan (played on
    `cell_path`, default the demo cell) or a run log (on the cell named in its metadata, or `cell_path`)."""
    from cell.scene3d import CellScene
    from cell.view.timeline import plan_timeline, run_timeline, static_timeline

    target = Path(target)
    if not target.is_file():
        raise CellError(f"view: {target} does not exist; give a cell YAML, a plan JSON or a run log MCAP")
    suffix = target.suffix.lower()
    if suffix in (".yaml", ".yml"):
        cell = Cell.load(target)
        scene = CellScene(cell)
        return scene, static_timeline(scene, cell.initial_poses(), f"cell {target.name}")
    if suffix == ".json":
        from planner.plan import PlanResult

        scene = CellScene(Cell.load(cell_path or DEMO_CELL))
        return scene, plan_timeline(scene, PlanResult.load(target))
    if suffix == ".mcap":
        if cell_path is None:
            from cell.runlog import read_runlog

            cell_path = read_runlog(target).metadata.get("run", {}).get("cell")
            if cell_path is None or not Path(cell_path).is_file():
                raise CellError(f"view: run log {target} names no cell file that exists ({cell_path}); "
                                f"pass --cell CELL")
        scene = CellScene(Cell.load(cell_path))
        return scene, run_timeline(scene, target)
    raise CellError(f"view: {target.name} is neither a cell (.yaml), a plan (.json) nor a run log (.mcap)")


def open_viewer(scene, timeline, port: int = 8080):
    """Start the viewer's web server on 127.0.0.1:`port` (0: any free port); returns the running Viewer."""
    from cell.view.server import Viewer

    return Viewer(scene, timeline, port=port).open()
