"""Teaching three or more parts (issue 20): every part's pose against the first, fused over frames, settled onto
the parts below; and `cell teach` on the three-part demo from the synthetic camera's rendered frames."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from perception.errors import PerceptionError
from perception.parts import PartPose
from perception.teach import refine_assembly_to_contact, teach_assembled_poses

ASSETS = Path(__file__).resolve().parents[2] / "cell" / "assets"
CAD = {"plate": np.eye(4), "spacer": np.eye(4), "pin": np.eye(4)}
CAD["spacer"][2, 3] = 0.035
CAD["pin"][2, 3] = 0.010


def _meshes() -> dict[str, trimesh.Trimesh]:
    out = {}
    for n in CAD:
        m = trimesh.load(ASSETS / "parts3" / f"{n}.stl", force="mesh")
        m.apply_scale(0.001)
        out[n] = m
    return out


def _frames(n: int, noise_m: float, rng: np.random.Generator, drop: dict[int, str] | None = None):
    """Per-frame PartPose dicts: the assembly at random camera-frame poses, each part with its own noise."""
    frames = []
    for i in range(n):
        X_C1 = np.eye(4)
        X_C1[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.4, 3)).as_matrix()
        X_C1[:3, 3] = rng.normal(0, 0.05, 3) + [0, 0, 0.5]
        poses = {}
        for name, X_1P in CAD.items():
            E = np.eye(4)
            E[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.002, 3)).as_matrix()
            E[:3, 3] = rng.normal(0, noise_m, 3)
            found = not (drop and drop.get(i) == name)
            poses[name] = PartPose(name, found, "" if found else "markers too small",
                                   X_C1 @ X_1P @ E if found else None)
        frames.append(poses)
    return frames


def test_every_part_fused_against_the_first():
    rng = np.random.default_rng(3)
    res = teach_assembled_poses(_frames(12, 2e-4, rng, drop={2: "pin"}), ["plate", "spacer", "pin"])
    assert list(res.poses) == ["plate", "spacer", "pin"]
    np.testing.assert_allclose(res.poses["plate"], np.eye(4))
    for n in ("spacer", "pin"):
        assert np.linalg.norm(res.poses[n][:3, 3] - CAD[n][:3, 3]) < 5e-4
    assert res.per_part["spacer"].n_used == 12 and res.per_part["pin"].n_used == 11 and res.n_used == 11
    assert any("frame 2" in r and "pin" in r for r in res.per_part["pin"].rejected)


def test_a_part_seen_too_rarely_is_named():
    rng = np.random.default_rng(4)
    with pytest.raises(PerceptionError, match="X_platespacer: only 4 of 8 frames"):
        teach_assembled_poses(_frames(8, 2e-4, rng, drop={i: "spacer" for i in range(4)}),
                              ["plate", "spacer", "pin"])


def test_the_stack_settles_onto_the_parts_below(overlap):
    """Spacer 1.5 mm high and pin 2 mm high (floating), or the pin 0.6 mm down into the plate: each comes back to
    the CAD contact (spacer on the plate, then the pin's shaft on the hole's bottom and its head on the spacer)."""
    meshes = _meshes()
    for ds, dp in ((0.0015, 0.002), (0.0, -0.0006), (-0.0004, 0.001)):
        poses = {n: X.copy() for n, X in CAD.items()}
        poses["spacer"][2, 3] += ds
        poses["pin"][2, 3] += dp
        settled, shifts = refine_assembly_to_contact(meshes, poses, overlap)
        for n in CAD:
            assert abs(settled[n][2, 3] - CAD[n][2, 3]) < 5e-5, (ds, dp, n, settled[n][2, 3])
        assert shifts["spacer"] == pytest.approx(-ds, abs=5e-5) and shifts["pin"] == pytest.approx(-dp, abs=5e-5)


@pytest.mark.slow
def test_cell_teach_three_parts_from_the_synthetic_camera(tmp_path):
    from cell.build import Cell
    from cell.teach_parts import teach_parts
    from cell.vision import open_source

    for name in ("nextage_open.urdf", "demo_cell_3parts.yaml"):
        shutil.copy(ASSETS / name, tmp_path / name)
    for folder in ("parts3", "calibration"):
        shutil.copytree(ASSETS / folder, tmp_path / folder)
    cell = Cell.load(tmp_path / "demo_cell_3parts.yaml")
    res = teach_parts(cell, open_source(cell, "synthetic", scene="teach", max_frames=8), max_frames=8)
    assert res.path == tmp_path / "teach3.yaml" and res.n_used >= 6
    taught = cell.assembled_poses()          # the teach file now wins over the CAD values
    for n, X in CAD.items():
        assert np.linalg.norm(taught[n][:3, 3] - X[:3, 3]) < 1e-3, n
        angle = np.degrees(Rotation.from_matrix(X[:3, :3].T @ taught[n][:3, :3]).magnitude())
        assert angle < 1.0, (n, angle)
