"""Storyboard and candidates PNGs: right size and panel count, not blank, robot/part/highlight colours where
expected."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from matplotlib.colors import to_rgb

from cell.errors import CellError
from cell.storyboard import (
    HELD_EDGE_COLOUR, LEGEND_PX, MOVING_ARM_COLOUR, PANEL_PX, PART_COLOURS, VERDICT_COLOURS, KeyFrame,
    render_candidates, render_storyboard, storyboard_layout,
)
from planner.collision import TableSpec
from planner.robot import Arm
from tests.conftest import TABLE_HEIGHT_M


def _at(x: float, y: float, z: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = [x, y, z]
    return X


def _hue_mask(bgr: np.ndarray, colour: str, tol_deg: float = 8.0) -> np.ndarray:
    """Pixels with the hue of `colour` and a clear saturation (shading changes brightness, not hue)."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV).astype(float)
    target = cv2.cvtColor(np.uint8([[np.array(to_rgb(colour))[::-1] * 255]]), cv2.COLOR_BGR2HSV)[0, 0].astype(float)
    dh = np.abs(hsv[..., 0] - target[0])
    dh = np.minimum(dh, 180 - dh) * 2.0  # OpenCV hue is degrees / 2
    return (dh < tol_deg) & (hsv[..., 1] > 0.5 * target[1]) & (hsv[..., 2] > 40)


def _panels(img: np.ndarray, rows: int, cols: int, legend_px: int = LEGEND_PX) -> list[np.ndarray]:
    h, w = (img.shape[0] - legend_px) // rows, img.shape[1] // cols
    return [img[r * h:(r + 1) * h, c * w:(c + 1) * w] for r in range(rows) for c in range(cols)]


@pytest.fixture(scope="module")
def key_frames(robot, q_init):
    h = TABLE_HEIGHT_M
    X_WG = robot.fk_tcp(Arm.LEFT, q_init)
    X_GP = _at(0.0, 0.0, 0.035)  # the peg's cap (40 mm across y_G) between the pads, part z against z_G
    X_GP[:3, :3] = np.diag([1.0, -1.0, -1.0])
    return [
        KeyFrame("initial", q_init, {"block": _at(0.40, -0.25, h), "peg": _at(0.40, 0.25, h)}),
        KeyFrame("grasp peg (left)", q_init, {"block": _at(0.40, -0.25, h), "peg": X_WG @ X_GP},
                 held={"peg": Arm.LEFT}, gripper_opening_m={Arm.LEFT: 0.040}, moving_arm=Arm.LEFT,
                 caption="t = 2.0 s · step 3 of 9"),
        KeyFrame("insertion", q_init, {"block": _at(0.45, 0.0, h), "peg": _at(0.45, 0.0, h + 0.025)}),
    ]


