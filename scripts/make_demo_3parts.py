"""Regenerate the three-part demo's meshes (cell/assets/parts3/*.stl, in millimetres).

"plate": a 90 x 70 x 35 mm plate with an 18 x 18 mm blind hole, 25 mm deep, in its top face.
"spacer": a 56 x 56 x 25 mm block with an 18 x 18 mm hole through it; assembled it rests on the plate.
"pin": a 14 x 14 mm shaft, 50 mm long, under a 30 x 30 x 25 mm head; assembled the shaft passes through the
spacer into the plate's hole (2 mm clearance per side) and stands on the hole's bottom while the head rests on
the spacer. Every frame sits at the centre of the part's bottom face, so relative to the plate the spacer is at
(0, 0, 35 mm) and the pin at (0, 0, 10 mm).

The head makes the order matter: the spacer cannot go on after the pin (it would have to pass the head), so the
sequence search must reject (plate, pin, spacer) and plan (plate, spacer, pin).
Booleans go through manifold3d.
"""

from __future__ import annotations

from pathlib import Path

import trimesh

OUT = Path(__file__).resolve().parents[1] / "cell" / "assets" / "parts3"


def box(size, center):
    b = trimesh.creation.box(extents=size)
    b.apply_translation(center)
    return b


def plate() -> trimesh.Trimesh:
    body = box((90, 70, 35), (0, 0, 17.5))
    hole = box((18, 18, 26), (0, 0, 10 + 13))
    return trimesh.boolean.difference([body, hole], engine="manifold")


def spacer() -> trimesh.Trimesh:
    body = box((56, 56, 25), (0, 0, 12.5))
    hole = box((18, 18, 27), (0, 0, 12.5))
    return trimesh.boolean.difference([body, hole], engine="manifold")


def pin() -> trimesh.Trimesh:
    shaft = box((14, 14, 50.5), (0, 0, 25.25))
    head = box((30, 30, 25), (0, 0, 50 + 12.5))
    return trimesh.boolean.union([shaft, head], engine="manifold")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, mesh in (("plate", plate()), ("spacer", spacer()), ("pin", pin())):
        assert mesh.is_watertight and mesh.is_volume, name
        mesh.export(OUT / f"{name}.stl")
        print(f"{name}: {len(mesh.faces)} faces, volume {mesh.volume / 1e3:.1f} cm^3, watertight {mesh.is_watertight}")


if __name__ == "__main__":
    main()
