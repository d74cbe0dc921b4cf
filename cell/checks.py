"""The cell's pose and configuration checks: the planner's rules (`planner.checks`), raised as CellError."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from cell.errors import CellError
from planner.checks import check_configuration, check_pose
from planner.errors import PlannerError


def _array(value, name: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CellError(f"{name} is not an array of numbers ({exc})") from None


def cell_pose(X, name: str) -> np.ndarray:
    """X as a float64 rigid 4x4 transform (m), else CellError naming `name` and what is wrong."""
    try:
        return check_pose(_array(X, name), name)
    except PlannerError as exc:
        raise CellError(str(exc)) from None


def cell_configuration(q, joint_names: Sequence[str], name: str) -> np.ndarray:
    """q as a finite float64 (nq,) configuration (rad) in `joint_names` order, else CellError naming `name`."""
    try:
        return check_configuration(_array(q, name), joint_names, name)
    except PlannerError as exc:
        raise CellError(str(exc)) from None
