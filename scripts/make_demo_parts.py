"""Regenerate the demo cell's two part meshes (cell/assets/parts/*.stl, in millimetres).

Part A, "block": a 90 x 70 x 50 mm block with a 28 x 28 mm square pocket, 30 mm deep, in its top face.
Part B, "peg": a 60 x 40 x 32 mm cap on a 24 x 24 x 25 mm peg (the cap is 32 mm thick so that its side
faces carry 24 mm markers, the demo camera's minimum marker size: docs/perception.md). Assembled, the peg sits
in the pocket with 2 mm clearance per side and the cap rests on the block's top face. Both frames sit at the
centre of the part's bottom face, so X_AB = translation (0, 0, 25 mm).

Booleans go through manifold3d (trimesh concatenation of overlapping boxes counts the overlap twice in volume and mass).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import trimesh

OUT = Path(__file__).resolve().parents[1] / "cell" / "assets" / "parts"


def box(size, center):
    b = trimesh.creation.box(extents=size)
    b.apply_translation(center)
    return b


def block() -> trimesh.Trimesh:
    body = box((90, 70, 50), (0, 0, 25))
    pocket = box((28, 28, 31), (0, 0, 50 - 30 + 15.5))
    return trimesh.boolean.difference([body, pocket], engine="manifold")


def peg() -> trimesh.Trimesh:
    cap = box((60, 40, 32), (0, 0, 25 + 16))
    stem = box((24, 24, 25.5), (0, 0, 12.75))
    return trimesh.boolean.union([cap, stem], engine="manifold")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="output folder (default: cell/assets/parts)")
    out = ap.parse_args().out
    out.mkdir(parents=True, exist_ok=True)
    for name, mesh in (("block", block()), ("peg", peg())):
        assert mesh.is_watertight and mesh.is_volume, name
        mesh.export(out / f"{name}.stl")
        print(f"{name}: {len(mesh.faces)} faces, volume {mesh.volume / 1e3:.1f} cm^3, watertight {mesh.is_watertight}")


if __name__ == "__main__":
    main()