def test_storyboard_has_one_non_blank_panel_per_key_frame(tmp_path, robot, demo_parts, key_frames):
    parts = {name: p.mesh for name, p in demo_parts.items()}
    path = render_storyboard(key_frames, robot, parts, TableSpec(TABLE_HEIGHT_M), tmp_path / "story.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    rows, cols = storyboard_layout(3)
    assert (rows, cols) == (1, 3)
    assert img.shape == (rows * PANEL_PX[1] + LEGEND_PX, cols * PANEL_PX[0], 3)

    block_colour, peg_colour = PART_COLOURS[0], PART_COLOURS[1]  # parts are coloured in the order given
    for k, panel in enumerate(_panels(img, rows, cols)):
        assert panel.std() > 20, f"panel {k} is blank"
        grey = cv2.cvtColor(panel, cv2.COLOR_BGR2HSV)
        robot_px = np.count_nonzero((grey[..., 1] < 40) & (grey[..., 2] > 80) & (grey[..., 2] < 235))
        assert robot_px > 0.05 * panel.shape[0] * panel.shape[1], f"panel {k}: robot boxes missing"
        assert np.count_nonzero(_hue_mask(panel, block_colour)) > 150, f"panel {k}: block missing"
        assert np.count_nonzero(_hue_mask(panel, peg_colour)) > 40, f"panel {k}: peg missing"
    highlighted = [np.count_nonzero(_hue_mask(p, HELD_EDGE_COLOUR, 5.0)) for p in _panels(img, rows, cols)]
    assert highlighted[1] > 10 and highlighted[0] == 0 and highlighted[2] == 0  # only the held peg is outlined
    acting = [np.count_nonzero(_hue_mask(p, MOVING_ARM_COLOUR)) for p in _panels(img, rows, cols)]
    assert acting[1] > 2000 and acting[0] == acting[2] == 0      # only the frame with an acting arm shows it
    legend = img[-LEGEND_PX:]
    assert np.count_nonzero(_hue_mask(legend, MOVING_ARM_COLOUR)) > 30 and legend.std() > 10


def test_storyboard_layout_wraps_after_four_panels(tmp_path, robot, demo_parts, key_frames):
    frames = (key_frames * 2)[:5]
    path = render_storyboard(frames, robot, {n: p.mesh for n, p in demo_parts.items()}, TableSpec(TABLE_HEIGHT_M),
                             tmp_path / "story5.png", panel_px=(300, 260))
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert storyboard_layout(5) == (2, 4) and img.shape[:2] == (2 * 260 + LEGEND_PX, 4 * 300)
    panels = _panels(img, 2, 4)
    assert all(p.std() > 20 for p in panels[:5]) and panels[7].std() < 1  # three empty slots stay white


def test_candidates_sheet_colours_each_column_by_verdict(tmp_path, demo_parts):
    block, peg = demo_parts["block"].mesh, demo_parts["peg"].mesh
    verdicts = ["accepted", "table_collision", "no_grasp"]
    columns = [(v, {"block": (block, np.eye(4), VERDICT_COLOURS[v]), "peg": (peg, _at(0, 0, 0.025), "#4a4a4a")})
               for v in verdicts]
    img = cv2.imread(str(render_candidates(columns, tmp_path / "cand.png")), cv2.IMREAD_COLOR)
    panels = _panels(img, 1, 3, legend_px=0)
    assert np.count_nonzero(_hue_mask(panels[0], VERDICT_COLOURS["accepted"])) > 2000
    assert np.count_nonzero(_hue_mask(panels[1], VERDICT_COLOURS["table_collision"])) > 2000
    assert np.count_nonzero(_hue_mask(panels[0], VERDICT_COLOURS["table_collision"])) == 0


def test_bad_key_frames_are_refused_with_the_reason(tmp_path, robot, demo_parts, q_init):
    parts = {name: p.mesh for name, p in demo_parts.items()}
    table = TableSpec(TABLE_HEIGHT_M)
    with pytest.raises(CellError, match="at least one key frame"):
        render_storyboard([], robot, parts, table, tmp_path / "x.png")
    with pytest.raises(CellError, match=r"expected \(15,\)"):
        render_storyboard([KeyFrame("short q", q_init[:6], {})], robot, parts, table, tmp_path / "x.png")
    with pytest.raises(CellError, match="no mesh for part 'gear'"):
        render_storyboard([KeyFrame("t", q_init, {"gear": np.eye(4)})], robot, parts, table, tmp_path / "x.png")
    with pytest.raises(CellError, match="not a colour"):
        render_candidates([("c", {"block": (parts["block"], np.eye(4), "greenish")})], tmp_path / "x.png")
    # not arrays of numbers and non-rigid poses: one-line CellError naming the frame / candidate and part
    with pytest.raises(CellError, match="key frame 'words': q is not an array of numbers"):
        render_storyboard([KeyFrame("words", "rest", {})], robot, parts, table, tmp_path / "x.png")
    with pytest.raises(CellError, match="key frame 't': pose X_WP of 'block' is not an array of numbers"):
        render_storyboard([KeyFrame("t", q_init, {"block": [[1, 0], [0]]})], robot, parts, table, tmp_path / "x.png")
    with pytest.raises(CellError, match="candidate 'c': pose X_WP of 'block' has a rotation block"):
        render_candidates([("c", {"block": (parts["block"], np.diag([2.0, 2.0, 2.0, 1.0]), "green")})],
                          tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_candidates_sheet_is_a_grid_with_legend_and_the_chosen_one_framed(tmp_path, demo_parts):
    block, peg = demo_parts["block"].mesh, demo_parts["peg"].mesh
    columns = [(f"#{k}\nverdict", {"block": (block, np.eye(4), "#d9c36a"),
                                  "peg": (peg, _at(0, 0, 0.025), VERDICT_COLOURS["unstable"])}) for k in range(6)]
    path = render_candidates(columns, tmp_path / "grid.png", panel_px=(200, 200), chosen=5,
                             legend={"unstable": VERDICT_COLOURS["unstable"]})
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img.shape[:2] == (2 * 200 + LEGEND_PX, 4 * 200)      # 6 panels: 4 + 2, not one 6-panel strip
    panels = _panels(img, 2, 4)

    def border_dark(p):   # fraction of dark pixels in the panel's outer 3-px ring
        g = cv2.cvtColor(p, cv2.COLOR_BGR2GRAY) < 60
        ring = np.ones_like(g)
        ring[3:-3, 3:-3] = False
        return g[ring].mean()

    ring = [border_dark(p) for p in panels[:6]]
    assert ring[5] > 0.8 and max(ring[:5]) < 0.4, ring   # the chosen panel framed (its neighbours see an edge of it)
    assert np.count_nonzero(_hue_mask(img[-LEGEND_PX:], VERDICT_COLOURS["unstable"])) > 30
