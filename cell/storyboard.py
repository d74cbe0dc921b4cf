"""Plan pictures rendered offscreen with matplotlib's Agg backend: a storyboard of key moments (paper Fig. 9) and
the assembly-candidates sheet. Everything is drawn from the robot's URDF collision boxes, the gripper boxes, the
part meshes (metres, part frame P) and the table, in the robot base frame W, from a fixed front-right view.

Each panel is one `Poly3DCollection` holding every face, so matplotlib's per-polygon depth sort (painter's
algorithm) orders robot, parts and table against each other; separate collections would be sorted as wholes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
import trimesh
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import is_color_like, to_rgb
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from cell.checks import cell_configuration, cell_pose
from cell.errors import CellError
from planner.collision import TableSpec
from planner.robot import Arm, RobotModel

VIEW_ELEV_DEG = 22.0
VIEW_AZIM_DEG = -38.0          # viewer in front of (+x) and to the right of (−y) the robot
PANEL_PX = (520, 440)          # width, height of one storyboard panel
DPI = 100
MAX_COLS = 4
MAX_CANDIDATE_COLS = 4
LEGEND_PX = 40                 # the legend strip under the panels
CHOSEN_COLOUR = "#111111"
BELOW_TABLE_M = 0.12           # robot pedestal drawn this far below the table top, then cut
TABLE_TILE_M = 0.05
LIGHT_W = np.array([0.5, -0.6, 0.9]) / np.linalg.norm([0.5, -0.6, 0.9])

ROBOT_COLOUR = "#b8bcc4"
GRIPPER_COLOUR = "#5a5f69"
MOVING_ARM_COLOUR = "#7cc47f"     # the arm that acts in a frame
MOVING_HAND_COLOUR = "#3e8e41"
WORK_MARGIN_M = 0.12              # the zoomed view: parts and acting hands plus this margin
TABLE_COLOUR = "#d9c29a"
HELD_EDGE_COLOUR = "#ffd000"
PART_COLOURS = ("#1f77d4", "#e8601c", "#9b2fae", "#1a9e77", "#d62728", "#8c564b")

#: verdict of an assembly candidate → colour on the candidates sheet (`cell candidates --png`)
VERDICT_COLOURS = {
    "accepted": "#2ca02c",
    "unstable": "#8cb8e8",
    "table_collision": "#f4a6c8",
    "insertion_blocked": "#ff8c1a",
    "no_grasp": "#9e9e9e",
}

#: verdict -> the words the candidates sheet uses for it
VERDICT_WORDS = {
    "accepted": "accepted",
    "unstable": "would not stand (unstable)",
    "table_collision": "a part would hit the table",
    "insertion_blocked": "insertion path blocked",
    "no_grasp": "no reachable grasp",
}

_VIEW_W = np.array([np.cos(np.radians(VIEW_ELEV_DEG)) * np.cos(np.radians(VIEW_AZIM_DEG)),
                    np.cos(np.radians(VIEW_ELEV_DEG)) * np.sin(np.radians(VIEW_AZIM_DEG)),
                    np.sin(np.radians(VIEW_ELEV_DEG))])  # unit vector from the scene towards the viewer

# cube corners indexed by bits (x, y, z); faces as corner quads with their outward local normal
_SIGNS = np.array([[(i >> k & 1) * 2 - 1 for k in range(3)] for i in range(8)], dtype=float)
_BOX_FACES = [([0, 2, 6, 4], (-1, 0, 0)), ([1, 3, 7, 5], (1, 0, 0)), ([0, 1, 5, 4], (0, -1, 0)),
              ([2, 3, 7, 6], (0, 1, 0)), ([0, 1, 3, 2], (0, 0, -1)), ([4, 5, 7, 6], (0, 0, 1))]


@dataclass
class KeyFrame:
    """One key moment: full configuration q (rad), part poses X_WP (4x4), which arm holds which part."""

    title: str
    q: np.ndarray
    part_poses: dict[str, np.ndarray]
    held: dict[str, Arm] = field(default_factory=dict)
    gripper_opening_m: dict[Arm, float] = field(default_factory=dict)   # default: fully open, closed if holding
    moving_arm: Arm | None = None      # drawn highlighted
    caption: str = ""                  # under the panel, e.g. "t = 11.4 s · step 12 of 26"


class _Faces:
    """Polygons in W with their face colours, edge colours and line widths, accumulated for one panel."""

    def __init__(self):
        self.polys: list[np.ndarray] = []
        self.face: list[np.ndarray] = []
        self.edge: list[tuple] = []
        self.width: list[float] = []

    def add(self, polys: list[np.ndarray], normals: np.ndarray, colour, edge=None, width: float = 0.0) -> None:
        # Lambert shading with ambient light, so faces of one colour still read as a solid
        base = np.array(to_rgb(colour))
        shade = 0.5 + 0.5 * np.clip(normals @ LIGHT_W, 0.0, 1.0)
        facing = normals @ _VIEW_W > -1e-9  # back faces of closed solids are hidden; culling them avoids sort errors
        for poly, s, keep in zip(polys, shade, facing):
            if not keep:
                continue
            rgb = base * s
            self.polys.append(poly)
            self.face.append(rgb)
            if isinstance(edge, str) and edge == "face":  # seamless tiling: the edge is the face
                self.edge.append(tuple(rgb))
            else:
                self.edge.append(to_rgb(edge) if edge is not None else tuple(rgb * 0.8))
            self.width.append(width if edge is not None else 0.3)

    def box(self, X_WB: np.ndarray, size: np.ndarray, colour, z_min: float = -np.inf, top: bool = True,
            **kw) -> None:
        corners = (_SIGNS * (np.asarray(size) / 2.0)) @ X_WB[:3, :3].T + X_WB[:3, 3]
        corners[:, 2] = np.maximum(corners[:, 2], z_min)
        sides = _BOX_FACES if top else _BOX_FACES[:5]
        polys = [corners[idx] for idx, _ in sides]
        normals = np.array([X_WB[:3, :3] @ np.array(n, float) for _, n in sides])
        self.add(polys, normals, colour, **kw)

    def tiled_top(self, x_range, y_range, z: float, tile_m: float, colour) -> None:
        # a big quad's centroid would sort it in front of the small faces standing on it; tiles sort correctly
        xs = np.linspace(*x_range, max(2, int(np.ptp(x_range) / tile_m) + 1))
        ys = np.linspace(*y_range, max(2, int(np.ptp(y_range) / tile_m) + 1))
        polys = [np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
                 for x0, x1 in zip(xs[:-1], xs[1:]) for y0, y1 in zip(ys[:-1], ys[1:])]
        self.add(polys, np.tile([0.0, 0.0, 1.0], (len(polys), 1)), colour, edge="face", width=0.5)

    def mesh(self, mesh: trimesh.Trimesh, X_WP: np.ndarray, colour, **kw) -> None:
        verts = np.asarray(mesh.vertices) @ X_WP[:3, :3].T + X_WP[:3, 3]
        normals = np.asarray(mesh.face_normals) @ X_WP[:3, :3].T
        self.add(list(verts[np.asarray(mesh.faces)]), normals, colour, **kw)

    def bounds(self) -> np.ndarray:
        pts = np.concatenate(self.polys)
        return np.array([pts.min(axis=0), pts.max(axis=0)])


class _RobotGeometry:
    """The URDF collision boxes of a robot, placed at a configuration."""

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.gmodel = pin.buildGeomFromUrdf(robot.model, str(robot.urdf_path), pin.GeometryType.COLLISION)
        self.gdata = pin.GeometryData(self.gmodel)
        self.data = robot.new_data()
        self.boxes = []
        for i, obj in enumerate(self.gmodel.geometryObjects):
            if not hasattr(obj.geometry, "halfSide"):
                raise CellError(f"storyboard draws URDF collision boxes only; {obj.name} is a "
                                f"{type(obj.geometry).__name__}")
            self.boxes.append((i, 2.0 * np.asarray(obj.geometry.halfSide), obj.parentJoint))
        self.arm_joints = {arm: {robot.model.getJointId(j) for j in spec.joint_names}
                           for arm, spec in robot.arms.items()}

    def draw(self, faces: _Faces, q: np.ndarray, z_min: float, moving: Arm | None = None) -> None:
        pin.forwardKinematics(self.robot.model, self.data, q)
        pin.updateGeometryPlacements(self.robot.model, self.data, self.gmodel, self.gdata)
        lit = self.arm_joints.get(moving, set())
        for i, size, joint in self.boxes:
            faces.box(self.gdata.oMg[i].homogeneous, size, MOVING_ARM_COLOUR if joint in lit else ROBOT_COLOUR,
                      z_min=z_min)


def _check_frame(frame: KeyFrame, robot: RobotModel, parts: dict[str, trimesh.Trimesh]) -> np.ndarray:
    q = cell_configuration(frame.q, robot.joint_names, f"key frame {frame.title!r}: q")
    for name, X in frame.part_poses.items():
        if name not in parts:
            raise CellError(f"key frame {frame.title!r}: no mesh for part {name!r}; parts: {sorted(parts)}")
        cell_pose(X, f"key frame {frame.title!r}: pose X_WP of {name!r}")
    for name in frame.held:
        if name not in frame.part_poses:
            raise CellError(f"key frame {frame.title!r}: held part {name!r} has no pose; "
                            f"poses given for {sorted(frame.part_poses)}")
    return q


def storyboard_layout(n_panels: int) -> tuple[int, int]:
    """Rows and columns of a storyboard with `n_panels` panels (at most `MAX_COLS` per row)."""
    cols = min(MAX_COLS, n_panels)
    return -(-n_panels // cols), cols


def _new_figure(rows: int, cols: int, panel_px: tuple[int, int], legend_px: int = 0) -> Figure:
    height_px = rows * panel_px[1] + legend_px
    fig = Figure(figsize=(cols * panel_px[0] / DPI, height_px / DPI), dpi=DPI, facecolor="white")
    FigureCanvasAgg(fig)
    # panels tile the image exactly above the legend strip (titles drawn inside), so panel k is the k-th cell of
    # a rows x cols grid of panel_px cells
    fig.subplots_adjust(left=0.0, right=1.0, bottom=legend_px / height_px, top=1.0, wspace=0.0, hspace=0.0)
    return fig


def _uniform(polys: list[np.ndarray]) -> np.ndarray:
    """Every polygon with the same vertex count (the last vertex repeated): matplotlib pads ragged polygon lists
    itself and that padding was seen to carry garbage values that overflow the 3-D projection."""
    n = max(len(p) for p in polys)
    return np.array([np.vstack([p, np.repeat(p[-1:], n - len(p), axis=0)]) for p in polys])


def _draw_panel(ax, faces: _Faces, bounds: np.ndarray, title: str, subtitle: str = "") -> None:
    coll = Poly3DCollection(_uniform(faces.polys), facecolors=faces.face, edgecolors=faces.edge,
                            linewidths=faces.width)
    # limits are set explicitly below: matplotlib's autoscale of 3-D collections can overflow to inf
    ax.add_collection3d(coll, autolim=False)
    coll.set_clip_path(ax.patch)  # with zoom the scene may spill past its panel; keep it out of the neighbours
    ax.set_xlim(*bounds[:, 0])
    ax.set_ylim(*bounds[:, 1])
    ax.set_zlim(*bounds[:, 2])
    ax.set_box_aspect(tuple(bounds[1] - bounds[0]), zoom=1.45)
    ax.view_init(elev=VIEW_ELEV_DEG, azim=VIEW_AZIM_DEG)
    ax.set_axis_off()
    ax.text2D(0.5, 0.97, title, transform=ax.transAxes, ha="center", va="top", fontsize=10)
    if subtitle:
        ax.text2D(0.5, 0.015, subtitle, transform=ax.transAxes, ha="center", va="bottom", fontsize=8.5,
                  color="#333333", bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.5})


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=DPI, facecolor="white")
    return path


def render_storyboard(frames: list[KeyFrame], robot: RobotModel, parts: dict[str, trimesh.Trimesh],
                      table: TableSpec, path: str | Path, panel_px: tuple[int, int] = PANEL_PX) -> Path:
    """Write a PNG with one panel per key frame: robot boxes, grippers, table and parts (held ones outlined)."""
    if not frames:
        raise CellError("storyboard needs at least one key frame")
    checked = [_check_frame(f, robot, parts) for f in frames]
    colours = {name: PART_COLOURS[i % len(PART_COLOURS)] for i, name in enumerate(parts)}
    geometry = _RobotGeometry(robot)
    z_min = table.height_m - BELOW_TABLE_M
    rows, cols = storyboard_layout(len(frames))
    fig = _new_figure(rows, cols, panel_px, LEGEND_PX)
    panels = []
    work = []   # points of the working area: parts and the acting hands
    for frame, q in zip(frames, checked):
        faces = _Faces()
        moving = Arm.parse(frame.moving_arm) if frame.moving_arm is not None else None
        geometry.draw(faces, q, z_min, moving)
        holding = {Arm.parse(arm): name for name, arm in frame.held.items()}
        for arm in robot.arms:
            default = robot.gripper.min_opening_m if arm in holding else robot.gripper.max_opening_m
            X_WG = robot.fk_tcp(arm, q)
            for _, X_GB, size in robot.gripper.boxes(frame.gripper_opening_m.get(arm, default)):
                faces.box(X_WG @ X_GB, size, MOVING_HAND_COLOUR if arm is moving else GRIPPER_COLOUR)
            if arm is moving or arm in holding:
                work.append(X_WG[:3, 3])
        X_WT = np.eye(4)
        X_WT[:3, 3] = [np.mean(table.x_range_m), np.mean(table.y_range_m), table.height_m - table.thickness_m / 2]
        faces.box(X_WT, [np.ptp(table.x_range_m), np.ptp(table.y_range_m), table.thickness_m], TABLE_COLOUR,
                  top=False)
        faces.tiled_top(table.x_range_m, table.y_range_m, table.height_m, TABLE_TILE_M, TABLE_COLOUR)
        for name, X_WP in frame.part_poses.items():
            held = name in frame.held
            X_WP = np.asarray(X_WP, float)
            faces.mesh(parts[name], X_WP, colours[name],
                       edge=HELD_EDGE_COLOUR if held else "face", width=1.6 if held else 0.3)
            work.extend(np.asarray(parts[name].vertices) @ X_WP[:3, :3].T + X_WP[:3, 3])
        subtitle = " · ".join(x for x in (frame.caption, ", ".join(
            f"{name} in {Arm.parse(arm).value} hand" for name, arm in frame.held.items())) if x)
        panels.append((frame.title if len(frames) == 1 else f"{len(panels) + 1}. {frame.title}", faces, subtitle))
    bounds = _working_area(np.array(work), table) if work else np.array(
        [np.min([f.bounds()[0] for _, f, _ in panels], axis=0), np.max([f.bounds()[1] for _, f, _ in panels], axis=0)])
    for k, (title, faces, subtitle) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        _draw_panel(ax, faces, bounds, title, subtitle)
    _legend(fig, {**{name: (c, "face") for name, c in colours.items()}, "held part": ("white", HELD_EDGE_COLOUR),
                  "arm acting in the frame": (MOVING_ARM_COLOUR, "face"), "robot": (ROBOT_COLOUR, "face"),
                  "table": (TABLE_COLOUR, "face")})
    return _save(fig, path)


def _working_area(points: np.ndarray, table: TableSpec) -> np.ndarray:
    """One box for every panel (the robot keeps its size and place): parts and acting hands plus a margin,
    from just under the table top upwards; the rest of the robot is cut at the panel's edge."""
    lo, hi = points.min(axis=0) - WORK_MARGIN_M, points.max(axis=0) + WORK_MARGIN_M
    lo[2] = table.height_m - 0.03
    hi[2] = max(hi[2], lo[2] + 0.25)
    half = np.max(hi - lo) / 2
    centre = (lo + hi) / 2
    centre[2] = lo[2] + half     # a cube resting on the table keeps the view's proportions
    return np.array([centre - half, centre + half])


