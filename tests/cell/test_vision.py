"""The vision commands on the committed recordings and synthetic boards: perceive, teach, calibrate (through the
CLI)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from calibration.camera import load_camera_yaml
from calibration.files import load_extrinsics
from cell import cli
from cell.build import Cell
from cell.demo import free_port
from cell.cli_vision import register
from cell.teachfile import read_teach_file
from cell.board_views import TABLE_BOARD, demo_camera, intrinsic_frames, render_board
from cell.board_views import SyntheticCamera as BoardCamera

ROOT = Path(__file__).resolve().parents[2]
DEMO = ROOT / "cell" / "assets" / "demo_cell.yaml"
DATA = ROOT / "tests" / "data"


@pytest.fixture
def run(monkeypatch, capsys):
    """cell.cli.main with the vision subcommands (registered here until cli.py calls register itself)."""
    if "perceive" not in cli.build_parser()._subparsers._group_actions[0].choices:
        orig = cli.build_parser

        def build():
            parser = orig()
            register(parser._subparsers._group_actions[0])
            return parser

        monkeypatch.setattr(cli, "build_parser", build)

    def _run(*argv: str) -> tuple[int, str, str]:
        rc = cli.main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err

    return _run


@pytest.fixture
def cell_copy(tmp_path) -> Path:
    """The demo cell and its assets in a temporary folder (teach and calibrate write beside the cell file)."""
    shutil.copytree(DEMO.parent, tmp_path / "cell", ignore=shutil.ignore_patterns("teach.yaml*", "*.bak"))
    path = tmp_path / "cell" / "demo_cell.yaml"
    # a free port of its own: the default one may reach a bridge someone else is running on this machine
    doc = yaml.safe_load(path.read_text())
    doc.setdefault("driver", {}).setdefault("zenoh", {})["bridge_endpoint"] = f"tcp/127.0.0.1:{free_port()}"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def pose_error(X: np.ndarray, X_true: np.ndarray) -> tuple[float, float]:
    """(translation error mm, rotation error deg)."""
    c = (np.trace(X[:3, :3].T @ X_true[:3, :3]) - 1) / 2
    return float(1000 * np.linalg.norm(X[:3, 3] - X_true[:3, 3])), float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def test_perceive_regrasp_scene_gives_the_cell_files_initial_poses(run):
    rc, out, _ = run("perceive", DEMO, "--source", DATA / "scene_regrasp.mcap", "--json")
    assert rc == 0
    parts = json.loads(out)["parts"]
    truth = Cell.load(DEMO).initial_poses()
    for name, X_true in truth.items():
        assert parts[name]["found"], parts[name]["reason"]
        dt, dr = pose_error(np.array(parts[name]["X_WP"]["matrix"]), X_true)
        assert dt < 2.0 and dr < 0.5, (name, dt, dr)
        assert parts[name]["frames_found"] >= 3


def test_perceive_without_the_peg_reports_it_not_found_and_finds_the_block(run):
    rc, out, _ = run("perceive", DEMO, "--source", DATA / "scene_no_peg.mcap")
    assert rc == 1  # a part missing: the pose list is incomplete
    lines = dict(line.split(": ", 1) for line in out.strip().splitlines())
    assert lines["peg"].startswith("NOT FOUND - peg not found in 4 frames: no marker of part 'peg' visible")
    rc, out, _ = run("perceive", DEMO, "--source", DATA / "scene_no_peg.mcap", "--json")
    parts = json.loads(out)["parts"]
    assert rc == 1 and not parts["peg"]["found"] and "X_WP" not in parts["peg"]
    block_truth = np.eye(4)  # scripts/make_test_data.py BLOCK_ALONE: (0.46, -0.12) on the table, yaw -0.6 rad
    block_truth[:2, :2] = [[np.cos(-0.6), -np.sin(-0.6)], [np.sin(-0.6), np.cos(-0.6)]]
    block_truth[:3, 3] = [0.46, -0.12, -0.15]
    dt, dr = pose_error(np.array(parts["block"]["X_WP"]["matrix"]), block_truth)
    assert parts["block"]["found"] and dt < 2.0 and dr < 0.5, (dt, dr)


def test_perceive_with_a_wrong_topic_gives_the_perception_error(run):
    rc, out, err = run("perceive", DEMO, "--source", DATA / "scene_regrasp.mcap", "--topic", "/camera/left/image")
    assert rc == 2 and out == ""
    assert err.strip() == (f"error: topic '/camera/left/image' is not in {DATA / 'scene_regrasp.mcap'}; "
                           "image topics there: ['/camera/image_raw/compressed']")


@pytest.mark.slow
def test_teach_writes_the_teach_file_and_keeps_a_backup(run, cell_copy):
    rc, out, _ = run("teach", cell_copy, "--source", DATA / "teach.mcap", "--json")
    assert rc == 0
    res = json.loads(out)
    path = Path(res["teach_file"])
    assert path == cell_copy.parent / "teach.yaml" and res["backup"] is None
    dt, dr = pose_error(read_teach_file(path), np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.025], [0, 0, 0, 1.0]]))
    assert dt < 1.5 and dr < 0.5, (dt, dr)
    info = yaml.safe_load(path.read_text())["info"]
    assert info["frames_used"] >= 15 and info["frames_seen"] == 24 and info["spread_mm"] < 2.0
    assert info["source"].endswith("teach.mcap")
    # the second run replaces the file and keeps the first one
    first = path.read_text()
    rc, out, _ = run("teach", cell_copy, "--source", DATA / "teach.mcap")
    assert rc == 0 and "previous kept as teach.yaml.bak" in out
    assert (cell_copy.parent / "teach.yaml.bak").read_text() == first
    assert np.allclose(Cell.load(cell_copy).relative_pose(), read_teach_file(path))


def test_teach_refuses_a_scene_without_the_peg(run, cell_copy):
    rc, _, err = run("teach", cell_copy, "--source", DATA / "scene_no_peg.mcap")
    assert rc == 2 and "cannot teach X_blockpeg: only 0 of 4 frames show both parts" in err
    assert not (cell_copy.parent / "teach.yaml").exists()


@pytest.mark.slow
def test_calibrate_intrinsics_from_a_folder_of_charuco_views_writes_a_loadable_camera_file(run, tmp_path):
    truth, _ = demo_camera()
    views = tmp_path / "views"
    views.mkdir()
    for i, (img, _) in enumerate(intrinsic_frames(truth, TABLE_BOARD, 16, seed=3)):
        cv2.imwrite(str(views / f"view_{i:02d}.png"), img)
    out = tmp_path / "camera.yaml"
    rc, text, _ = run("calibrate", "intrinsics", "--source", views, "--board", TABLE_BOARD.to_string(),
                      "--out", out, "--frame-id", "demo_camera")
    assert rc == 0 and f"wrote {out}" in text
    cam = load_camera_yaml(out, expected_size=(1280, 720))
    assert cam.frame_id == "demo_camera"
    assert np.all(np.abs(np.diag(cam.K)[:2] / np.diag(truth.K)[:2] - 1) < 0.005)
    assert np.hypot(*(cam.K[:2, 2] - truth.K[:2, 2])) < 2.0


@pytest.mark.slow
def test_calibrate_intrinsics_with_the_wrong_dictionary_says_so(run, tmp_path):
    truth, _ = demo_camera()
    views = tmp_path / "views"
    views.mkdir()
    for i, (img, _) in enumerate(intrinsic_frames(truth, TABLE_BOARD, 3, seed=1)):
        cv2.imwrite(str(views / f"v{i}.png"), img)
    rc, _, err = run("calibrate", "intrinsics", "--source", views, "--board", "charuco:9x7:0.04:0.03:DICT_4X4_50",
                     "--out", tmp_path / "camera.yaml")
    assert rc == 2 and "DICT_5X5" in err and not (tmp_path / "camera.yaml").exists()


@pytest.mark.slow
def test_calibrate_extrinsics_table_writes_X_WC_into_the_cells_file(run, cell_copy, tmp_path):
    cell = Cell.load(cell_copy)
    truth, X_WC_true = demo_camera()
    X_WM = cell.config.perception.table_board.pose.matrix()
    synth = BoardCamera(truth, X_WC_true, seed=5)
    views = tmp_path / "board"
    views.mkdir()
    for i in range(3):
        cv2.imwrite(str(views / f"b{i}.png"), render_board(synth, TABLE_BOARD, X_WM, table=True))
    ext_file = cell_copy.parent / "calibration" / "extrinsics.yaml"
    rc, out, _ = run("calibrate", "extrinsics", cell_copy, "--method", "table", "--source", views, "--json")
    assert rc == 0
    res = json.loads(out)
    assert Path(res["extrinsics_file"]) == ext_file and Path(res["backup"]).is_file()
    dt, dr = pose_error(load_extrinsics(ext_file).X_WC, X_WC_true)
    assert dt < 2.0 and dr < 0.2, (dt, dr)


@pytest.mark.slow
def test_calibrate_extrinsics_handeye_without_a_robot_says_what_is_needed(run, cell_copy):
    rc, _, err = run("calibrate", "extrinsics", cell_copy, "--method", "handeye", "--robot", "zenoh")
    assert rc == 2 and "hand-eye needs a connected robot: start `cell bridge`" in err
