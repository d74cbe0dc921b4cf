"""Production modules: no module-level `assert` (skipped under `python -O`; facts are checked in tests), no
import of `tests` (what a script or benchmark needs lives in the package it serves), and one-way package arrows:
cell -> the four libraries, perception -> calibration, nothing back."""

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


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_import_of_the_tests(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
    bad = [n for n in names if n == "tests" or n.startswith("tests.")]
    assert not bad, f"{path.relative_to(REPO)} imports {bad} from the test suite"


# what each library package may import of ours (cell, scripts and benchmarks may import all of them)
MAY_IMPORT = {"calibration": set(), "perception": {"calibration"}, "planner": set(), "drivers": set()}
OURS = {"calibration", "perception", "planner", "drivers", "cell"}


def _imported(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module and not n.level]
    return {n.split(".")[0] for n in names}


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_package_arrows_point_one_way(package):
    bad = {str(p.relative_to(REPO)): sorted((_imported(p) & OURS) - {package} - MAY_IMPORT[package])
           for p in (REPO / package).rglob("*.py")}
    assert not {p: b for p, b in bad.items() if b}, f"{package} may import only {sorted(MAY_IMPORT[package])}"


def test_perception_has_no_collision_library_of_its_own():
    """Teach's contact refinement is given the planner's overlap test by the cell."""
    bad = [str(p.relative_to(REPO)) for p in (REPO / "perception").rglob("*.py") if _imported(p) & {"coal", "fcl"}]
    assert not bad


@pytest.mark.slow
def test_importing_the_planner_leaves_other_loggers_alone():
    """Library code does not configure loggers at import: the CLI quiets toppra, importing planner.timing does not."""
    import logging
    import subprocess
    import sys
    code = ("import logging; import planner.timing; import toppra; "
            "print(logging.getLogger('toppra').level)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(logging.NOTSET), f"toppra's logger level set at import: {out.stdout}"


def test_the_cli_quiets_toppra_even_when_verbose(tmp_path):
    import logging
    from cell import cli
    logging.getLogger("toppra").setLevel(logging.NOTSET)
    assert cli._main(["-v", "plan", str(tmp_path / "missing.yaml")]) == 2     # fails on the missing cell file
    assert logging.getLogger("toppra").level == logging.WARNING
