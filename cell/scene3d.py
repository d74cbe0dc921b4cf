"""The cell as plain 3-D data for run logs and the viewer: frames, link transforms, boxes and meshes.

Frames are the URDF's link names (root `WAIST` = W), one `<arm>_hand` frame per hand (= the TCP frame G), the
camera's frame id and one frame per part (the part frame P). Every transform is `X_parent_child` (4x4, metres).
The robot's geometry is its URDF collision boxes plus the hand's palm and finger boxes from the cell file, each
placed in its link's frame; parts are their meshes in their own frame, the table a box in W.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pinocchio as pin

from cell.build import Cell
from cell.checks import cell_configuration
from cell.errors import CellError
from planner.robot import Arm

ROBOT_RGBA = (0.72, 0.74, 0.77, 1.0)
HAND_RGBA = (0.35, 0.37, 0.41, 1.0)
TABLE_RGBA = (0.85, 0.76, 0.60, 1.0)
PART_RGBA = ((0.12, 0.47, 0.83, 1.0), (0.91, 0.38, 0.11, 1.0), (0.61, 0.18, 0.68, 1.0), (0.10, 0.62, 0.47, 1.0))


def hand_frame(arm: Arm | str) -> str:
    """Frame id of an arm's hand (its TCP frame G), e.g. `right_hand`."""
    return f"{Arm.parse(arm).value}_hand"


@dataclass(frozen=True)
class Box:
    """A box of `size_m` centred at `X_FB` in frame `frame`, with an RGBA colour."""

    name: str
    frame: str
    X_FB: np.ndarray
    size_m: np.ndarray
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in frame `frame` (vertices in metres, faces as vertex indices)."""

    name: str
    frame: str
    vertices: np.ndarray
    faces: np.ndarray
    rgba: tuple[float, float, float, float]


class CellScene:
    """What a 3-D view of a cell needs: frame tree, geometry, and link transforms at a configuration."""

    def __init__(self, cell: Cell):
        self.cell = cell
        self.robot = cell.robot
        self._data = self.robot.new_data()
        tree = ET.parse(self.robot.urdf_path).getroot()
        self.joint_tree = [(j.find("parent").get("link"), j.find("child").get("link")) for j in tree.iter("joint")]
        self.links = [link.get("name") for link in tree.iter("link")]
        self._frame_ids = {name: self.robot.model.getFrameId(name) for name in self.links}
        self.root = next(n for n in self.links if n not in {c for _, c in self.joint_tree})

    @cached_property
    def part_colours(self) -> dict[str, tuple]:
        return {n: PART_RGBA[i % len(PART_RGBA)] for i, n in enumerate(self.cell.part_names)}

    def link_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """X_W<link> of every URDF link and X_W<hand> of every hand at configuration q (rad)."""
        q = cell_configuration(q, self.robot.joint_names, "scene configuration")
        pin.framesForwardKinematics(self.robot.model, self._data, q)
        out = {name: self._data.oMf[fid].homogeneous.copy() for name, fid in self._frame_ids.items()}
        for arm in self.robot.arms:
            out[hand_frame(arm)] = self._data.oMf[self.robot.tcp_frame[arm]].homogeneous.copy()
        return out

    def transforms(self, q: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
        """(parent, child, X_parent_child) for every URDF joint and every hand at q: the robot's TF tree."""
        X_W = self.link_poses(q)
        pairs = self.joint_tree + [(spec.tip_link, hand_frame(arm)) for arm, spec in self.robot.arms.items()]
        parents = np.array([X_W[p] for p, _ in pairs])
        children = np.array([X_W[c] for _, c in pairs])
        # X_parent_child = X_W_parent^-1 X_W_child, with the rigid inverse (R^T, -R^T p) for all pairs at once
        R_T = np.transpose(parents[:, :3, :3], (0, 2, 1))
        rel = np.repeat(np.eye(4)[None], len(pairs), axis=0)
        rel[:, :3, :3] = R_T @ children[:, :3, :3]
        rel[:, :3, 3] = np.einsum("nij,nj->ni", R_T, children[:, :3, 3] - parents[:, :3, 3])
        return [(p, c, X) for (p, c), X in zip(pairs, rel)]

    def q_from_joint_state(self, names: list[str], positions, base: np.ndarray | None = None) -> np.ndarray:
        """The full configuration from named joint positions; joints not named keep `base` (rest pose)."""
        q = np.array(self.cell.q_rest if base is None else base, float)
        for name, value in zip(names, np.asarray(positions, float)):
            if name in self.robot.joint_names:
                q[self.robot.q_index(name)] = value
        return q

    @cached_property
    def robot_boxes(self) -> list[Box]:
        """The URDF collision boxes in their links' frames, and each hand's palm and fingers (jaws open)."""
        gmodel = pin.buildGeomFromUrdf(self.robot.model, str(self.robot.urdf_path), pin.GeometryType.COLLISION)
        boxes = []
        for obj in gmodel.geometryObjects:
            if not hasattr(obj.geometry, "halfSide"):
                raise CellError(f"3-D scene shows URDF collision boxes only; {obj.name} is a "
                                f"{type(obj.geometry).__name__}")
            link = self.robot.model.frames[obj.parentFrame].name
            X_JL = self.robot.model.frames[obj.parentFrame].placement
            # the placement is relative to the parent joint; express it in the link's own frame
            X_LB = (X_JL.inverse() * obj.placement).homogeneous
            boxes.append(Box(obj.name, link, X_LB, 2.0 * np.asarray(obj.geometry.halfSide), ROBOT_RGBA))
        gripper = self.robot.gripper
        for arm in self.robot.arms:
            for name, X_GB, size in gripper.boxes(gripper.max_opening_m):
                boxes.append(Box(f"{arm.value}_{name}", hand_frame(arm), X_GB, np.asarray(size), HAND_RGBA))
        return boxes

    @cached_property
    def table_box(self) -> Box:
        t = self.cell.table
        X = np.eye(4)
        X[:3, 3] = [np.mean(t.x_range_m), np.mean(t.y_range_m), t.height_m - t.thickness_m / 2]
        return Box("table", self.root, X, np.array([np.ptp(t.x_range_m), np.ptp(t.y_range_m), t.thickness_m]),
                   TABLE_RGBA)

    @cached_property
    def part_meshes(self) -> dict[str, Mesh]:
        """Each part's mesh in its own frame P (the planner's mesh, metres)."""
        return {n: Mesh(n, n, np.asarray(p.mesh.vertices, float), np.asarray(p.mesh.faces, np.int64),
                        self.part_colours[n]) for n, p in self.cell.parts.items()}

    def hand_urdf(self) -> str:
        """The URDF with one fixed `<arm>_hand` link per hand holding the palm and finger boxes as visuals."""
        text = self.robot.urdf_path.read_text()
        extra = []
        for arm, spec in self.robot.arms.items():
            X = self.robot.gripper.X_J5G
            name = hand_frame(arm)
            visuals = "".join(_visual_box(b.X_FB, b.size_m, "hand") for b in self.robot_boxes if b.frame == name)
            extra.append(f'  <link name="{name}">\n{visuals}  </link>\n'
                         f'  <joint name="{name}_mount" type="fixed">\n    <parent link="{spec.tip_link}"/>\n'
                         f'    <child link="{name}"/>\n    {_origin(X)}\n  </joint>\n')
        head, tail = text.rsplit("</robot>", 1)
        return head + '  <material name="hand"><color rgba="%s"/></material>\n' % " ".join(map(str, HAND_RGBA)) \
            + "".join(extra) + "</robot>" + tail


