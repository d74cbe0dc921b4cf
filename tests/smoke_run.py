"""Run a repository script as a subprocess with the test's python, bounded in time (shared by the smoke tests)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 540.0   # a bound for a loaded machine; at low load each script takes a few seconds


def script_env(cache_dir: Path) -> dict[str, str]:
    """The environment for a script: this checkout first on the path, a private planner cache."""
    return {**os.environ, "PYTHONPATH": str(REPO), "XDG_CACHE_HOME": str(cache_dir), "MPLBACKEND": "Agg"}


def run_script(script: str, *args: str, env: dict[str, str], code: str | None = None) -> str:
    """Run REPO/script with args (or `python -c code script args`); assert exit 0 and return stdout."""
    cmd = [sys.executable, *(["-c", code] if code else []), str(REPO / script), *args]
    out = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert out.returncode == 0, f"{script} {' '.join(args)}: exit {out.returncode}\n{out.stderr[-3000:]}"
    return out.stdout


def rows(text: str, pattern: str) -> list[str]:
    """The lines of text that match the regular expression pattern from their start."""
    return [line for line in text.splitlines() if re.match(pattern, line)]