def _legend(fig: Figure, entries: dict[str, tuple[str, str]]) -> None:
    """A one-row legend in the strip under the panels: label -> (face colour, edge colour or "face")."""
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=face, edgecolor=face if edge == "face" else edge, linewidth=0 if edge == "face" else 2,
                     label=label) for label, (face, edge) in entries.items()]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), frameon=False, fontsize=9,
               borderaxespad=0.4)


def render_candidates(columns: list[tuple[str, dict[str, tuple[trimesh.Trimesh, np.ndarray, str]]]],
                      path: str | Path, panel_px: tuple[int, int] = (300, 320), chosen: int | None = None,
                      legend: dict[str, str] | None = None, max_cols: int = MAX_CANDIDATE_COLS) -> Path:
    """Write a PNG grid (at most `max_cols` per row) with one panel per candidate: `(title, {part: (mesh, X_WP,
    colour)})`, e.g. coloured by `VERDICT_COLOURS`, a thin floor patch under each panel's parts; panel `chosen`
    framed, and a legend of `legend` (words -> colour) under the grid."""
    if not columns:
        raise CellError("candidates picture needs at least one column")
    cols = min(max_cols, len(columns))
    rows = -(-len(columns) // cols)
    fig = _new_figure(rows, cols, panel_px, LEGEND_PX if legend else 0)
    for k, (title, parts) in enumerate(columns):
        if not parts:
            raise CellError(f"candidate column {title!r} has no parts")
        faces = _Faces()
        for name, (mesh, X_WP, colour) in parts.items():
            X_WP = cell_pose(X_WP, f"candidate {title!r}: pose X_WP of {name!r}")
            if not is_color_like(colour):
                raise CellError(f"candidate {title!r}: colour {colour!r} of {name!r} is not a colour; "
                                f"use e.g. a VERDICT_COLOURS value {sorted(VERDICT_COLOURS.values())}")
            faces.mesh(mesh, np.asarray(X_WP, float), colour, edge="face", width=0.3)
        lo, hi = faces.bounds()
        pad = 0.25 * np.max(hi - lo)
        floor = np.eye(4)
        floor[:3, 3] = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2] - 0.001]
        faces.box(floor, [hi[0] - lo[0] + 2 * pad, hi[1] - lo[1] + 2 * pad, 0.002], TABLE_COLOUR)
        centre, half = (lo + hi) / 2, np.max(hi - lo) / 2 + pad
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        lines = title.split("\n")
        _draw_panel(ax, faces, np.array([centre - half, centre + half]), lines[0], "\n".join(lines[1:]))
        if k == chosen:
            ax.patch.set_edgecolor(CHOSEN_COLOUR)
            ax.patch.set_linewidth(6)
            ax.patch.set_visible(True)
            ax.text2D(0.03, 0.9, "first choice", transform=ax.transAxes, fontsize=10, fontweight="bold",
                      color=CHOSEN_COLOUR)
    if legend:
        _legend(fig, {words: (colour, "face") for words, colour in legend.items()})
    return _save(fig, path)