def _origin(X: np.ndarray) -> str:
    rpy = pin.rpy.matrixToRpy(np.asarray(X)[:3, :3])
    return (f'<origin xyz="{" ".join(f"{v:.12g}" for v in X[:3, 3])}" '
            f'rpy="{" ".join(f"{v:.12g}" for v in rpy)}"/>')


def _visual_box(X: np.ndarray, size: np.ndarray, material: str) -> str:
    return (f"    <visual>\n      {_origin(X)}\n      <geometry><box size=\"{' '.join(f'{v:.6g}' for v in size)}\"/>"
            f"</geometry>\n      <material name=\"{material}\"/>\n    </visual>\n")


def part_outline_px(vertices_P: np.ndarray, X_CP: np.ndarray, camera) -> np.ndarray:
    """The convex outline (N, 2), in pixels, of a part's mesh vertices seen at X_CP by `camera` (K, dist)."""
    import cv2

    X = np.asarray(X_CP, float)
    pts_C = np.asarray(vertices_P, float) @ X[:3, :3].T + X[:3, 3]
    pts_C = pts_C[pts_C[:, 2] > 1e-3]  # points behind the camera have no image
    if len(pts_C) < 3:
        return np.empty((0, 2))
    px, _ = cv2.projectPoints(pts_C, np.zeros(3), np.zeros(3), np.asarray(camera.K, float),
                              np.asarray(camera.dist, float))
    hull = cv2.convexHull(px.reshape(-1, 2).astype(np.float32))
    return hull.reshape(-1, 2).astype(float)


@dataclass(frozen=True)
class Hold:
    """What a gripper action does to a part: `close` attaches `part` to `arm`'s hand at X_GP, `open` releases it
    (when that hand holds it: at a hand-over the giver opens after the taker closed)."""

    arm: Arm
    command: str
    part: str
    X_GP: np.ndarray | None
    label: str = ""
    kind: str = ""                     # the segment's kind (`take` / `give` at a hand-over)


def plan_holds(plan) -> list[Hold]:
    """The plan's gripper actions on parts in execution order: a segment's `gripper_before` ahead of its motion,
    its `gripper_after` behind it."""
    out = []
    for seg in plan.segments:
        if seg.part is None:
            continue
        X = None if seg.X_GP is None else np.asarray(seg.X_GP, float)
        for command in (getattr(seg, "gripper_before", None), seg.gripper_after):
            if command is not None and (command == "open" or X is not None):
                out.append(Hold(seg.arm, command, seg.part, X, seg.label, seg.kind.value))
    return out
