"""JSON output of the `cell` commands (`--json`): numpy values and paths written as plain JSON."""

from __future__ import annotations

import json
from pathlib import Path


def print_json(obj) -> None:
    """Print `obj` as indented JSON (numpy arrays and scalars as lists and numbers, paths as strings)."""
    print(json.dumps(obj, indent=2, default=_json_default))


def _json_default(o):
    import numpy as np  # imported here: `cell --help` stays fast

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
