"""A catalogue of two-part assemblies the planner has never been tuned on, as cell files with their meshes.

Each case is a pair (base candidate A first, then B), the pose of B in A when assembled (X_AB), where the loose
parts start on the table, and the outcome a person would expect: `solved`, or `infeasible` with the blocker the
answer must name. Meshes are built here from boxes and cylinders (millimetres, frame at the centre of the part's
bottom face, z up) with manifold3d booleans; every cell uses the repo's Nextage URDF and the demo's table.

    python scripts/make_catalogue.py OUT_DIR        # writes OUT_DIR/<case>/{cell.yaml, a.stl, b.stl}

`write_catalogue(out_dir)` returns the cases with their cell-file paths (tests and the benchmark call it).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import trimesh
import yaml
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "cell" / "assets"
TABLE_Z = -0.15
REST_DEG = {"RARM_JOINT0": 6.6, "RARM_JOINT1": 1.1, "RARM_JOINT2": -125.4, "RARM_JOINT3": 18.2,
            "RARM_JOINT4": 34.6, "RARM_JOINT5": 3.8, "LARM_JOINT0": -6.6, "LARM_JOINT1": 1.1,
            "LARM_JOINT2": -125.4, "LARM_JOINT3": -18.2, "LARM_JOINT4": 34.6, "LARM_JOINT5": -3.8}


# -- geometry (mm) -------------------------------------------------------------------------------------------
def box(x, y, z, at=(0, 0, 0)) -> trimesh.Trimesh:
    """Box of size x*y*z whose bottom-face centre is at `at`."""
    b = trimesh.creation.box(extents=(x, y, z))
    b.apply_translation((at[0], at[1], at[2] + z / 2))
    return b


def cyl(r, z0, z1, at=(0, 0), sections=64) -> trimesh.Trimesh:
    """Vertical cylinder of radius r from z0 to z1 centred on `at`."""
    c = trimesh.creation.cylinder(radius=r, height=z1 - z0, sections=sections)
    c.apply_translation((at[0], at[1], (z0 + z1) / 2))
    return c


def union(*m) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(m), engine="manifold")


def minus(a, *m) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, *m], engine="manifold")


@dataclass
class Case:
    """One catalogue pair: meshes (mm), X_AB translation (mm), start poses, expectation, cell overrides."""

    name: str
    what: str
    a: trimesh.Trimesh
    b: trimesh.Trimesh
    X_AB_mm: tuple[float, float, float]
    start_a: tuple[tuple[float, float], tuple[float, float, float]] = ((0.40, -0.25), (0, 0, 20))
    start_b: tuple[tuple[float, float], tuple[float, float, float]] = ((0.42, 0.22), (0, 0, -15))
    expect: str = "solved"                       # "solved" or "infeasible"
    blocker: str = ""                            # text the infeasible reason must contain
    min_regrasps: int = 0                        # a solved plan regrasps at least this often in total
    regrasp_xy: list = field(default_factory=lambda: [[0.40, -0.16], [0.40, 0.16]])
    names: tuple[str, str] = ("a", "b")
    time_limit_s: float = 60.0
    handover: bool = True                        # planning.handover: pass a part between the hands if needed
    cell: Path | None = None


def cases() -> list[Case]:
    """The catalogue (geometry built on call)."""
    demo_block = trimesh.load(ASSETS / "parts" / "block.stl", force="mesh")
    demo_peg = trimesh.load(ASSETS / "parts" / "peg.stl", force="mesh")
    channel = minus(box(100, 60, 40), box(200, 24, 27, (0, 0, 14)))
    hole_block = lambda r, floor: minus(box(70, 70, 40), cyl(r, floor, 41))  # noqa: E731
    out = [
        Case("round_peg", "round peg into a round hole", hole_block(13, 10), cyl(11, 0, 45), (0, 0, 10)),
        Case("round_peg_flange", "round peg with a flange resting on the block",
             hole_block(13, 16), union(cyl(11, 0, 24.5), cyl(20, 24, 38)), (0, 0, 16)),
        Case("square_peg", "square peg into a square pocket", minus(box(70, 70, 40), box(26, 26, 31, (0, 0, 10))),
             box(22, 22, 45), (0, 0, 10)),
        Case("square_peg_flange", "square peg with a flange",
             minus(box(80, 60, 40), box(26, 26, 25, (0, 0, 16))), union(box(22, 22, 24.5), box(50, 36, 14, (0, 0, 24))),
             (0, 0, 16)),
        Case("bar_channel_short", "short bar into a U-channel (grasp only across its length)", channel,
             box(70, 20, 30), (0, 0, 14)),
        Case("bar_channel_tall", "tall bar into a U-channel", channel, box(40, 20, 80), (0, 0, 14)),
        Case("block_l_corner", "block into an L-corner", union(box(100, 100, 10), box(100, 10, 25, (0, 45, 10)),
                                                               box(10, 100, 25, (-45, 0, 10))),
             box(40, 40, 40), (-18, 18, 10)),
        Case("t_handle_stem", "T-handle onto a stem", union(box(60, 60, 10), cyl(8, 9.5, 60)),
             union(minus(cyl(15, 0, 25.5), cyl(9, -1, 22)), box(80, 16, 16, (0, 0, 25))), (0, 0, 38)),
        Case("shaft_bore_collar", "shaft through a bore, stopped by its collar",
             minus(box(60, 60, 40), cyl(11, -1, 41)),
             union(cyl(9, 0, 76), cyl(17, 38, 46)), (0, 0, 2)),
        Case("plate_two_pins", "plate onto two pins",
             union(box(70, 40, 10), cyl(5, 9.5, 30, (-25, 0)), cyl(5, 9.5, 30, (25, 0))),
             minus(box(90, 50, 16), cyl(6.5, -1, 17, (-25, 0)), cyl(6.5, -1, 17, (25, 0))), (0, 0, 10)),
        Case("lid_box", "lid onto an open box", minus(box(66, 66, 40), box(58, 58, 37, (0, 0, 4))),
             union(box(56, 56, 6.5), box(70, 70, 10, (0, 0, 6))), (0, 0, 34)),
        Case("tall_pin_unstable", "tall thin pin (stable on no face) into a block: the block is the only base",
             minus(box(60, 60, 40), cyl(5, 10, 41)), cyl(3.5, 0, 80, sections=64), (0, 0, 10)),
        Case("too_wide", "a part wider than the stroke on every side", hole_block(13, 10), box(90, 90, 90),
             (0, 0, 40), expect="infeasible", blocker="no grasp fits the gripper"),
        Case("out_of_reach", "the second part starts beyond both arms' reach", demo_block, demo_peg, (0, 0, 25),
             start_b=((0.82, 0.55), (0, 0, 0)), expect="infeasible", blocker="at its start pose no grasp is reachable",
             names=("block", "peg")),
        Case("one_regrasp", "the demo pair, peg lying on its side: one regrasp", demo_block, demo_peg, (0, 0, 25),
             start_b=((0.42, 0.22), (14.3239, -90, 0)), min_regrasps=1, names=("block", "peg")),
        Case("two_regrasps", "the demo pair, peg upside down on its cap: two regrasps", demo_block, demo_peg,
             (0, 0, 25), start_b=((0.42, 0.22), (180, 0, 30)), min_regrasps=2, names=("block", "peg"),
             time_limit_s=150.0),
        Case("no_regrasp_spot", "peg on its side, no regrasp spot in reach, hand-overs off", demo_block, demo_peg,
             (0, 0, 25), start_b=((0.42, 0.22), (14.3239, -90, 0)), regrasp_xy=[[0.84, -0.58]], expect="infeasible",
             blocker="no regrasp path", names=("block", "peg"), handover=False),
        Case("handover_instead", "peg on its side, no regrasp spot in reach: a hand-over turns it", demo_block,
             demo_peg, (0, 0, 25), start_b=((0.42, 0.22), (14.3239, -90, 0)), regrasp_xy=[[0.84, -0.58]],
             names=("block", "peg"), time_limit_s=120.0),
    ]
    return out


def _start(mesh_mm: trimesh.Trimesh, xy, rpy_deg) -> dict:
    """Initial pose resting on the table: the rotated mesh's lowest point at the table height."""
    R = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    z = TABLE_Z - (mesh_mm.vertices @ R.T)[:, 2].min() / 1000.0
    return {"xyz_m": [float(xy[0]), float(xy[1]), round(float(z), 6)], "rpy_deg": [float(v) for v in rpy_deg]}


