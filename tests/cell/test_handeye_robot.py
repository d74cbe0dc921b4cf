"""Hand-eye calibration through the driver layer: the mock bridge as a real process, zenoh on loopback, the
synthetic camera rendering the board at the pose the robot reports."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from calibration.extrinsics import pose_error_mm
from calibration.files import load_extrinsics
from cell import cli
from cell.build import Cell
from cell.calibrate import hand_board, hand_targets
from cell.demo import write_demo_cell
from cell.errors import CellError
from cell.handeye_robot import handeye_on_robot, reachable_targets, robot_q, synthetic_board_capture
from cell.robot_link import bridge_process, connect_driver
from cell.vision import cell_camera, synthetic_truth


def _pose(R: np.ndarray, t) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t
    return X


@pytest.fixture
def cell_file(tmp_path):
    """A demo cell copy on a free port whose extrinsics file is in tmp_path (never the shipped one)."""
    path = write_demo_cell(tmp_path)
    doc = yaml.safe_load(path.read_text())
    doc["perception"]["extrinsics_file"] = str(tmp_path / "extrinsics.yaml")
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.mark.slow
def test_the_demo_hand_board_targets_are_reachable_collision_free_and_in_view(cell_file):
    cell = Cell.load(cell_file)
    spec, hb, _ = hand_board(cell)
    camera, X_WC = synthetic_truth(cell)
    targets = hand_targets(cell)
    keep, dropped = reachable_targets(cell, hb.arm, targets, cell.q_rest)
    assert dropped == [] and len(keep) == hb.n_poses
    outline_M = spec.outline_M(0.0)
    for X_WG in targets:
        X_WM = X_WG @ hb.mount.matrix()
        corners_W = outline_M @ X_WM[:3, :3].T + X_WM[:3, 3]
        assert corners_W[:, 2].min() > cell.config.table.height_m + 0.04      # the board clears the table
        p_C = (np.linalg.inv(X_WC) @ np.c_[corners_W, np.ones(4)].T)[:3].T
        uv = camera.project(p_C)
        assert np.all(p_C[:, 2] > 0) and np.all((uv > 0) & (uv < [camera.width, camera.height]))


@pytest.mark.slow
def test_handeye_through_the_zenoh_mock_bridge_recovers_the_camera_pose(cell_file, capsys):
    cell = Cell.load(cell_file)
    _, X_WC_true = synthetic_truth(cell)
    spec, hb, _ = hand_board(cell)
    with bridge_process(cell, "mock", time_factor=10) as proc:
        # 1. the operator's command: `cell calibrate extrinsics CELL --method handeye --robot zenoh --source synthetic`
        rc = cli.main(["calibrate", "extrinsics", str(cell_file), "--method", "handeye", "--robot", "zenoh",
                       "--source", "synthetic", "--json"])
        out = json.loads(capsys.readouterr().out)
        assert rc == 0 and out["method"] == "handeye-park+refine" and out["skipped"] == []
        dt, dr = pose_error_mm(load_extrinsics(out["extrinsics_file"]).X_WC, X_WC_true)
        assert dt < 2.0 and dr < 0.2, (dt, dr)
        per_view = out["per_view"]
        assert len(per_view) == hb.n_poses
        assert all(v["corners"] == 12 and v["reprojection_px"] < 0.5 and v["translation_mm"] < 2.0 for v in per_view)

        with connect_driver(cell, proc=proc) as driver:
            q_start = robot_q(cell, driver)
            # 2. the board sits 3 mm / 1.5 deg off its nominal mount (X_GM is solved for, not assumed), and one
            # target is out of reach: it is skipped with the reason, the others still calibrate
            X_GM_true = hb.mount.matrix() @ _pose(Rotation.from_rotvec([0.02, -0.015, 0.01]).as_matrix(),
                                                  [0.002, -0.001, 0.002])
            targets = hand_targets(cell)[:10]
            far = targets[0].copy()
            far[:3, 3] += [0.6, 0.0, 0.0]
            capture = synthetic_board_capture(cell, driver, hb.arm, spec, X_GM_true, seed=3)
            res, _ = handeye_on_robot(cell, driver, capture, targets=targets + [far])
            dt, dr = pose_error_mm(res.X_WC, X_WC_true)
            assert dt < 2.0 and dr < 0.2, (dt, dr)
            dt, dr = pose_error_mm(res.X_GM, X_GM_true)
            assert dt < 2.0 and dr < 0.3, (dt, dr)
            assert [r.index for r in res.residuals] == list(range(10))
            assert len(res.skipped) == 1 and res.skipped[0][0] == 10 and "unreachable" in res.skipped[0][1]
            assert np.max(np.abs(robot_q(cell, driver) - q_start)) < 1e-3      # back where it started

            # 3. degenerate motion: every target turns about the board normal only -> refused before moving
            X0 = hb.nominal_hand_pose.matrix()
            c_G = hand_board(cell)[2]
            spin = [X0 @ _pose(np.eye(3), c_G) @ _pose(Rotation.from_rotvec(a * np.array([0.0, 1.0, 0.0])).as_matrix(),
                                                       [0, 0, 0]) @ _pose(np.eye(3), -c_G)
                    for a in np.deg2rad([-15, -7, 0, 7, 15])]
            with pytest.raises(CellError, match="about one axis"):
                handeye_on_robot(cell, driver, capture, targets=spin)
            assert np.max(np.abs(robot_q(cell, driver) - q_start)) < 1e-3


@pytest.mark.slow
def test_handeye_needs_a_live_or_synthetic_source_and_a_robot(cell_file, capsys):
    # zenoh is the default robot connection: without a bridge running the reason says to start one
    rc = cli.main(["calibrate", "extrinsics", str(cell_file), "--method", "handeye", "--source", "synthetic",
                   "--connect-timeout", "0.5"])
    assert rc == 2 and "hand-eye needs a connected robot: start `cell bridge`" in capsys.readouterr().err
    cell = Cell.load(cell_file)
    with bridge_process(cell, "mock", time_factor=10):
        rc = cli.main(["calibrate", "extrinsics", str(cell_file), "--method", "handeye", "--robot", "zenoh",
                       "--source", str(cell_file.parent / "scene.mcap")])
    err = capsys.readouterr().err
    assert rc == 2 and "needs an image taken at each robot pose" in err


def test_a_cell_loads_before_its_first_intrinsics_calibration(cell_file, tmp_path):
    doc = yaml.safe_load(cell_file.read_text())
    doc["perception"]["camera_file"] = str(tmp_path / "not_yet" / "camera.yaml")
    cell_file.write_text(yaml.safe_dump(doc, sort_keys=False))
    cell = Cell.load(cell_file)          # planning and the robot need no camera
    assert cell.robot.nq == 15
    with pytest.raises(CellError, match=r"does not exist yet: run `cell calibrate intrinsics .*--out .*camera.yaml"):
        cell_camera(cell)


@pytest.mark.slow
def test_a_bridge_lost_during_handeye_raises_its_driver_error_not_an_attribute_error(cell_file, caplog):
    """The bridge dies after the first view: the real DriverError comes out, and going home is only logged."""
    import logging
    import signal

    from drivers.errors import DriverError

    cell = Cell.load(cell_file)
    spec, hb, _ = hand_board(cell)
    assert isinstance(hb.arm, str) and not hasattr(hb.arm, "value")       # the case the old code fell over on
    with bridge_process(cell, "mock", time_factor=10) as proc:
        with connect_driver(cell, proc=proc) as driver:
            inner = synthetic_board_capture(cell, driver, hb.arm, spec, hb.mount.matrix())

            def capture():
                image = inner()
                proc.send_signal(signal.SIGKILL)          # the bridge drops after this view
                proc.wait(10)
                return image

            with caplog.at_level(logging.WARNING, logger="cell.handeye_robot"):
                # the loss surfaces in the next move (a CellError caused by it) or in a driver call (itself)
                with pytest.raises((DriverError, CellError)) as raised:
                    handeye_on_robot(cell, driver, capture, targets=hand_targets(cell)[:6])
    err = raised.value
    assert isinstance(err, DriverError) or isinstance(err.__cause__, DriverError), repr(err)
    assert "not alive" in str(err) or "lost" in str(err), str(err)
    assert any(f"could not bring the {hb.arm} arm back" in r.getMessage() for r in caplog.records), caplog.text
