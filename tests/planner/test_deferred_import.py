"""Deferred imports: toppra loads without running matplotlib.pyplot, and pyplot still works when used."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(code: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.slow
def test_timing_import_does_not_run_pyplot():
    assert _run("import sys, planner.timing; print('matplotlib.figure' in sys.modules)") == "False"


@pytest.mark.slow
def test_pyplot_works_after_deferral_and_becomes_the_real_module():
    out = _run("import sys, types, planner.timing, toppra.algorithm.algorithm as alg\n"
               "import matplotlib.pyplot as plt\n"
               "fig = plt.figure(); print(type(fig).__name__)\n"
               "print(type(sys.modules['matplotlib.pyplot']) is types.ModuleType)\n"
               "print(alg.plt.close is sys.modules['matplotlib.pyplot'].close)")
    assert out.splitlines() == ["Figure", "True", "True"]


def test_defer_leaves_imported_and_missing_modules_alone():
    out = _run("import sys, json\nfrom planner.deferred_import import defer_module\n"
               "defer_module('json'); defer_module('no_such_module_xyz'); defer_module('no_such_pkg_xyz.sub')\n"
               "print(sys.modules['json'] is json, 'no_such_module_xyz' in sys.modules)")
    assert out == "True False"


@pytest.mark.slow
def test_the_imports_of_cell_plan_run_neither_matplotlib_nor_opencv():
    out = _run("import sys, cell.cli, cell.build, cell.planning, planner.plan_timing, planner.validate\n"
               "print(sorted(m for m in ('matplotlib.rcsetup', 'matplotlib.figure', 'cv2', 'perception.markers')"
               " if m in sys.modules))")
    assert out == "[]"