def cell_yaml(case: Case, a_file: str, b_file: str) -> dict:
    """The cell file of a case (the demo's robot, gripper, table and planning keys)."""
    na, nb = case.names
    return {
        "cell_id": case.name,
        "robot": {"urdf": str(ASSETS / "nextage_open.urdf"),
                  "arms": {side: {"joints": [f"{p}ARM_JOINT{i}" for i in range(6)], "tip_link": f"{p}ARM_JOINT5_Link"}
                           for side, p in (("right", "R"), ("left", "L"))},
                  "torso_joint": "CHEST_JOINT0", "free_torso": False, "rest_pose_deg": REST_DEG},
        "gripper": {"max_opening_m": 0.085, "finger_length_m": 0.040},
        "table": {"height_m": TABLE_Z, "x_range_m": [0.15, 0.85], "y_range_m": [-0.6, 0.6]},
        "parts": {na: {"mesh": a_file, "units": "mm", "density_kg_m3": 1200,
                       "initial_pose": _start(case.a, *case.start_a)},
                  nb: {"mesh": b_file, "units": "mm", "density_kg_m3": 1200,
                       "initial_pose": _start(case.b, *case.start_b)}},
        "assembly": {"position_xy_m": [0.45, 0.0], "retract_distance_m": 0.05,
                     "relative_pose": {"xyz_m": [v / 1000.0 for v in case.X_AB_mm], "rpy_deg": [0, 0, 0]}},
        "regrasp": {"positions_xy_m": case.regrasp_xy, "yaw_count": 8},
        "planning": {"seed": 0, "time_limit_s": case.time_limit_s, "clearance_m": 0.01,
                     "handover": case.handover},
    }


def write_catalogue(out_dir: str | Path, names: list[str] | None = None) -> list[Case]:
    """Write every case's (or the named cases') meshes and cell file under out_dir/<case>/; returns the cases
    with `cell` set."""
    out_dir = Path(out_dir)
    written = []
    for case in cases():
        if names is not None and case.name not in names:
            continue
        d = out_dir / case.name
        d.mkdir(parents=True, exist_ok=True)
        for mesh, fname in ((case.a, "a.stl"), (case.b, "b.stl")):
            assert mesh.is_watertight and mesh.is_volume, f"{case.name}/{fname}"
            mesh.export(d / fname)
        (d / "cell.yaml").write_text(f"# catalogue case {case.name}: {case.what}; expected {case.expect}"
                                     f"{' (' + case.blocker + ')' if case.blocker else ''}\n"
                                     + yaml.safe_dump(cell_yaml(case, "a.stl", "b.stl"), sort_keys=False))
        case.cell = d / "cell.yaml"
        written.append(case)
    return written


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python scripts/make_catalogue.py OUT_DIR")
    for c in write_catalogue(sys.argv[1]):
        print(f"{c.name:<20} {c.expect:<10} {c.cell}")
