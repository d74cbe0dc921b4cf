"""Regenerate the meshes of the three-part demo (cell/assets/parts3/*.stl) and the four-part case (parts4/), in mm.

"plate": a 90 x 70 x 35 mm plate with an 18 x 18 mm blind hole, 25 mm deep, in its top face.
"spacer": a 56 x 56 x 25 mm block with an 18 x 18 mm hole through it; assembled it rests on the plate.
"pin": a 14 x 14 mm shaft, 50 mm long, under a 30 x 30 x 25 mm head; assembled the shaft passes through the
spacer into the plate's hole (2 mm clearance per side) and stands on the hole's bottom while the head rests on
the spacer. Every frame sits at the centre of the part's bottom face, so relative to the plate the spacer is at
(0, 0, 35 mm) and the pin at (0, 0, 10 mm).

The head makes the order matter: the spacer cannot go on after the pin (it would have to pass the head), so the
sequence search must reject (plate, pin, spacer) and plan (plate, spacer, pin).

The four-part case: "bar", a 160 x 70 x 35 mm plate with the 18 x 18 mm hole (25 mm deep) at x = -40 mm and a
28 x 28 mm pocket (25 mm deep) at x = +40 mm; the spacer and the pin over the hole as above, and "peg" (a
50 x 40 x 20 mm cap on a 24 x 24 x 25 mm stem) in the pocket. Relative to the bar: spacer (-40, 0, 35) mm,
pin (-40, 0, 10) mm, peg (40, 0, 10) mm. Three orders work (the peg anywhere, the spacer before the pin).
Booleans go through manifold3d.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import trimesh

ASSETS = Path(__file__).resolve().parents[1] / "cell" / "assets"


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


def bar() -> trimesh.Trimesh:
    body = box((160, 70, 35), (0, 0, 17.5))
    hole = box((18, 18, 26), (-40, 0, 10 + 13))
    pocket = box((28, 28, 26), (40, 0, 10 + 13))
    return trimesh.boolean.difference([body, hole, pocket], engine="manifold")


def peg() -> trimesh.Trimesh:
    stem = box((24, 24, 25.5), (0, 0, 12.75))
    cap = box((50, 40, 20), (0, 0, 25 + 10))
    return trimesh.boolean.union([stem, cap], engine="manifold")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ASSETS, help="folder for parts3/, parts4/ (default: cell/assets)")
    root = ap.parse_args().out
    sets = {"parts3": (("plate", plate()), ("spacer", spacer()), ("pin", pin())),
            "parts4": (("bar", bar()), ("spacer", spacer()), ("pin", pin()), ("peg", peg()))}
    for folder, meshes in sets.items():
        out = root / folder
        out.mkdir(parents=True, exist_ok=True)
        for name, mesh in meshes:
            assert mesh.is_watertight and mesh.is_volume, name
            mesh.export(out / f"{name}.stl")
            print(f"{folder}/{name}: {len(mesh.faces)} faces, volume {mesh.volume / 1e3:.1f} cm^3")


if __name__ == "__main__":
    main()
