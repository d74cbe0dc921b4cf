"""What produced a run log or a saved plan: the project version, the effective cell config and the planner options."""

from __future__ import annotations

import dataclasses
import json
from importlib import metadata
from pathlib import Path

import numpy as np

from cell.build import Cell
from cell.runlog import PROVENANCE_TOPIC
from planner.plan import PlanResult

__all__ = ["PROVENANCE_TOPIC", "plan_provenance", "project_version", "provenance", "save_plan"]

PROVENANCE_KEY = "provenance"         # the top-level key of a saved plan file (the planner ignores it)


def project_version() -> str:
    """The installed assembly-cell version, or 'unknown' when the package metadata is absent."""
    try:
        return metadata.version("assembly-cell")
    except metadata.PackageNotFoundError:
        return "unknown"


def provenance(cell: Cell, time_limit_s: float | None = None, handover: bool | None = None) -> dict:
    """The project version, the cell file's path and its config after defaults, and the planner options it yields."""
    from cell.planning import planner_options

    options = planner_options(cell, time_limit_s, handover)
    return {"version": project_version(), "cell_file": str(cell.path),
            "cell_config": cell.config.model_dump(mode="json"),
            "planner_options": json.loads(json.dumps(dataclasses.asdict(options), default=_plain))}


def _plain(o):
    if isinstance(o, (np.ndarray, np.generic)):
        return o.tolist()
    return str(o)                     # paths, enums' names are their values' strings


def save_plan(plan: PlanResult, path: str | Path, cell: Cell, time_limit_s: float | None = None,
              handover: bool | None = None) -> Path:
    """Write the plan file with its provenance beside the plan (PlanResult.load reads it unchanged)."""
    path = Path(path)
    path.write_text(json.dumps({**plan.to_dict(), PROVENANCE_KEY: provenance(cell, time_limit_s, handover)}))
    return path


def plan_provenance(path: str | Path) -> dict | None:
    """The provenance a saved plan file carries, or None for a file written without it."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return doc.get(PROVENANCE_KEY) if isinstance(doc, dict) else None
