"""Regenerate cell/assets/demo_cell_peg_first.yaml from demo_cell.yaml (run from the repo root).

The variant lists the peg first (so the planner tries it as the base and fails: it stands upright and the cell has
no regrasp area) and inverts X_AB; every other key must stay equal to the demo, which a test checks.
"""
import argparse

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--out", default="cell/assets/demo_cell_peg_first.yaml", help="output file (default: the repo's)")
out = ap.parse_args().out
src = open("cell/assets/demo_cell.yaml").read()
head, rest = src.split("parts:\n", 1)
parts, tail = rest.split("\nassembly:\n", 1)
block, peg = parts.split("  peg:", 1)
peg = "  peg:" + peg
def rep(s, a, b):
    assert a in s, a
    return s.replace(a, b)
peg = rep(peg, "# B: 60 x 40 x 32 mm cap on a 24 x 24 x 25 mm peg, lying on its side",
          "# A here (B in demo_cell.yaml): 60 x 40 x 32 mm cap on a 24 x 24 x 25 mm peg")
peg = rep(peg, "initial_pose: {xyz_m: [0.42, 0.22, -0.12], rpy_deg: [14.3239, -90, 0]}   # needs a regrasp",
          "initial_pose: {xyz_m: [0.40, 0.25, -0.15], rpy_deg: [0, 0, 10]}   # upright on its peg, as it is inserted")
block = rep(block, "# A: 90 x 70 x 50 mm block", "# B here (A in demo_cell.yaml): 90 x 70 x 50 mm block")
tail = rep(tail, "relative_pose: {xyz_m: [0.0, 0.0, 0.025], rpy_deg: [0, 0, 0]}   # CAD value; "
           "`cell teach` writes teach.yaml",
           "relative_pose: {xyz_m: [0.0, 0.0, -0.025], rpy_deg: [0, 0, 0]}  # the demo's X_AB inverted: "
           "block in the peg's frame")
tail = rep(tail, "teach_file: teach.yaml",
           "teach_file: teach_peg_first.yaml   # not the demo's teach.yaml: that one holds the block-first X_AB")
tail = rep(tail, "positions_xy_m: [[0.40, -0.16], [0.40, 0.16]]   # one spot on each arm's side, "
           "clear of the assembly position",
           "positions_xy_m: []   # no regrasp area in this variant (the demo has one spot per arm)")
head = rep(head, "cell_id: demo\n", "cell_id: demo_peg_first\n")
banner = """# Variant of demo_cell.yaml (keep the two in sync: same keys and values except those marked here; the test
# tests/planner/test_integrated.py checks it). The parts are listed peg first, so the planner tries the peg as the
# base (A) first, with X_AB inverted (the block in the peg's frame). The peg stands upright and the cell has no
# regrasp area: as a base the peg would have to be turned over onto its cap, which needs intermediate placements,
# so every peg-base candidate fails and the planner falls back to the block as the base (issue 4).
"""
open(out, "w").write(
    banner + head + "parts:\n" + peg.rstrip("\n") + "\n" + block.rstrip("\n") + "\n" + "\nassembly:\n" + tail)
