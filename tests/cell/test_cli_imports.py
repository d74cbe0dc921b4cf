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


def _imported_modules(path: Path) -> set[str]:
    import ast

    tree = ast.parse(path.read_text())
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    dynamic = {n.args[0].value for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") ==
               "__import__" and n.args and isinstance(n.args[0], ast.Constant)}
    return names | dynamic | ({"__import__"} if any(isinstance(n, ast.Name) and n.id == "__import__"
                                                     for n in ast.walk(tree)) else set())


def test_the_cli_imports_its_command_groups_plainly_and_none_imports_it_back():
    assert "__import__" not in _imported_modules(ROOT / "cell" / "cli.py")
    back = [p.name for p in (ROOT / "cell").rglob("*.py") if p.name != "cli.py" and "cell.cli" in _imported_modules(p)]
    assert back == [], f"modules importing cell.cli (a cycle through the CLI): {back}"
