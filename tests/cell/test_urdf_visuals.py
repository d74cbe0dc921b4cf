"""The URDF shows the robot: every collision box is also a coloured visual, and the run log's URDF adds the hands."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import yourdfpy

from cell.build import Cell
from cell.scene3d import CellScene

ASSETS = Path(__file__).resolve().parents[2] / "cell" / "assets"


def _boxes(link: ET.Element, tag: str) -> list[tuple[tuple, tuple]]:
    return sorted((tuple(e.find("origin").get("xyz").split()), tuple(e.find("geometry/box").get("size").split()))
                  for e in link.findall(tag))


def test_every_collision_box_is_a_coloured_visual():
    root = ET.parse(ASSETS / "nextage_open.urdf").getroot()
    colours = {m.get("name"): m.find("color").get("rgba") for m in root.findall("material")}
    assert len(colours) >= 2
    links = root.findall("link")
    assert len(links) == 16
    for link in links:
        assert _boxes(link, "collision") and _boxes(link, "visual") == _boxes(link, "collision"), link.get("name")
        for visual in link.findall("visual"):
            assert visual.find("material").get("name") in colours


def test_the_logged_urdf_adds_each_hand_with_its_palm_and_fingers():
    scene = CellScene(Cell.load(ASSETS / "demo_cell.yaml"))
    robot = yourdfpy.URDF.load(io.StringIO(scene.hand_urdf()), load_meshes=False, load_collision_meshes=False)
    for arm in ("left", "right"):
        hand = robot.link_map[f"{arm}_hand"]
        sizes = sorted(tuple(np.round(v.geometry.box.size, 4)) for v in hand.visuals)
        g = scene.robot.gripper
        assert sizes == sorted([tuple(np.round([g.palm_height_m, g.palm_width_m, g.palm_depth_m], 4))]
                               + [tuple(np.round([g.finger_width_m, g.finger_thickness_m, g.finger_length_m], 4))] * 2)
    robot.update_cfg({j: float(scene.cell.q_rest[scene.robot.q_index(j)]) for j in robot.actuated_joint_names})
    X_pin = scene.link_poses(scene.cell.q_rest)
    for arm in ("left", "right"):   # the hand frame is the planner's TCP
        assert np.allclose(robot.get_transform(f"{arm}_hand", "WAIST"), X_pin[f"{arm}_hand"], atol=1e-9)
        assert np.allclose(X_pin[f"{arm}_hand"], scene.robot.fk_tcp(arm, scene.cell.q_rest), atol=1e-12)
