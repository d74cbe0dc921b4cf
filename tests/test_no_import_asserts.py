"""Production modules check their facts in tests, not with module-level `assert` (skipped under `python -O`)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MODULES = sorted(p for pkg in ("cell", "drivers", "planner", "perception", "calibration", "scripts")
                 for p in (REPO / pkg).rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_module_level_assert(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    lines = [node.lineno for node in tree.body if isinstance(node, ast.Assert)]
    assert not lines, f"{path.relative_to(REPO)}: module-level assert on line(s) {lines}"
