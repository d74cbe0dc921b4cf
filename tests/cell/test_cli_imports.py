"""The `cell` CLI starts fast: building the parser and `--help` import no heavy library."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("numpy", "scipy", "zenoh", "pydantic", "yaml", "toppra", "matplotlib", "trimesh", "pinocchio", "ompl")


def _run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)


def test_parser_imports_no_heavy_library():
    out = _run("import sys, cell.cli; cell.cli.build_parser(); "
               f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"building the parser imported {out.stdout.strip()}"


def test_help_lists_every_command_without_heavy_imports():
    out = _run("import sys, cell.cli\n"
               "try:\n    cell.cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
               f"print('HEAVY:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))")
    assert out.returncode == 0, out.stderr
    for command in ("plan", "run", "serve", "remote", "perceive", "teach", "calibrate"):
        assert command in out.stdout
    assert out.stdout.strip().endswith("HEAVY:"), out.stdout.splitlines()[-1]
