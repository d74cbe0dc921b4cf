"""`cell replay` and `cell calibrate` on real recordings damaged three ways (schema text, message payload, a corrupt
zstd/lz4 chunk), run as the user runs them: a subprocess, whose stderr must start with the one-line reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from damage_mcap import corrupt_first_chunk, rewrite

REPO = Path(__file__).resolve().parents[2]
SCENE = REPO / "tests/data/scene_upright.mcap"          # a camera recording (CDR, ROS 2 schemas)
BOARD = "charuco:9x7:0.04:0.03:DICT_5X5_100"
DAMAGES = {
    "zstd chunk": lambda src, d: corrupt_first_chunk(rewrite(src, d / "z.mcap", "zstd"), d / "damaged.mcap"),
    "lz4 chunk": lambda src, d: corrupt_first_chunk(rewrite(src, d / "l.mcap", "lz4"), d / "damaged.mcap"),
    "schema text": lambda src, d: rewrite(src, d / "damaged.mcap", schema_data=lambda s: b"}{ not a schema \x00\xff"),
    "payload": lambda src, d: rewrite(src, d / "damaged.mcap", payload=lambda topic, b: b[: len(b) // 3]),
}


def _cell(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cell.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=REPO, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


@pytest.fixture(scope="module")
def run_log(tmp_path_factory) -> Path:
    sys.path.insert(0, str(REPO / "tests/cell"))
    from test_runlog import _write_full_run
    path = tmp_path_factory.mktemp("runlog") / "run.mcap"
    _write_full_run(path, SCENE)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("damage", DAMAGES)
def test_calibrate_on_a_damaged_recording_says_why_in_its_first_stderr_line(damage, tmp_path):
    bad = DAMAGES[damage](SCENE, tmp_path)
    r = _cell("calibrate", "intrinsics", "--source", str(bad), "--board", BOARD, "--out", str(tmp_path / "K.yaml"))
    lines = r.stderr.splitlines()
    # no traceback and no library message (libjpeg's "Corrupt JPEG data") before the reason
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert not (tmp_path / "K.yaml").exists()


@pytest.mark.slow
@pytest.mark.parametrize("damage", DAMAGES)
def test_replay_of_a_damaged_run_log_tells_the_story_up_to_the_damage(damage, run_log, tmp_path):
    bad = DAMAGES[damage](run_log, tmp_path)
    r = _cell("replay", str(bad))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    last = r.stdout.splitlines()[-1]
    if damage == "schema text":          # the story does not decode with the stored schemas: all of it is read
        assert "3-D:" in last, r.stdout
    else:
        assert last.startswith("  the file is damaged: reading stopped at "), r.stdout
