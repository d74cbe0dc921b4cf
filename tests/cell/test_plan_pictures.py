"""`cell plan --plot` and `--view`, `cell view`, progress on stderr, and the storyboard's plain-word frames."""

from __future__ import annotations

import io
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from cell.build import Cell
from cell.cli import main
from cell.pictures import plan_keyframes
from cell.planning import plan_cell, time_and_check
from cell.progress import StageLog

DEMO = str(Path(__file__).resolve().parents[2] / "cell" / "assets" / "demo_cell.yaml")


class Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(scope="module")
def demo_plan():
    cell = Cell.load(DEMO)
    plan = plan_cell(cell)
    assert plan.solved
    time_and_check(cell, plan)
    return cell, plan


def test_stage_log_says_stages_and_heartbeats_on_a_terminal_only():
    tty, pipe = Tty(), io.StringIO()
    log = StageLog(stream=tty, heartbeat_s=0.05)
    with log.working("plan", "planning"):
        time.sleep(0.3)
    log.say("plan", "solved")
    lines = tty.getvalue().splitlines()
    assert lines[0].endswith("plan       planning") and lines[0].startswith("[")
    assert any("still planning" in line for line in lines[1:-1]) and lines[-1].endswith("solved")
    quiet = StageLog(stream=pipe, heartbeat_s=0.05)
    with quiet.working("plan", "planning"):
        time.sleep(0.1)
    assert pipe.getvalue() == ""


@pytest.mark.slow
def test_plan_plot_writes_the_timing_plot_and_shows_progress(tmp_path, capsys, monkeypatch):
    err = Tty()
    monkeypatch.setattr("sys.stderr", err)
    plot = tmp_path / "timing.png"
    assert main(["plan", DEMO, "--plot", str(plot)]) == 0
    progress = err.getvalue()
    assert "] plan       planning" in progress and "] time       timing" in progress
    assert f"timing plot {plot}" in progress and f"timing plot: {plot}" in capsys.readouterr().out
    img = cv2.imread(str(plot), cv2.IMREAD_COLOR)
    assert img.shape[:2] == (900, 1500) and img.std() > 20


def test_candidates_show_progress_on_a_terminal(capsys, monkeypatch):
    err = Tty()
    monkeypatch.setattr("sys.stderr", err)
    assert main(["candidates", DEMO]) == 0
    assert "] candidates 14 candidates" in err.getvalue()


@pytest.mark.slow
def test_storyboard_frames_are_plain_words_with_time_and_step(demo_plan):
    cell, plan = demo_plan
    frames = plan_keyframes(plan, cell.robot)
    titles = [f.title for f in frames]
    assert titles[0] == "start" and titles[-1] == "assembled"
    assert not any("int1" in t or "(" in t.split(" ")[1] for t in titles[1:-1]), titles  # no "int14", "(97)"
    assert any("regrasp" in t and ("left spot" in t or "right spot" in t) for t in titles), titles
    assert all(f.caption.startswith("t = ") for f in frames)
    assert all("step" in f.caption for f in frames[1:])
    assert all(f.moving_arm is not None for f in frames[1:-1])


def test_view_cli_serves_on_loopback_and_refuses_bad_targets(tmp_path, capsys):
    assert main(["view", DEMO, "--port", "0", "--seconds", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "viewer: http://127.0.0.1:" in out
    assert main(["view", str(tmp_path / "missing.json")]) == 2
    assert capsys.readouterr().err.splitlines()[0].startswith("error: view: ")
    (tmp_path / "notes.txt").write_text("x")
    assert main(["view", str(tmp_path / "notes.txt")]) == 2
    assert "neither a cell" in capsys.readouterr().err


@pytest.mark.slow
def test_plan_view_opens_the_viewer_on_the_fresh_plan(capsys):
    assert main(["plan", DEMO, "--view", "--port", "0", "--view-seconds", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "viewer: http://127.0.0.1:" in out and "plan: base block" in out


@pytest.mark.slow
def test_hand_over_plan_plays_with_the_part_passed_between_the_hands():
    from cell.scene3d import CellScene
    from cell.view.timeline import plan_timeline

    cell = Cell.load(Path(DEMO).parent / "demo_cell_handover.yaml")
    plan = plan_cell(cell)
    assert plan.solved, plan.reason
    time_and_check(cell, plan)
    scene = CellScene(cell)
    timeline = plan_timeline(scene, plan)
    kinds = [s.kind for s in timeline.steps]
    assert "take" in kinds and "give" in kinds
    assert any("at the hand-over" in s.words for s in timeline.steps)
    for part, X in plan.final_poses.items():   # after the hand-over the part still reaches its goal
        assert np.linalg.norm(timeline.parts[part][-1][:3, 3] - np.asarray(X)[:3, 3]) < 1e-3, part
    titles = [f.title for f in plan_keyframes(plan, cell.robot)]
    assert any("hand-over" in t for t in titles), titles
