"""Regenerate cell/assets/nextage_open.urdf from the robot facts in shared/nextage/kinematics.yaml.

What goes in: the 15 revolute joints (origin, axis, position limits; velocity = the hrpsys model's `uvlimit`,
the robot's hard maximum; the cell file keeps its own conservative planning caps), link inertials, and collision
boxes from the per-link bounds, with the finer sub-boxes for the pedestal, waist column, wrist flange and tool
changer, each box also a coloured `<visual>` so RViz, Foxglove and MoveIt show the robot. The hand (palm +
fingers) is NOT in this file: its size is a cell-file parameter (planner/gripper.py), added to the collision model
at load time and, as visuals of one `<arm>_hand` link per arm, to the URDF written into run logs (cell/scene3d.py).

Usage: python scripts/make_urdf.py [path/to/kinematics.yaml] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_FACTS = ROOT.parent / "shared" / "nextage" / "kinematics.yaml"
OUT = ROOT / "cell" / "assets" / "nextage_open.urdf"


def fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


#: visual colours (RGBA) by link group; the collision boxes are the geometry
MATERIALS = {"body": "0.80 0.81 0.83 1", "head": "0.30 0.32 0.36 1", "arm": "0.93 0.93 0.92 1",
             "wrist": "0.45 0.47 0.52 1"}


def material_of(link: str) -> str:
    if link.startswith("HEAD"):
        return "head"
    if link.endswith("JOINT5_Link"):
        return "wrist"
    return "arm" if "ARM" in link else "body"


def box_xml(lo, hi, material: str) -> str:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c, s = (lo + hi) / 2.0, hi - lo
    geometry = f'      <origin xyz="{fmt(c)}" rpy="0 0 0"/>\n      <geometry><box size="{fmt(s)}"/></geometry>\n'
    return (f"    <visual>\n{geometry}      <material name={quoteattr(material)}/>\n    </visual>\n"
            f"    <collision>\n{geometry}    </collision>\n")


def link_boxes(link: dict, subparts: dict) -> list[tuple[list, list]]:
    """Collision boxes of a link: finer sub-boxes where the facts give them, else the link's bounds."""
    name = link["name"]
    if name == "WAIST":
        return [
            (subparts["WAIST_pedestal_PCBOX"]["aabb_min"], subparts["WAIST_pedestal_PCBOX"]["aabb_max"]),
            (subparts["WAIST_column_BASE"]["aabb_min"], subparts["WAIST_column_BASE"]["aabb_max"]),
        ]
    if name.endswith("ARM_JOINT5_Link"):
        # wrist flange + tool changer; the hand itself comes from the cell file's gripper
        return [
            (subparts["ARM_JOINT5_wrist_flange_WR"]["aabb_min"], subparts["ARM_JOINT5_wrist_flange_WR"]["aabb_max"]),
            (subparts["ARM_JOINT5_tool_changer"]["aabb_min"], subparts["ARM_JOINT5_tool_changer"]["aabb_max"]),
        ]
    return [(link["aabb_min"], link["aabb_max"])]


def make_urdf(facts: dict) -> str:
    subparts = facts["link_subparts_for_finer_collision"]
    out = ['<?xml version="1.0"?>\n',
           "<!-- Kawada NEXTAGE OPEN, authored by scripts/make_urdf.py from shared/nextage/kinematics.yaml.\n"
           "     Collision geometry: boxes from the real meshes' bounds, also the coloured visuals; the hand is added\n"
           "     from the cell file. -->\n",
           '<robot name="NextageOpen">\n']
    out += [f'  <material name="{name}"><color rgba="{rgba}"/></material>\n' for name, rgba in MATERIALS.items()]
    for link in facts["links"]:
        mass = float(link.get("mass_urdf") or 0.01)
        com = link.get("com_urdf") or [0.0, 0.0, 0.0]
        out.append(f"  <link name={quoteattr(link['name'])}>\n")
        out.append(
            f'    <inertial>\n      <origin xyz="{fmt(com)}" rpy="0 0 0"/>\n      <mass value="{mass:.6g}"/>\n'
            '      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>\n    </inertial>\n'
        )
        for lo, hi in link_boxes(link, subparts):
            out.append(box_xml(lo, hi, material_of(link["name"])))
        out.append("  </link>\n")
    for j in facts["joints"]:
        out.append(
            f"  <joint name={quoteattr(j['name'])} type=\"revolute\">\n"
            f"    <parent link={quoteattr(j['parent'])}/>\n    <child link={quoteattr(j['child'])}/>\n"
            f'    <origin xyz="{fmt(j["origin_xyz"])}" rpy="{fmt(j["origin_rpy"])}"/>\n'
            f'    <axis xyz="{fmt(j["axis"])}"/>\n'
            f'    <limit lower="{j["lower"]:.6g}" upper="{j["upper"]:.6g}" effort="{j["effort_urdf"]:.6g}" '
            f'velocity="{j["velocity_hrpsys_model"]:.6g}"/>\n'
            "  </joint>\n"
        )
    out.append("</robot>\n")
    return "".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("facts", nargs="?", type=Path, default=DEFAULT_FACTS, help="kinematics.yaml of the robot facts")
    ap.add_argument("--out", type=Path, default=OUT, help="output URDF (default: cell/assets/nextage_open.urdf)")
    args = ap.parse_args()
    if not args.facts.is_file():
        sys.exit(f"make_urdf: facts file {args.facts} not found; pass the path of shared/nextage/kinematics.yaml")
    facts = yaml.safe_load(args.facts.read_text())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(make_urdf(facts))
    print(f"wrote {args.out} ({len(facts['joints'])} joints, {len(facts['links'])} links)")


if __name__ == "__main__":
    main()
